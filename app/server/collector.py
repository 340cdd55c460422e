"""The control loop runs the garbage collector itself, in the spare time of its ticks.

CPython collects when allocations pass a threshold, in whichever thread allocated last,
holding the interpreter lock: every other thread waits until it is done. When that thread
is a web-server thread at a lower priority than the load beside it, the kernel can take it
off its core in the middle of the collection, and the control loop waits for the lock
the whole time: periods of 94 and 137 ms, one in each 150 s soak
(``pushlab bench server --soak 150``, with :mod:`app.server.stalls` naming the cause).

So while the loop runs, automatic collection is off and the loop collects: when the
interpreter's counts say a collection is due (the same thresholds CPython uses) and the
tick has at least :data:`MIN_SLACK_S` left before its deadline. It runs at the loop's
priority and ends before the next tick. If no tick has that much spare time for long, the
collection runs anyway once ten thresholds' worth of objects have piled up.
"""

from __future__ import annotations

import gc

MIN_SLACK_S = 0.003
"""Spare time a tick needs before the loop collects in it [s]. A full collection of the
server's heap after :func:`app.server.launch.freeze_start_up_objects` takes about 1 ms."""


class LoopCollector:
    """Turns automatic collection off between :meth:`start` and :meth:`stop`; the loop calls
    :meth:`spare_time` once per tick."""

    def __init__(self, min_slack: float = MIN_SLACK_S) -> None:
        self.min_slack = min_slack
        self.collections = [0, 0, 0]
        """Collections the loop ran, per generation."""
        self._was_enabled = False
        self._started = False

    def start(self) -> None:
        if not self._started:
            self._was_enabled = gc.isenabled()
            gc.disable()
            self._started = True

    def stop(self) -> None:
        if self._started:
            self._started = False
            if self._was_enabled:
                gc.enable()

    def due(self) -> int | None:
        """The generation CPython would collect now, or None."""
        t0, t1, t2 = gc.get_threshold()
        c0, c1, c2 = gc.get_count()
        if t0 <= 0 or c0 <= t0:
            return None
        if c1 + 1 > t1:  # this collection would be the t1-th of generation 0
            return 2 if c2 + 1 > t2 else 1
        return 0

    def spare_time(self, slack: float) -> None:
        """The tick has ``slack`` [s] before its deadline: collect if one is due and it fits,
        or if far too much has piled up."""
        if not self._started:
            return
        generation = self.due()
        if generation is None:
            return
        if slack < self.min_slack and gc.get_count()[0] < 10 * gc.get_threshold()[0]:
            return
        gc.collect(generation)
        self.collections[generation] += 1
