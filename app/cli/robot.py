"""``pushlab virtual-robot``: a simulated Dynamixel robot on a pseudo-terminal, with a console."""

from __future__ import annotations

import argparse
import json
import select
import sys
import time

from app.cli.args import robot_from_args
from backends.base import PushRequest
from backends.dynamixel.console import parse_command
from backends.dynamixel.virtual import VirtualRobot
from backends.priority import NICE, set_session_priority
from controller.errors import UsageError

SWITCH_INTERVAL_S = 0.0005


def _scheduled_pushes(specs: list[str]) -> list[tuple[float, float, float]]:
    pushes = []
    for spec in specs:
        try:
            t, j, d = (float(v) for v in spec.split(":"))
        except ValueError:
            raise UsageError(f"--push-at expects SECONDS:IMPULSE:DIRECTION_DEG, got {spec!r}") from None
        pushes.append((t, j, d))
    return pushes


def virtual_robot(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    pushes = _scheduled_pushes(args.push_at)
    # The bus thread answers within a millisecond of a request only if it gets the interpreter
    # lock back that fast: Python hands it over every 5 ms by default.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    set_session_priority(NICE)  # its threads' nice values count beyond its own session too
    robot = VirtualRobot(config, seed=args.seed, plant=args.plant)
    if args.print_plant:
        print(json.dumps(robot.plant.to_dict(), indent=2))
        robot.stop()
        return 0
    robot.start()
    print(f"pushlab virtual-robot: {config.name} on {robot.device} (Protocol 2.0, "
          f"{len(robot.servos)} servos + IMU id {robot.dx.imu.id if robot.dx.imu else '-'}; "
          f"plant {robot.plant.source})", flush=True)
    print(robot.device, flush=True)
    start = time.monotonic()
    try:
        while True:
            now = time.monotonic() - start
            for p in [p for p in pushes if p[0] <= now]:
                robot.push(PushRequest(impulse=p[1], direction_deg=p[2]))
                print(f"pushed {p[1]} N*s at {p[2]} deg", flush=True)
                pushes.remove(p)
            if sys.stdin.closed:  # no console (stdin at its end): just keep the robot running
                time.sleep(0.05)
                continue
            ready, _, _ = select.select([sys.stdin], [], [], 0.05)
            if ready:
                line = sys.stdin.readline()
                if not line:
                    sys.stdin.close()
                    continue
                if line.strip() in ("quit", "exit"):
                    break
                print(parse_command(robot, line), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        robot.stop()
    return 0
