"""The ``pushlab`` command line.

Subcommands: ``push-test`` (one headless push), ``limits`` (capture limits of a
model), ``envelope`` (largest recovered impulses per direction and strategy),
``sweep`` (the small gain sweep behind the default gains), ``serve`` (the live
server). Bad arguments print one clear line and exit with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tomllib
from pathlib import Path

from controller.errors import PushlabError

EXIT_USAGE = 2


class UsageError(Exception):
    """An argument that parsed but does not make sense."""


def _add_robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=None, help="shipped robot name (default surena_mini)")
    p.add_argument("--model", default=None, help="MJCF model file replacing the configuration's")
    p.add_argument("--robot-config", default=None, help="robot configuration TOML file")
    p.add_argument("--stepping", default=None, metavar="FILE",
                   help="stepping values over the robot's own ([stepping], [stepping.backward]), "
                        "e.g. robots/surena_mini/stepping-sim.toml")


def _robot(args: argparse.Namespace):  # noqa: ANN202
    from robots import resolve_robot

    if args.robot and args.robot_config:
        raise UsageError("give --robot or --robot-config, not both")
    return resolve_robot(args.robot, model=args.model, robot_config=args.robot_config, stepping=args.stepping)


def _realism(args: argparse.Namespace):  # noqa: ANN202 - mujoco is imported late, for a fast --help
    from backends.mujoco_backend import Realism

    if not args.realism:
        if args.latency_ticks is not None:
            raise UsageError("--latency-ticks needs --realism")
        return Realism()
    base = Realism.typical(args.seed)
    return base if args.latency_ticks is None else dataclasses.replace(base, latency_ticks=args.latency_ticks)


def _load_gains(config, path: str | None):  # noqa: ANN001, ANN202
    from controller.gains import Gains

    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--gains: no such file {path}")
    text = p.read_text()
    try:
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"--gains: {path} is not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}") \
            from exc
    data = data.get("gains", data)
    return Gains.from_dict(config, data)


def _finite(name: str, lo: float, hi: float):  # noqa: ANN202
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be in [{lo:g}, {hi:g}], got {text}")
        return v

    return parse


def cmd_push_test(args: argparse.Namespace) -> int:
    from app.pushtest import PushTestSpec, run_push_test
    from backends.base import BallPush, PushRequest
    from controller.balance import parse_strategies

    config = _robot(args)
    given = [x is not None for x in (args.impulse, args.force, args.ball)]
    if sum(given) != 1:
        raise UsageError("give exactly one of --impulse N*s, --force N or --ball MASS,LENGTH,ANGLE_DEG")
    push = ball = None
    if args.ball is not None:
        try:
            mass, length, angle = (float(x) for x in args.ball.split(","))
        except ValueError:
            raise UsageError(f"--ball expects MASS,LENGTH,ANGLE_DEG, got {args.ball!r}") from None
        ball = BallPush(mass=mass, length=length, angle_deg=angle, direction_deg=args.direction_deg)
    else:
        push = PushRequest(impulse=args.impulse, force=args.force, duration=args.duration,
                           direction_deg=args.direction_deg)
    spec = PushTestSpec(push=push, ball=ball, controller=args.controller == "on",
                        strategies=parse_strategies(args.strategies), gains=_load_gains(config, args.gains),
                        seconds=args.seconds, realism=_realism(args),
                        priority=args.priority)
    result = run_push_test(config, spec, trace=args.trace)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        verdict = "RECOVERED" if result["recovered"] else (
            f"FELL at {result['fell_at_s']:.2f} s" if result["fell_at_s"] is not None else "NOT RECOVERED")
        imp = result["impulse_Ns"]
        print(f"{config.name}: push {imp if imp is None else f'{imp:.3f}'} N*s at {result['direction_deg']:g} deg, "
              f"controller {result['controller']} {','.join(result['strategies'])}: {verdict}")
        settle = result["settle_time_s"]
        steps = f", {result['steps']} step{'s' if result['steps'] != 1 else ''}" if "step" in result["strategies"] else ""
        print(f"  max CP error {result['max_cp_error_m']:.3f} m, max tilt {math.degrees(result['max_tilt_rad']):.1f} deg,"
              f" settled {'never' if settle is None else f'after {settle:.2f} s'}{steps}")
    return 0


def cmd_limits(args: argparse.Namespace) -> int:
    from controller.limits import capture_limits

    config = _robot(args)
    limits = capture_limits(config, step_length_m=args.step_length, step_time_s=args.step_time,
                            duration_s=args.duration)
    if args.json:
        print(json.dumps(limits.to_dict(), indent=2))
        return 0
    print(f"{config.name}: m = {limits.mass_kg:.3f} kg, z_c = {limits.com_height_m:.4f} m, "
          f"omega = {limits.omega:.3f} 1/s")
    for name, fw in {**limits.hip, **limits.arm}.items():
        print(f"  flywheel {name:<18} I {fw.inertia:.4f} kg*m^2 (centroidal {fw.centroidal_inertia:.4f}),"
              f" tau {fw.tau_max:.2f} N*m, theta {fw.theta_max:.2f} rad,"
              f" speed {fw.omega_max:.2f} rad/s -> margin {1000 * fw.margin_m:.1f} mm")
    print(f"  largest impulses [N*s] for {'instantaneous pushes' if not args.duration else f'{args.duration:g} s pushes'}:")
    print(f"  {'direction':>9} {'edge [m]':>9} {'ankle':>8} {'+hip':>8} {'+arms':>8} {'1 step':>8}")
    for d in limits.directions:
        print(f"  {d.direction_deg:>9g} {d.edge_distance_m:>9.3f} {d.ankle_Ns:>8.3f} {d.ankle_hip_Ns:>8.3f} "
              f"{d.ankle_hip_arm_Ns:>8.3f} {d.one_step_Ns:>8.3f}")
    return 0


def cmd_envelope(args: argparse.Namespace) -> int:
    from app.envelope import STRATEGY_SETS, compute_envelope, format_envelope, print_progress

    config = _robot(args)
    try:
        directions = tuple(float(x) for x in args.directions.split(","))
    except ValueError:
        raise UsageError(f"--directions expects degrees separated by commas, got {args.directions!r}") from None
    sets = tuple(s.strip() for s in args.strategy_sets.split(","))
    unknown = [s for s in sets if s not in STRATEGY_SETS]
    if unknown:
        raise UsageError(f"--strategy-sets: unknown {', '.join(unknown)}; valid: {', '.join(STRATEGY_SETS)}")
    scan: tuple[float, ...] = ()
    if args.scan:
        from app.envelope import scan_grid

        try:
            lo, hi, step = (float(x) for x in args.scan.split(":"))
            scan = scan_grid(lo, hi, step)
        except ValueError as exc:
            raise UsageError(f"--scan expects LO:HI:STEP in N*s (e.g. 1.6:2.4:0.01): {exc}") from None
    env = compute_envelope(config, directions=directions, duration_s=args.duration, tolerance_Ns=args.tolerance,
                           workers=args.workers, strategy_sets=sets, gains=_load_gains(config, args.gains),
                           progress=None if args.json else print_progress, scan=scan)
    if args.plot:
        from app.plots import plot_envelope

        plot_envelope(env, args.plot)
    print(json.dumps(env, indent=2) if args.json else format_envelope(env))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from app.sweep import default_grid, random_search, sweep

    config = _robot(args)
    if args.random:
        try:
            pushes = [tuple(float(v) for v in p.split(":")) for p in args.pushes.split(",")]
        except ValueError:
            raise UsageError("--pushes expects DIRECTION:IMPULSE:DURATION,...") from None
        if not all(len(p) == 3 for p in pushes):
            raise UsageError("--pushes expects DIRECTION:IMPULSE:DURATION,...")
        results = random_search(config, args.plane, pushes, samples=args.random, seed=args.seed,
                                log=lambda m: print(m, file=sys.stderr))
        print(json.dumps(results[:5], indent=2))
        return 0
    gains = sweep(config, args.plane, default_grid(), tolerance=args.tolerance)
    print(json.dumps(gains.to_dict(), indent=2))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from app.bench import bench_server, bench_sim, format_server, format_sim

    robot_args = []
    for flag in ("robot", "model", "robot_config", "stepping"):
        value = getattr(args, flag)
        if value:
            robot_args += [f"--{flag.replace('_', '-')}", value]
    results: dict = {}
    dashboard = False
    if args.what in ("server", "all") and args.dashboard != "off":
        from app.bench import dashboard_available

        why_not = dashboard_available()
        if why_not is not None and args.dashboard == "on":
            raise UsageError(f"--dashboard on: {why_not}")
        dashboard = why_not is None
        if why_not is not None:
            results["dashboard_skipped"] = why_not
    if args.what == "bus":
        from app.bench import bench_bus, format_bus

        results["bus"] = bench_bus(_robot(args))
        print(json.dumps(results, indent=2) if args.json else format_bus(results["bus"]))
        return 0
    if args.what in ("sim", "all"):
        results["sim"] = bench_sim(_robot(args), seconds=args.seconds)
        if not args.json:
            print(format_sim(results["sim"]), flush=True)
    if args.what in ("server", "all"):
        if args.what == "all":
            results["server_alone"] = bench_server(seconds=args.seconds, clients=0, rate=0, robot_args=robot_args)
            if not args.json:
                print(format_server(results["server_alone"]), flush=True)
        results["server"] = bench_server(seconds=args.seconds, clients=args.clients, rate=args.rate,
                                         robot_args=robot_args, slow_client=args.slow_client, dashboard=dashboard)
        if not args.json:
            print(format_server(results["server"]))
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from pathlib import Path as _Path

    from app.presets import PresetStore
    from app.tune import HELD_OUT_PUSHES, score, tune
    from controller.gains import Gains

    config = _robot(args)
    data_dir = _Path(args.data_dir).expanduser() if args.data_dir else _Path.home() / ".pushlab"
    data_dir.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{data_dir / 'tune.db'}"
    study = args.study or f"{config.name}-gains"
    result = tune(config, storage=storage, study=study, trials=args.trials, workers=args.workers, seed=args.seed,
                  seconds=args.seconds)
    tuned = Gains.from_dict(config, result["gains"])
    preset = args.preset or f"tuned-{study}"
    PresetStore(data_dir, config).save(preset, tuned)
    result["preset"] = preset
    if args.holdout:
        result["held_out_pushes"] = [list(p) for p in HELD_OUT_PUSHES]
        result["held_out_score_default"] = round(score(config, Gains.defaults(config), HELD_OUT_PUSHES,
                                                       seed=1000, seconds=args.seconds), 4)
        result["held_out_score_tuned"] = round(score(config, tuned, HELD_OUT_PUSHES, seed=1000,
                                                     seconds=args.seconds), 4)
    print(json.dumps(result, indent=2))
    return 0


def cmd_virtual_robot(args: argparse.Namespace) -> int:
    import time as _time

    from backends.base import PushRequest
    from backends.dynamixel.virtual import VirtualRobot, parse_command

    config = _robot(args)
    robot = VirtualRobot(config, seed=args.seed)
    robot.start()
    print(f"pushlab virtual-robot: {config.name} on {robot.device} (Protocol 2.0, "
          f"{len(robot.servos)} servos + IMU id {robot.dx.imu.id if robot.dx.imu else '-'})", flush=True)
    print(robot.device, flush=True)
    pushes = []
    for spec in args.push_at:
        try:
            t, j, d = (float(v) for v in spec.split(":"))
        except ValueError:
            raise UsageError(f"--push-at expects SECONDS:IMPULSE:DIRECTION_DEG, got {spec!r}") from None
        pushes.append((t, j, d))
    start = _time.monotonic()
    import select

    try:
        while True:
            now = _time.monotonic() - start
            for p in [p for p in pushes if p[0] <= now]:
                robot.push(PushRequest(impulse=p[1], direction_deg=p[2]))
                print(f"pushed {p[1]} N*s at {p[2]} deg", flush=True)
                pushes.remove(p)
            if sys.stdin.closed:  # no console (stdin at its end): just keep the robot running
                _time.sleep(0.05)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pushlab", description="Push recovery for position-controlled humanoids.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("push-test", help="one headless push test on the MuJoCo backend")
    _add_robot_args(p)
    p.add_argument("--impulse", type=_finite("--impulse", 0, 1000), help="push impulse [N*s]")
    p.add_argument("--force", type=_finite("--force", 0, 1000), help="push force [N]")
    p.add_argument("--duration", type=_finite("--duration", 0.001, 5), default=0.1, help="push duration [s]")
    p.add_argument("--direction-deg", type=_finite("--direction-deg", -360, 360), default=0.0,
                   help="0 = pushed forward, 90 = pushed to its left")
    p.add_argument("--ball", help="swinging-ball push MASS,LENGTH,ANGLE_DEG (kg, m, deg)")
    p.add_argument("--controller", choices=("on", "off"), default="on")
    p.add_argument("--strategies", default="ankle,hip,arm", help="comma list of ankle, hip, arm, step")
    p.add_argument("--gains", help="gains file (TOML or JSON: group -> {kp, kd})")
    p.add_argument("--seconds", type=_finite("--seconds", 1, 120), default=4.0, help="run length [s]")
    p.add_argument("--realism", action="store_true", help="encoder quantisation, IMU noise, latency, deadband")
    p.add_argument("--latency-ticks", type=int, choices=(0, 1, 2, 3),
                   help="with --realism: command latency in control ticks (default 1)")
    p.add_argument("--priority", action="store_true", help="strategy priority: hip and arms only near the edge")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--trace", help="write a per-tick CSV trace here")
    p.set_defaults(func=cmd_push_test)

    p = sub.add_parser("limits", help="capture limits of the robot's model")
    _add_robot_args(p)
    p.add_argument("--step-length", type=_finite("--step-length", 0, 1), default=0.10)
    p.add_argument("--step-time", type=_finite("--step-time", 0.05, 2), default=0.3)
    p.add_argument("--duration", type=_finite("--duration", 0, 5), default=0.0,
                   help="push duration [s] the impulses are for (0 = instantaneous)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_limits)

    p = sub.add_parser("envelope", help="largest recovered impulse per direction and strategy set")
    _add_robot_args(p)
    p.add_argument("--directions", default="0,90,180,270")
    p.add_argument("--duration", type=_finite("--duration", 0.001, 5), default=0.1)
    p.add_argument("--tolerance", type=_finite("--tolerance", 0.001, 1), default=0.02)
    p.add_argument("--strategy-sets", default="off,ankle,ankle+hip,ankle+hip+arm")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--gains")
    p.add_argument("--plot", help="write a bar chart PNG here")
    p.add_argument("--scan", metavar="LO:HI:STEP",
                   help="also push at every impulse of this grid [N*s] and list the recovered ranges "
                        "(the bisection assumes none falls below the largest it finds)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_envelope)

    p = sub.add_parser("sweep", help="the small gain sweep behind the default gains")
    _add_robot_args(p)
    p.add_argument("--plane", choices=("sagittal", "lateral"), default="sagittal")
    p.add_argument("--tolerance", type=_finite("--tolerance", 0.001, 1), default=0.05)
    p.add_argument("--random", type=int, default=0, metavar="N", help="random search of N gain sets instead")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--pushes", default="0:1.5:0.02", help="random search: DIRECTION:IMPULSE:DURATION,...")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("tune", help="tune the gains with Optuna over pushes with realism on")
    _add_robot_args(p)
    p.add_argument("--trials", type=int, default=50, help="finished trials the study should hold")
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL (default sqlite in the data dir; a PostgreSQL URL shares one study "
                        "across machines)")
    p.add_argument("--study", default=None, help="study name (default <robot>-gains)")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this machine")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=_finite("--seconds", 1.5, 30), default=3.0, help="length of each push test")
    p.add_argument("--preset", default=None, help="save the best gains as this preset (default tuned-<study>)")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--holdout", action="store_true", help="score default and tuned gains on held-out pushes")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("virtual-robot", help="a simulated Dynamixel robot on a pseudo-terminal (Protocol 2.0)")
    _add_robot_args(p)
    p.add_argument("--push-at", action="append", default=[], metavar="T:J:DIR",
                   help="push J N*s at DIR deg T s after start (repeatable); or type 'push J DIR' on stdin")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.set_defaults(func=cmd_virtual_robot)

    p = sub.add_parser("bench", help="benchmarks that print numbers")
    p.add_argument("what", nargs="?", choices=("all", "sim", "server", "bus"), default="all",
                   help="sim: throughput and step costs; server: the live loop alone and under load; "
                        "bus: the Dynamixel bus cycle on the virtual robot")
    _add_robot_args(p)
    p.add_argument("--seconds", type=_finite("--seconds", 1, 600), default=20.0)
    p.add_argument("--clients", type=int, default=5, help="WebSocket clients")
    p.add_argument("--rate", type=_finite("--rate", 0, 1000), default=50.0, help="HTTP requests per second")
    p.add_argument("--slow-client", action="store_true", help="add a WebSocket client that stops reading for 10 s")
    p.add_argument("--dashboard", choices=("auto", "on", "off"), default="auto",
                   help="server: also keep the dashboard open in headless Chromium (auto: when it is installed)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    try:
        from app.serve import add_serve_parser
    except ImportError:  # the server's dependencies are part of the install; keep the CLI usable
        pass
    else:
        add_serve_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, PushlabError, ValueError) as exc:
        print(f"pushlab {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
