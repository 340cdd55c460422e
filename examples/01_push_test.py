"""A headless push test from Python: push the robot, read the verdict.

    python examples/01_push_test.py [--impulse 1.5] [--direction-deg 0] [--robot surena_mini]

Shows :func:`robots.resolve_robot` (a shipped robot, or ``--model`` for one from MuJoCo
Menagerie), :class:`app.lab.PushTestSpec` and :func:`app.lab.run_push_test`, whose
:class:`app.lab.PushTestResult` is what ``pushlab push-test --json`` prints.
"""

from __future__ import annotations

import argparse

from app.lab import PushTestSpec, run_push_test
from backends.base import PushRequest
from robots import resolve_robot


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="surena_mini")
    p.add_argument("--model", default=None, help="MJCF file, e.g. a MuJoCo Menagerie robotis_op3/scene.xml")
    p.add_argument("--impulse", type=float, default=1.5, help="[N*s]")
    p.add_argument("--direction-deg", type=float, default=0.0, help="0: pushed forward, 90: to its left")
    args = p.parse_args()

    robot = resolve_robot(args.robot, model=args.model)
    push = PushRequest(impulse=args.impulse, duration=0.1, direction_deg=args.direction_deg)
    for controller in (False, True):
        result = run_push_test(robot, PushTestSpec(push=push, controller=controller, seconds=3.0))
        print(f"controller {'on ' if controller else 'off'}: {'recovered' if result.recovered else 'fell'}, "
              f"max CP error {result.max_cp_error_m:.3f} m")


if __name__ == "__main__":
    main()
