"""``pushlab transfer``: the push grid on the wire, then in the simulations (:mod:`app.lab.transfer`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from app.cli.args import load_gains_file, plant_from_args, robot_from_args
from app.lab.transfer import GridPush, WirePushes, agreement, format_report, push_grid, simulate, strategy_set
from app.server.timing import loop_priority
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from backends.dynamixel.push_rig import PushRig
from backends.mujoco_backend import Realism
from backends.plant import Plant
from controller.balance import parse_strategies
from controller.config import STEP
from controller.errors import ConfigError, SafetyError, UsageError
from controller.model import RobotModel


def _floats(flag: str, text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} expects numbers separated by commas, got {text!r}") from None


def grid_from_report(path: str) -> list[GridPush]:
    """The pushes an earlier ``transfer -o`` report asked for."""
    try:
        rows = json.loads(Path(path).read_text())["grid"]
        grid = [GridPush(float(r["direction_deg"]), float(r["impulse_Ns"]), float(r["duration_s"])) for r in rows]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"--grid {path}: not a transfer report with a \"grid\" ({exc})") from None
    if not grid or any(not (p.impulse_Ns > 0 and 0 < p.duration_s <= 1) for p in grid):
        raise UsageError(f"--grid {path}: its grid needs pushes with impulse_Ns > 0 and duration_s in (0, 1]")
    return grid


def transfer(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    if not args.arm:
        raise UsageError("transfer pushes the robot until it falls: stand it on its feet with room around it and a "
                         "hand near it, and pass --arm (a fall turns the torque off)")
    directions, fractions = _floats("--directions", args.directions), _floats("--fractions", args.fractions)
    if not directions or not fractions or min(fractions) <= 0:
        raise UsageError("--directions and --fractions need at least one value each; fractions > 0")
    try:
        strategies = parse_strategies(args.strategies)
    except ConfigError as exc:
        raise UsageError(f"--strategies: {exc}") from None
    set_name = strategy_set(strategies)  # a set no envelope runs is refused here, before the bus is opened
    if STEP in strategies and config.stepping is None:
        raise UsageError(f"--strategies step: {config.name} has no [stepping] section (docs/robot-config.md)")
    gains = load_gains_file(config, args.gains)
    plant = plant_from_args(args, config)
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if args.json else (lambda s: print(s, flush=True))
    if args.grid:
        grid = grid_from_report(args.grid)
        log(f"transfer: the grid of {args.grid} ({len(grid)} pushes)")
    else:
        log(f"transfer: the grid from the {'identified' if plant else 'nominal'} simulation's envelope")
        grid = push_grid(config, gains, plant, directions=directions, duration_s=args.duration, fractions=fractions,
                         workers=args.workers, strategies=strategies)
    backend = DynamixelBackend(config, dynamixel_config(config, port=args.port))
    wire, delivered = [], []
    try:
        with loop_priority() as got:
            backend.reset()
            log(f"transfer: the loop on the robot runs at {got} priority")
            rig = PushRig.find(backend)
            log("transfer: " + ("the push rig on the bus pushes" if rig else "no push rig on the bus: push by hand"))
            backend.arm()
            runner = WirePushes(backend, config, gains, rig=rig, log=log, strategies=strategies)
            for k, push in enumerate(grid, 1):
                out, push_done = runner.run(push)
                wire.append(out)
                delivered.append(push_done)
                log(f"  wire {k}/{len(grid)}: {push_done.impulse_Ns:.3f} N*s at {push_done.direction_deg:g} deg: "
                    f"{'recovered' if out.recovered else out.reason}" + (f", {out.steps} step(s)" if out.steps else ""))
            if rig is not None:  # left standing, as the next command (identify, calibrate) needs it
                backend.disarm()
                rig.stand_up()
    except SafetyError as exc:
        print(f"pushlab transfer: {exc}", file=sys.stderr)
        return 1
    finally:
        backend.close()  # torque off
    # The bus's timing as the simulation applies it: measured on these ticks, unless the plant has its own.
    latencies = list(backend.command_latencies_s)
    latency = float(np.median(latencies)) if latencies else None
    if plant is not None and plant.command_latency_s == 0 and latency:
        plant = dataclasses.replace(plant, command_latency_s=latency)
    sims: dict[str, Plant | None] = {"identified": plant} if plant is not None else {}
    sims["nominal"] = None
    report = {"robot": config.name, "plant": plant.source if plant is not None else None, "duration_s": args.duration,
              "wire_command_latency_s": None if latency is None else round(latency, 5),
              "identified_command_latency_s": None if plant is None else round(plant.command_latency_s, 5),
              "gains": (gains.to_dict() if gains else None), "realism": args.realism,
              "strategies": set_name,
              "grid": [dataclasses.asdict(p) for p in grid],
              "wire": [o.to_dict() for o in wire], "simulations": {}}
    polygon = RobotModel(config).standing_pose().support_polygon
    for name, p in sims.items():
        outs = [simulate(config, push, gains, p, Realism.typical(seed=k) if args.realism == "on" else Realism(),
                         polygon=polygon, strategies=strategies)
                for k, push in enumerate(delivered)]
        report["simulations"][name] = {**agreement(wire, outs), "outcomes": [o.to_dict() for o in outs]}
    if args.output:
        Path(args.output).write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
