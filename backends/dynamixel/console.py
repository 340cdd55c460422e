"""The console of ``pushlab virtual-robot``: one command a line on its stdin."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from backends.base import PushRequest
from backends.dynamixel.virtual import Faults

if TYPE_CHECKING:
    from backends.dynamixel.virtual import VirtualRobot


def parse_command(robot: VirtualRobot, line: str) -> str:
    """The small local command language of ``pushlab virtual-robot`` (one per line on stdin)."""
    words = line.split()
    if not words:
        return ""
    cmd, args = words[0], words[1:]
    try:
        if cmd == "push":
            impulse = float(args[0])
            direction = float(args[1]) if len(args) > 1 else 0.0
            duration = float(args[2]) if len(args) > 2 else 0.1
            robot.push(PushRequest(impulse=impulse, direction_deg=direction, duration=duration))
            return f"pushed {impulse} N*s at {direction} deg"
        if cmd == "stand":
            if not robot.request_stand_up():
                return "error: this robot has no push rig (a servo or the IMU has its id)"
            return "standing the robot up (held until the servos are armed)"
        if cmd == "drop":
            robot.faults.drop_rate = float(args[0])
            return f"dropping {robot.faults.drop_rate:.0%} of replies"
        if cmd == "corrupt":
            robot.faults.corrupt_next = int(args[0]) if args else 1
            return f"corrupting the next {robot.faults.corrupt_next} replies"
        if cmd == "error":
            robot.set_hardware_error(int(args[0]), int(args[1]) if len(args) > 1 else 5)
            return f"servo {args[0]} reports a hardware error"
        if cmd == "clear":
            robot.clear_hardware_errors()
            robot.faults = Faults()
            return "faults cleared"
        if cmd == "disappear":
            robot.disappear()
            return "the bus is gone"
        if cmd == "state":
            gt = robot.ground_truth()
            return (f"t {gt.time:.2f} s, armed {robot.armed}, fallen {gt.fallen}, tilt {math.degrees(gt.tilt):.1f} deg, "
                    f"cp {gt.cp[0]:+.3f} {gt.cp[1]:+.3f} m; simulation {robot.timing.summary()}")
    except (IndexError, ValueError, KeyError) as exc:
        return f"error: {exc}"
    return "commands: push J [DIR_DEG [DURATION]] | stand | drop RATE | corrupt [N] | error ID [BIT] | clear | disappear | state"
