"""Your own robot: load its configuration and model, read its capture limits, push it.

    python examples/04_custom_robot.py --robot-config my_robot.toml [--model my_robot.xml]

Without arguments it uses the shipped ``robots/surena_mini/robot.toml``. A configuration names
the joint groups per plane with their signs, the nominal pose, the feet, the IMU site and the
push point (``docs/robot-config.md``). Shows :func:`controller.config.load_robot_config`,
:func:`controller.limits.capture_limits` and a push at a share of each direction's limit.
"""

from __future__ import annotations

import argparse

from app.lab import PushTestSpec, run_push_test
from backends.base import PushRequest
from controller.config import load_robot_config
from controller.limits import capture_limits
from robots import config_path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot-config", default=str(config_path("surena_mini")))
    p.add_argument("--model", default=None, help="an MJCF file replacing the one the configuration names")
    p.add_argument("--share", type=float, default=0.6, help="push at this share of each direction's limit")
    args = p.parse_args()

    robot = load_robot_config(args.robot_config, model=args.model)
    print(f"{robot.name}: {len(robot.joints)} joints, groups "
          + ", ".join(f"{g.key} ({len(g.joints)})" for g in robot.groups))
    limits = capture_limits(robot, duration_s=0.1)
    for d in limits.directions:
        impulse = args.share * d.ankle_hip_arm_Ns
        result = run_push_test(robot, PushTestSpec(
            push=PushRequest(impulse=impulse, duration=0.1, direction_deg=d.direction_deg), seconds=3.0))
        print(f"  {d.direction_deg:>5g} deg: limit {d.ankle_hip_arm_Ns:.2f} N*s, pushed {impulse:.2f}: "
              f"{'recovered' if result.recovered else 'fell'}")


if __name__ == "__main__":
    main()
