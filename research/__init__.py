"""Research: the searches and experiments behind the shipped numbers, apart from the product.

Each module runs as ``python -m research.<name> --help`` (the ``[research]`` extra brings what
they need beyond the product: ``pip install '.[research]'``). What they found went into the
product as data (the robots' ``[stepping]`` profiles, the default gains) and into ``docs/``
as results with their commands; the start points of the keyframe searches are in
``research/starts/``. Nothing in ``app/``, ``controller/`` or ``backends/`` imports this.

- :mod:`research.step_capability`: can a planned swing save a push (open loop)?
- :mod:`research.single_support`: how fast a robot gets its weight off one foot.
- :mod:`research.free_step`: can any leg motion save the robot (CMA-ES, open loop)?
- :mod:`research.search_keyframes`: keyframed steps fitted to the stepping strategy's own loop.
- :mod:`research.tune_stepping`, :mod:`research.refine_stepping`: searches of the stepping profile.
- :mod:`research.interpreter_lock`: what the interpreter lock costs the control thread.
- :mod:`research.margins`: how far each push the tests assert lies from where its outcome flips.
- :mod:`research.wire_oscillation`: how still the robot stands on the virtual Dynamixel bus.
"""
