"""How far each push the tests assert an outcome for lies from where that outcome flips.

    python -m research.margins [--workers 2] [--only NAME] [--span 0.05] [--step 0.01]

A test that says "recovers" or "falls" at an impulse must not sit on a knife edge: another
CPU or library build moves a chaotic simulation's threshold a little. For every such push of
the test suite (:data:`CASES`, each named after its test) this pushes again at every impulse
within ``--span`` of it (a share of the impulse, on a grid of ``--step`` of it) and prints the
nearest impulse whose outcome differs, as a share of the tested one. A margin under the span
is a test to move; the tests' comments quote these margins.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from controller.gains import Gains
from robots import config_path, resolve_robot

OP3_MODEL = os.environ.get("PUSHLAB_OP3_MODEL", "../shared/robots/robotis_op3/scene.xml")
"""MuJoCo Menagerie's robotis_op3/scene.xml (``PUSHLAB_OP3_MODEL``; this checkout's tests keep one there)."""
PAPER, STEP = "ankle,hip,arm", "ankle,hip,arm,step"


@dataclass(frozen=True)
class Case:
    """One asserted outcome: ``recovered`` (True), or fell/not recovered (False)."""

    name: str
    robot: str
    impulse: float
    direction: float = 0.0
    duration: float = 0.1
    strategies: str = PAPER
    controller: bool = True
    expect: bool = True
    seed: int | None = None
    """Realism's seed (None: the perfect simulation)."""
    stepping: str | None = None
    """A stepping file over the robot's own (``stepping-sim.toml``)."""
    gains: str | None = None
    """A gains file of the robot's folder (``gains-hardware.toml``)."""
    seconds: float = 4.0


CASES = (
    Case("controller: the paper's push falls without the controller", "surena_mini", 1.5, duration=0.02,
         controller=False, expect=False),
    Case("controller: the paper's push (1.4) is recovered", "surena_mini", 1.4, duration=0.02),
    Case("controller: OP3 1.1 back, passive falls", "robotis_op3", 1.1, 180.0, controller=False, expect=False,
         seconds=3.0),
    Case("controller: OP3 1.1 back, recovered", "robotis_op3", 1.1, 180.0, seconds=3.0),
    Case("stepping: surena 1.5 no step needed", "surena_mini", 1.5, strategies=STEP),
    Case("stepping: surena 2.0 with a step", "surena_mini", 2.0, strategies=STEP),
    Case("stepping: surena 2.1 with a step", "surena_mini", 2.1, strategies=STEP),
    Case("stepping: surena 2.0 paper falls", "surena_mini", 2.0, expect=False),
    Case("stepping: surena 2.1 paper falls", "surena_mini", 2.1, expect=False),
    Case("stepping: OP3 1.2 no step", "robotis_op3", 1.2, strategies=STEP),
    Case("stepping: OP3 1.8 step", "robotis_op3", 1.8, strategies=STEP),
    Case("stepping: OP3 1.9 step", "robotis_op3", 1.9, strategies=STEP),
    Case("stepping: OP3 1.8 paper falls", "robotis_op3", 1.8, expect=False),
    Case("stepping: OP3 1.9 paper falls", "robotis_op3", 1.9, expect=False),
    Case("stepping: OP3 1.9 step, realism 2", "robotis_op3", 1.9, strategies=STEP, seed=2),
    Case("stepping-gated: OP3 0.85 back over 0.05 s, paper", "robotis_op3", 0.85, 180.0, duration=0.05),
    Case("stepping-gated: OP3 0.85 back over 0.05 s, shipped step falls", "robotis_op3", 0.85, 180.0,
         duration=0.05, strategies=STEP, expect=False),
    Case("stepping-gated: OP3 0.85 back over 0.05 s, gated", "robotis_op3", 0.85, 180.0, duration=0.05,
         strategies=STEP, stepping="stepping-gated.toml"),
    Case("stepping-gated: OP3 1.6 back over 0.05 s, gated step", "robotis_op3", 1.6, 180.0, duration=0.05,
         strategies=STEP, stepping="stepping-gated.toml"),
    Case("stepping-gated: OP3 1.6 back over 0.05 s, paper falls", "robotis_op3", 1.6, 180.0, duration=0.05,
         expect=False),
    Case("stepping: OP3 back 1.8 step", "robotis_op3", 1.8, 180.0, strategies=STEP),
    Case("stepping: OP3 back 2.0 step", "robotis_op3", 2.0, 180.0, strategies=STEP),
    Case("stepping: OP3 back 1.8 paper falls", "robotis_op3", 1.8, 180.0, expect=False),
    Case("stepping: OP3 back 2.0 paper falls", "robotis_op3", 2.0, 180.0, expect=False),
    Case("stepping: OP3 back 1.9 step, realism 1", "robotis_op3", 1.9, 180.0, strategies=STEP, seed=1),
    Case("stepping: OP3 back 0.9 no step", "robotis_op3", 0.9, 180.0, strategies=STEP),
    Case("stepping-sim: 2.1 forward", "surena_mini", 2.1, strategies=STEP, stepping="stepping-sim.toml"),
    Case("stepping-sim: 1.6 back, no step", "surena_mini", 1.6, 180.0, strategies=STEP, stepping="stepping-sim.toml"),
    Case("examples: 01 1.5 forward, 0.1 s, passive falls", "surena_mini", 1.5, controller=False, expect=False),
    Case("examples: 01 1.5 forward, 0.1 s, recovered", "surena_mini", 1.5),
    Case("docs: experiments 1.2 back recovered", "surena_mini", 1.2, 180.0),
    Case("docs: push-test 1.2 forward recovered", "surena_mini", 1.2, seconds=3.0),
    Case("api: trial 1.0 recovered", "surena_mini", 1.0, seconds=3.8),
    Case("api: trial 2.5 falls", "surena_mini", 2.5, expect=False, seconds=3.8),
)


def outcome(case: Case, impulse: float) -> bool:
    model = OP3_MODEL if case.robot == "robotis_op3" else None
    folder = config_path(case.robot).parent
    config = resolve_robot(case.robot, model=model, stepping=folder / case.stepping if case.stepping else None)
    gains = Gains.from_dict(config, tomllib.loads((folder / case.gains).read_text())) if case.gains else None
    spec = PushTestSpec(push=PushRequest(impulse=impulse, duration=case.duration, direction_deg=case.direction),
                        controller=case.controller, strategies=frozenset(case.strategies.split(",")), gains=gains,
                        realism=Realism.typical(case.seed) if case.seed is not None else Realism(),
                        seconds=case.seconds)
    return run_push_test(config, spec).recovered


def _job(args: tuple[Case, float]) -> bool:
    return outcome(*args)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", default=None, help="cases whose name contains this")
    p.add_argument("--span", type=float, default=0.05, help="share of the impulse scanned either side")
    p.add_argument("--step", type=float, default=0.01, help="grid, as a share of the impulse")
    args = p.parse_args()
    cases = [c for c in CASES if args.only is None or args.only in c.name]
    n = round(args.span / args.step)
    shares = [k * args.step for k in range(-n, n + 1)]
    jobs = [(c, round(c.impulse * (1.0 + s), 4)) for c in cases for s in shares]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_job, jobs, chunksize=1))
    for i, case in enumerate(cases):
        got = results[i * len(shares):(i + 1) * len(shares)]
        at = dict(zip(shares, got, strict=True))
        flips = [abs(s) for s, ok in at.items() if ok != case.expect]
        margin = f"{100 * min(flips):.0f} %" if flips else f"> {100 * args.span:.0f} %"
        mark = "ok  " if at[0.0] == case.expect and not flips else ("EDGE" if at[0.0] == case.expect else "FAIL")
        print(f"{mark} {case.name}: {case.impulse:g} N*s {'recovered' if case.expect else 'not recovered'}; "
              f"nearest other outcome {margin} away  " + "".join("+" if at[s] else "." for s in shares),
              flush=True)


if __name__ == "__main__":
    main()

