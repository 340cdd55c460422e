"""Every command's flags, apart from the code that runs it.

This module imports nothing heavy (no MuJoCo, no web server), so ``pushlab --help`` and a
bad flag answer at once; :func:`app.cli.main` imports a command's module only to run it.
Each subcommand sets ``handler`` to ``"module:function"``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from app.server.timing import LOCK_RESERVE_MS, LOOP_NICE, LOOP_RT_PRIORITY


def finite(name: str, lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi], or an error naming the flag."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be in [{lo:g}, {hi:g}], got {text}")
        return v

    return parse


def add_robot_args(p: argparse.ArgumentParser) -> None:
    """``--robot``, ``--model``, ``--robot-config`` and ``--stepping``, as every command takes them."""
    p.add_argument("--robot", default=None, help="shipped robot name (default surena_mini)")
    p.add_argument("--model", default=None, help="MJCF model file replacing the configuration's")
    p.add_argument("--robot-config", default=None, help="robot configuration TOML file")
    p.add_argument("--stepping", default=None, metavar="FILE",
                   help="stepping values over the robot's own ([stepping], [stepping.backward]), "
                        "e.g. robots/surena_mini/stepping-sim.toml")


def _push_test(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("push-test", help="one headless push test on the MuJoCo backend")
    add_robot_args(p)
    p.add_argument("--impulse", type=finite("--impulse", 0, 1000), help="push impulse [N*s]")
    p.add_argument("--force", type=finite("--force", 0, 1000), help="push force [N]")
    p.add_argument("--duration", type=finite("--duration", 0.001, 5), default=0.1, help="push duration [s]")
    p.add_argument("--direction-deg", type=finite("--direction-deg", -360, 360), default=0.0,
                   help="0 = pushed forward, 90 = pushed to its left")
    p.add_argument("--ball", help="swinging-ball push MASS,LENGTH,ANGLE_DEG (kg, m, deg)")
    p.add_argument("--controller", choices=("on", "off"), default="on")
    p.add_argument("--strategies", default="ankle,hip,arm", help="comma list of ankle, hip, arm, step")
    p.add_argument("--gains", help="gains file (TOML or JSON: group -> {kp, kd})")
    p.add_argument("--seconds", type=finite("--seconds", 1, 120), default=4.0, help="run length [s]")
    p.add_argument("--realism", action="store_true", help="encoder quantisation, IMU noise, latency, deadband")
    p.add_argument("--latency-ticks", type=int, choices=(0, 1, 2, 3),
                   help="with --realism: command latency in control ticks (default 1)")
    p.add_argument("--priority", action="store_true", help="strategy priority: hip and arms only near the edge")
    p.add_argument("--plant", metavar="FILE|random:SEED",
                   help="simulate the robot as identified (pushlab identify -o FILE): its servos' stiffness, "
                        "damping, friction and torque limits and its torso mass")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--trace", help="write a per-tick CSV trace here")
    p.add_argument("--plot", help="write a PNG of the recovery here: the feet before and after, the CP and CoM")
    p.set_defaults(handler="app.cli.lab:push_test")


def _limits(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("limits", help="capture limits of the robot's model")
    add_robot_args(p)
    p.add_argument("--step-length", type=finite("--step-length", 0, 1), default=None, metavar="M",
                   help="the one-step limit for a step this long (with --step-time), not the model's steps")
    p.add_argument("--step-time", type=finite("--step-time", 0.05, 2), default=None, metavar="S",
                   help="that step's swing time, lift-off to touch-down")
    p.add_argument("--duration", type=finite("--duration", 0, 5), default=0.0,
                   help="push duration [s] the impulses are for (0 = instantaneous)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler="app.cli.lab:limits")


def _envelope(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("envelope", help="largest recovered impulse per direction and strategy set")
    add_robot_args(p)
    p.add_argument("--directions", default="0,90,180,270")
    p.add_argument("--duration", type=finite("--duration", 0.001, 5), default=0.1)
    p.add_argument("--tolerance", type=finite("--tolerance", 0.001, 1), default=0.02)
    p.add_argument("--strategy-sets", default="off,ankle,ankle+hip,ankle+hip+arm")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--gains")
    p.add_argument("--plot", help="write a bar chart PNG here")
    p.add_argument("--scan", metavar="LO:HI:STEP",
                   help="also push at every impulse of this grid [N*s] and list the recovered ranges "
                        "(the bisection assumes none falls below the largest it finds)")
    p.add_argument("--plant", metavar="FILE|random:SEED",
                   help="simulate the robot as identified (pushlab identify -o FILE): its servos' stiffness, "
                        "damping, friction and torque limits and its torso mass")
    p.add_argument("--realism-seed", type=int, default=None, metavar="S",
                   help="push a robot with a real one's imperfections (push-test --realism --seed S)")
    p.add_argument("--seconds", type=finite("--seconds", 1.0, 30.0), default=3.0,  # app.lab.envelope.SECONDS
                   help="each push test's run, the push at 0.5 s [s]: a robot that stepped may fall seconds "
                        "after its landing")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler="app.cli.lab:envelope")


def _step_check(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("step-check", help="random push shapes with and without the step: pushes it loses, pushes it saves")
    add_robot_args(p)
    p.add_argument("--shapes", type=int, default=30, help="push shapes drawn at random (and the ball)")
    p.add_argument("--seed", type=int, default=1, help="seed of the shapes")
    p.add_argument("--shares", default="0.4:1.2:0.1", metavar="LO:HI:STEP",
                   help="impulses as shares of each shape's no-step limit (pushlab limits)")
    p.add_argument("--realism-seed", type=int, default=None, metavar="S",
                   help="push the robot with a real one's imperfections (push-test --realism --seed S)")
    p.add_argument("--seconds", type=finite("--seconds", 1.0, 30.0), default=3.5,  # app.lab.stepcheck.SECONDS
                   help="each push test's run, the push at 0.5 s (the ball's 0.5 s longer) [s]: a robot that "
                        "stepped may fall seconds after its landing")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler="app.cli.lab:step_check")


def _sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="the small gain sweep behind the default gains")
    add_robot_args(p)
    p.add_argument("--plane", choices=("sagittal", "lateral"), default="sagittal")
    p.add_argument("--tolerance", type=finite("--tolerance", 0.001, 1), default=0.05)
    p.add_argument("--random", type=int, default=0, metavar="N", help="random search of N gain sets instead")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--pushes", default="0:1.5:0.02", help="random search: DIRECTION:IMPULSE:DURATION,...")
    p.set_defaults(handler="app.cli.lab:sweep")


def _tune(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="tune the gains with Optuna over pushes with realism on")
    add_robot_args(p)
    p.add_argument("--trials", type=int, default=50, help="finished trials the study should hold")
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL (default sqlite in the data dir; a PostgreSQL URL shares one study "
                        "across machines)")
    p.add_argument("--study", default=None, help="study name (default <robot>-gains)")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this machine")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=finite("--seconds", 1.5, 30), default=3.0, help="length of each push test")
    p.add_argument("--preset", default=None, help="save the best gains as this preset (default tuned-<study>)")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--holdout", action="store_true", help="score default and tuned gains on held-out pushes")
    p.add_argument("--rescore", type=int, default=0, metavar="K",
                   help="take the best of the K highest trials on fresh draws of the realism (2 per trial), "
                        "not the highest trial: the highest of many noisy scores is often the luckiest")
    p.add_argument("--no-envelope", action="store_true",
                   help="skip the envelope (0.1 s pushes, 4 directions) of the defaults and of the tuned gains")
    p.add_argument("--plant", metavar="FILE|random:SEED",
                   help="simulate the robot as identified (pushlab identify -o FILE): its servos' stiffness, "
                        "damping, friction and torque limits and its torso mass")
    p.set_defaults(handler="app.cli.lab:tune")


def _virtual_robot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("virtual-robot", help="a simulated Dynamixel robot on a pseudo-terminal (Protocol 2.0)")
    add_robot_args(p)
    p.add_argument("--push-at", action="append", default=[], metavar="T:J:DIR",
                   help="push J N*s at DIR deg T s after start (repeatable); or type 'push J DIR' on stdin")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument("--plant", metavar="FILE|random:SEED",
                   help="the robot as it really is, hidden from the host: a plant file (TOML) or a random draw "
                        "(docs/hardware.md, 'The hidden plant')")
    p.add_argument("--print-plant", action="store_true", help="print the plant as JSON and exit")
    p.set_defaults(handler="app.cli.robot:virtual_robot")


def add_bus_args(p: argparse.ArgumentParser, arm_help: str) -> None:
    """``--backend``, ``--port`` and ``--arm``, as the commands that move the robot on its bus take them."""
    p.add_argument("--backend", choices=("dynamixel",), default="dynamixel", help="the robot's bus (only dynamixel)")
    p.add_argument("--port", required=True, metavar="DEVICE", help="the bus: /dev/ttyUSB0, or the virtual robot's pty")
    p.add_argument("--arm", action="store_true", help=arm_help)


def _identify(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="measure the robot on the bus and fit the simulation's plant to it "
                                        "(servo stiffness and damping, torso mass, gyro bias, bus delay)")
    add_robot_args(p)
    add_bus_args(p, "torque on and move: the robot stands on its feet, free to move, with a hand near it")
    p.add_argument("--step-deg", type=finite("--step-deg", 0.5, 8), default=4.0,
                   help="each joint group's step either way (at most 0.4 of its torque limit) [deg]")
    p.add_argument("--lean-deg", type=finite("--lean-deg", 0, 15), default=6.0,  # app.lab.identify.Excitation.lean_deg
                   help="the torso's largest lean by the hips, for its mass (0: not measured) [deg]")
    p.add_argument("--groups", default=None, help="comma list of the plant groups to step (default all)")
    p.add_argument("-o", "--output", metavar="FILE", help="write the identified plant here (TOML; --plant FILE)")
    p.add_argument("--save-recording", metavar="FILE", help="write the raw experiments here (.npz)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (the keys of --print-plant)")
    p.set_defaults(handler="app.cli.identify:identify")


def _transfer(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("transfer", help="a push grid on the robot and in the simulations: does the simulation "
                                        "predict which pushes the robot recovers?")
    add_robot_args(p)
    add_bus_args(p, "torque on and push: the robot stands on its feet, free to fall, with room around it")
    p.add_argument("--plant", metavar="FILE|random:SEED", help="the identified plant (pushlab identify -o FILE)")
    p.add_argument("--gains", help="gains file (TOML or JSON: group -> {kp, kd}); default the configuration's")
    p.add_argument("--directions", default="0,90,180,270")
    p.add_argument("--duration", type=finite("--duration", 0.02, 1), default=0.1, help="push duration [s]")
    p.add_argument("--fractions", default=",".join(f"{f:g}" for f in (0.5, 0.7, 0.9, 1.1, 1.3)),
                   help="the impulses, as fractions of each direction's envelope in the (identified) simulation")
    p.add_argument("--grid", metavar="REPORT",
                   help="push the grid of an earlier report (its \"grid\": the pushes it asked for) instead of "
                        "sizing one: the same pushes for each gains file compared")
    p.add_argument("--realism", choices=("on", "off"), default="on",
                   help="the simulations' encoder, IMU and latency realism (seed per push; default on)")
    p.add_argument("--strategies", default="ankle,hip,arm",
                   help="comma list of ankle, hip, arm, step: the controller's on the wire and in the simulations "
                        "(the grid is sized by their envelope)")
    p.add_argument("--workers", type=int, default=1, help="processes for the simulation's envelope")
    p.add_argument("-o", "--output", metavar="FILE", help="write the report here (JSON)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler="app.cli.transfer:transfer")


def _robot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robot", help="a robot's configuration: draft it from the model, check it")
    rs = p.add_subparsers(dest="robot_command", required=True)
    init = rs.add_parser("init", help="write a complete, commented robot.toml from a MuJoCo model alone")
    init.add_argument("model", help="the robot's MJCF (a MuJoCo Menagerie scene.xml, or the robot file)")
    init.add_argument("-o", "--output", default="robot.toml", help="where to write it (default %(default)s)")
    init.add_argument("--name", help="the robot's name (default: from the model's file or folder)")
    init.add_argument("--force", action="store_true", help="overwrite the output file")
    init.add_argument("--quick", action="store_true",
                      help="write the model's gains as computed, without trying them at a few scales")
    init.add_argument("--workers", type=int, default=1, help="processes for trying the gains")
    init.set_defaults(handler="app.cli.robotcfg:robot_init")
    check = rs.add_parser("check", help="validate, stand the robot, check every sign, print the limits")
    add_robot_args(check)
    check.add_argument("--seconds", type=finite("--seconds", 1, 60), default=10.0, help="how long it stands")
    check.set_defaults(handler="app.cli.robotcfg:robot_check")
    cal = rs.add_parser("calibrate", help="on the robot: find the servos mounted reversed (each joint moved a "
                                          "little, the IMU against the simulation), the IMU board's mounting tilt "
                                          "(its body turned on its own joint) and the legs' zero offsets (the torso "
                                          "swung over the feet, the accelerometer against the legs' kinematics), the "
                                          "arms' and head's (each swung, its current against the model's weights), "
                                          "and write them to the configuration")
    add_robot_args(cal)
    add_bus_args(cal, "torque on and move: the robot stands on its feet, free to move, with a hand near it")
    cal.add_argument("--joints", default=None, help="comma list of the joints to check (default all)")
    cal.add_argument("--no-imu", action="store_true", help="do not measure the IMU board's mount")
    cal.add_argument("--no-zero", action="store_true",
                     help="do not measure the legs' zero offsets (three 84 s swings of the torso over the feet)")
    cal.add_argument("--no-limbs", action="store_true",
                     help="do not measure the arms' and head's zero offsets (a 32 s swing of each joint group)")
    cal.add_argument("--plant", metavar="FILE", help="the fits' replays (the IMU's mount, the legs' zero offsets) "
                                                     "and the limbs' dry runs on these servos (pushlab identify -o "
                                                     "FILE; default the model's): calibrate again with it once "
                                                     "identified (the legs' offsets: docs/hardware.md)")
    cal.add_argument("-o", "--output", metavar="FILE",
                     help="write the configuration with the reversed servos' direction flipped, the IMU's "
                          "mount_rad set and the legs' offset_rad corrected here (the same file as "
                          "--robot-config to change it in place)")
    cal.add_argument("--json", action="store_true")
    cal.set_defaults(handler="app.cli.calibrate:robot_calibrate")


def _bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks that print numbers")
    p.add_argument("what", nargs="?", choices=("all", "sim", "server", "bus", "ui"),
                   default="all", help="sim: throughput and step costs; server: the live loop alone and under load; "
                                       "bus: the Dynamixel bus cycle on the virtual robot; ui: a dashboard slider "
                                       "to the API, in headless Chromium")
    add_robot_args(p)
    p.add_argument("--seconds", type=finite("--seconds", 1, 600), default=20.0)
    p.add_argument("--clients", type=int, default=5, help="WebSocket clients")
    p.add_argument("--rate", type=finite("--rate", 0, 1000), default=50.0, help="HTTP requests per second")
    p.add_argument("--slow-client", action="store_true", help="add a WebSocket client that stops reading for 10 s")
    p.add_argument("--soak", type=finite("--soak", 10, 86400), default=None, metavar="SECONDS",
                   help="server: run this long with pushes, gain changes, trials and downloads, and report the "
                        "loop's worst periods, ticks over 20 ms, memory at start and end, and errors")
    p.add_argument("--dashboard", choices=("auto", "on", "off"), default="auto",
                   help="server: also keep the dashboard open in headless Chromium (auto: when it is installed)")
    p.add_argument("--presses", type=int, default=20, help="ui: slider moves per measurement")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler="app.cli.bench:bench")


def _serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="the live server: runtime, HTTP API, telemetry stream, dashboard")
    add_robot_args(p)
    p.add_argument("--backend", choices=("mujoco", "dynamixel"), default="mujoco")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default loopback only)")
    p.add_argument("--port", default="8000",
                   help="HTTP port; with --backend dynamixel a device path here (--port /dev/ttyUSB0) is the bus")
    p.add_argument("--device", default=None, help="the Dynamixel bus (default: the robot config's port)")
    p.add_argument("--read-only", action="store_true", help="dynamixel: read everything, write nothing")
    p.add_argument("--latency-timer-ms", type=float, default=None,
                   help="dynamixel: the SDK's latency timer (default from the robot config; 4 for the virtual robot)")
    p.add_argument("--no-browser-ui", action="store_true", help="no viser dashboard (headless API only)")
    p.add_argument("--token-file", default=None, metavar="FILE",
                   help="the token, for a non-loopback bind (else PUSHLAB_TOKEN, else one is generated and printed)")
    p.add_argument("--token", default=None, help="the token itself (visible to other users in ps: prefer --token-file)")
    p.add_argument("--data-dir", default=None, help="presets, trials and recordings (default ~/.pushlab)")
    p.add_argument("--cors-origin", action="append", default=[], help="allow this browser origin (repeatable)")
    p.add_argument("--gains", help="initial gains file (TOML or JSON)")
    p.add_argument("--realism", action="store_true", help="simulate encoder quantisation, IMU noise, latency")
    p.add_argument("--plant", metavar="FILE|random:SEED",
                   help="simulate the robot as identified (pushlab identify -o FILE); the dashboard switches "
                        "between it and the nominal model")
    p.add_argument("--loop-nice", type=int, default=LOOP_NICE,
                   help=f"nice value of the control thread when allowed (root; default {LOOP_NICE}, lower runs first)")
    p.add_argument("--loop-rt-priority", type=int, default=LOOP_RT_PRIORITY, choices=range(0, 100), metavar="0-99",
                   help=f"SCHED_FIFO priority of the control thread when allowed (root) on a backend that does not "
                        f"busy-wait (default {LOOP_RT_PRIORITY}; 0: nice only)")
    p.add_argument("--lock-reserve-ms", type=float, default=LOCK_RESERVE_MS,
                   help="take Python's interpreter lock this long before each tick (default %(default)s; 0: off)")
    p.set_defaults(handler="app.cli.serve:serve")


COMMANDS = (_push_test, _limits, _envelope, _step_check, _sweep, _tune, _serve, _virtual_robot, _identify, _transfer, _robot, _bench)


def build_parser() -> argparse.ArgumentParser:
    """The ``pushlab`` parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="pushlab", description="Push recovery for position-controlled humanoids.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    return parser
