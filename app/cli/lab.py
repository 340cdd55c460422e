"""The lab commands: ``push-test``, ``limits``, ``envelope``, ``step-check``, ``sweep`` and ``tune``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.cli.args import load_gains_file, plant_from_args, realism_from_args, robot_from_args
from app.cli.progress import Progress
from app.lab.envelope import STRATEGY_SETS, compute_envelope, format_envelope, scan_grid
from app.lab.pushtest import PushTestSpec, run_push_test
from app.lab.sweep import default_grid, random_search
from app.lab.sweep import sweep as run_sweep
from app.lab.tune import HELD_OUT, ladder_score
from app.lab.tune import tune as run_tune
from app.server.presets import PresetStore
from backends.base import BallPush, PushRequest
from backends.plant import Plant
from controller.balance import parse_strategies
from controller.config import RobotConfig
from controller.errors import ConfigError, UsageError
from controller.gains import Gains
from controller.limits import capture_limits
from controller.model import RobotModel
from controller.stepping.reach import step_capability


def push_test(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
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
                        strategies=parse_strategies(args.strategies), gains=load_gains_file(config, args.gains),
                        seconds=args.seconds, realism=realism_from_args(args), priority=args.priority,
                        plant=plant_from_args(args, config))
    result = run_push_test(config, spec, trace=args.trace, plot=args.plot)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
        return 0
    print(f"{config.name}: {result.summary()}")
    return 0


def limits(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    if (args.step_length is None) != (args.step_time is None):
        raise UsageError("give --step-length and --step-time together (or neither: the model's steps)")
    rm = RobotModel(config)
    step, why_not = None, None
    if args.step_length is None:
        try:
            step = step_capability(config, rm)
        except ConfigError as exc:
            why_not = str(exc)
    lim = capture_limits(config, rm, step=step, step_length_m=args.step_length, step_time_s=args.step_time,
                         duration_s=args.duration)
    if args.json:
        print(json.dumps(lim.to_dict(), indent=2))
        return 0
    print(f"{config.name}: m = {lim.mass_kg:.3f} kg, z_c = {lim.com_height_m:.4f} m, omega = {lim.omega:.3f} 1/s")
    for name, fw in {**lim.hip, **lim.arm}.items():
        print(f"  flywheel {name:<18} I {fw.inertia:.4f} kg*m^2 (centroidal {fw.centroidal_inertia:.4f}),"
              f" tau {fw.tau_max:.2f} N*m, theta {fw.theta_max:.2f} rad,"
              f" speed {fw.omega_max:.2f} rad/s -> margin {1000 * fw.margin_m:.1f} mm")
    sources = sorted({(fw.tau_source, fw.omega_source) for fw in {**lim.hip, **lim.arm}.values()})
    for tau_source, omega_source in sources:
        print(f"  torque from {tau_source}; speed from {omega_source}")
    if step is not None:
        print(f"  a step, from the model: legs {step.leg_length_m:.3f} m (hips {step.hip_height_m:.3f} m up), "
              f"pelvis {100 * step.sink_m:.1f} cm lower, foot {100 * step.lift_m:.1f} cm up mid-swing, "
              f"joints at most {step.speed_rad_s:.2f} rad/s ({step.speed_source})")
        for name, moves in step.moves.items():
            if moves:
                print(f"    {name:<8} up to {100 * moves[-1].length_m:.1f} cm in {moves[-1].swing_time_s:.3f} s, "
                      + ", ".join(f"{100 * mv.length_m:.1f} cm in {mv.swing_time_s:.3f} s" for mv in moves[:-1]))
    elif why_not is not None:
        print(f"  no one-step limit: {why_not}")
    what = "instantaneous pushes" if not args.duration else f"{args.duration:g} s pushes"
    print(f"  largest impulses [N*s] for {what}:")
    print(f"  (stiff: ankle, hip and arms for a body that tips as one piece, pushed {lim.push_height_m:.3f} m up,"
          f" {lim.push_height_m / lim.com_height_m:.2f} z_c; docs/control.md)")
    print(f"  {'direction':>9} {'edge [m]':>9} {'ankle':>8} {'+hip':>8} {'+arms':>8} {'stiff':>8} {'1 step':>8}  the step")
    for d in lim.directions:
        one, how = "-", ""
        if d.one_step_Ns is not None:
            one = f"{d.one_step_Ns:.3f}"
            how = ("no step captures more" if d.one_step_length_m is None or d.one_step_time_s is None
                   else f"{100 * d.one_step_length_m:.1f} cm in {d.one_step_time_s:.3f} s")
        print(f"  {d.direction_deg:>9g} {d.edge_distance_m:>9.3f} {d.ankle_Ns:>8.3f} {d.ankle_hip_Ns:>8.3f} "
              f"{d.ankle_hip_arm_Ns:>8.3f} {d.stiff_body_Ns:>8.3f} {one:>8}  {how}")
    return 0


def envelope(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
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
        try:
            lo, hi, step = (float(x) for x in args.scan.split(":"))
            scan = scan_grid(lo, hi, step)
        except ValueError as exc:
            raise UsageError(f"--scan expects LO:HI:STEP in N*s (e.g. 1.6:2.4:0.01): {exc}") from None
    plant = plant_from_args(args, config)
    with Progress("envelope", enabled=not args.json) as progress:
        env = compute_envelope(config, directions=directions, duration_s=args.duration, tolerance_Ns=args.tolerance,
                               workers=args.workers, strategy_sets=sets, gains=load_gains_file(config, args.gains),
                               progress=progress, scan=scan, plant=plant, realism_seed=args.realism_seed,
                               seconds=args.seconds)
    if args.plot:
        from app.lab.plots import plot_envelope  # matplotlib is the [plot] extra

        plot_envelope(env, args.plot)
    print(json.dumps(env, indent=2) if args.json else format_envelope(env))
    return 0


def step_check(args: argparse.Namespace) -> int:
    from app.lab.stepcheck import format_step_check
    from app.lab.stepcheck import step_check as check

    config = robot_from_args(args)
    if config.stepping is None:
        raise UsageError(f"{config.name} has no [stepping] table: there is no step to check")
    if not 1 <= args.shapes <= 500:
        raise UsageError(f"--shapes must be in [1, 500], got {args.shapes}")
    try:
        lo, hi, step = (float(x) for x in args.shares.split(":"))
        shares = scan_grid(lo, hi, step)
    except ValueError as exc:
        raise UsageError(f"--shares expects LO:HI:STEP (e.g. 0.4:1.2:0.1): {exc}") from None
    with Progress("step-check", enabled=not args.json) as progress:
        result = check(config, shapes=args.shapes, seed=args.seed, shares=shares, workers=args.workers,
                       realism_seed=args.realism_seed, seconds=args.seconds, progress=progress)
    print(json.dumps(result, indent=2) if args.json else format_step_check(result))
    return 0


def sweep(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    if args.random:
        try:
            pushes = [(float(d), float(j), float(t)) for d, j, t in (p.split(":") for p in args.pushes.split(","))]
        except ValueError:
            raise UsageError("--pushes expects DIRECTION:IMPULSE:DURATION,...") from None
        with Progress("random search") as progress:
            results = random_search(config, args.plane, pushes, samples=args.random, seed=args.seed,
                                    log=progress.log, progress=progress)
        print(json.dumps(results[:5], indent=2))
        return 0
    with Progress("sweep") as progress:
        gains = run_sweep(config, args.plane, default_grid(), tolerance=args.tolerance, log=progress.log,
                          progress=progress)
    print(json.dumps(gains.to_dict(), indent=2))
    return 0


def _envelope_row(config: RobotConfig, gains: Gains, workers: int, tolerance: float,
                  plant: Plant | None = None) -> dict[float, dict]:
    env = compute_envelope(config, strategy_sets=("ankle+hip+arm",), gains=gains, workers=workers,
                           tolerance_Ns=tolerance, plant=plant)
    return {r["direction_deg"]: r for r in env["rows"]}


def tune(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    data_dir = Path(args.data_dir).expanduser() if args.data_dir else Path.home() / ".pushlab"
    data_dir.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{data_dir / 'tune.db'}"
    plant = plant_from_args(args, config)
    # A study is the gains of one robot as simulated: an identified plant gets its own.
    study = args.study or (f"{config.name}-gains" if plant is None else
                           f"{config.name}-gains-{Path(args.plant).stem.replace('random:', 'random-')}")
    # Bisected to 0.5 % of the smallest limit: a G1's 20 N*s need no 0.02 N*s steps.
    tolerance = max(0.02, 0.005 * min(d.ankle_hip_arm_Ns for d in capture_limits(config, duration_s=0.1).directions))
    before = None if args.no_envelope else _envelope_row(config, Gains.defaults(config), args.workers, tolerance,
                                                         plant)
    with Progress("tune", unit="trial") as progress:
        result = run_tune(config, storage=storage, study=study, trials=args.trials, workers=args.workers,
                          seed=args.seed, seconds=args.seconds, progress=progress, plant=plant,
                          rescore=args.rescore)
    tuned = Gains.from_dict(config, result["gains"])
    preset = args.preset or f"tuned-{study}"
    PresetStore(data_dir, config).save(preset, tuned)
    result["preset"] = preset
    if args.holdout:
        result["held_out"] = {"directions": list(HELD_OUT.directions), "fractions": list(HELD_OUT.fractions)}
        result["held_out_score_default"] = round(ladder_score(config, Gains.defaults(config), HELD_OUT,
                                                              seed=1000, seconds=args.seconds, plant=plant), 4)
        result["held_out_score_tuned"] = round(ladder_score(config, tuned, HELD_OUT, seed=1000,
                                                            seconds=args.seconds, plant=plant), 4)
    if before is not None:
        after = _envelope_row(config, tuned, args.workers, tolerance, plant)
        result["envelope"] = {f"{d:g}": {"limit_Ns": row["limit_Ns"],
                                         "defaults_Ns": row["recovered_Ns"], "defaults_ratio": row["ratio"],
                                         "tuned_Ns": after[d]["recovered_Ns"], "tuned_ratio": after[d]["ratio"]}
                              for d, row in before.items()}
    print(json.dumps(result, indent=2))
    return 0


__all__ = ["envelope", "limits", "push_test", "step_check", "sweep", "tune"]
