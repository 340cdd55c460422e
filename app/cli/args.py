"""What the command groups make of their arguments: the robot, realism, a gains file."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

from backends.mujoco_backend import Realism, build_model
from backends.plant import Plant, load_plant, unsimulated
from controller.config import RobotConfig
from controller.errors import UsageError
from controller.gains import Gains
from robots import resolve_robot

__all__ = ["UsageError", "comma_list", "load_gains_file", "plant_from_args", "realism_from_args", "robot_argv", "robot_from_args"]


def robot_from_args(args: argparse.Namespace) -> RobotConfig:
    """The robot configuration the robot flags name."""
    if args.robot and args.robot_config:
        raise UsageError("give --robot or --robot-config, not both")
    return resolve_robot(args.robot, model=args.model, robot_config=args.robot_config, stepping=args.stepping)


def robot_argv(args: argparse.Namespace) -> list[str]:
    """The robot flags as given, for a command that starts another pushlab process."""
    out: list[str] = []
    for flag in ("robot", "model", "robot_config", "stepping"):
        value = getattr(args, flag)
        if value:
            out += [f"--{flag.replace('_', '-')}", value]
    return out


def realism_from_args(args: argparse.Namespace) -> Realism:
    """``--realism`` (with ``--seed`` and ``--latency-ticks``) as a :class:`Realism`."""
    if not args.realism:
        if args.latency_ticks is not None:
            raise UsageError("--latency-ticks needs --realism")
        return Realism()
    base = Realism.typical(args.seed)
    return base if args.latency_ticks is None else dataclasses.replace(base, latency_ticks=args.latency_ticks)


def plant_from_args(args: argparse.Namespace, config: RobotConfig) -> Plant | None:
    """``--plant FILE`` (what ``pushlab identify -o`` wrote) or ``--plant random:SEED``; None
    without it. Says on stderr which of the plant's values the simulation does not apply."""
    spec = getattr(args, "plant", None)
    if spec is None:
        return None
    plant = load_plant(spec, config, build_model(config, shared=True))
    left = unsimulated(plant)
    if left:
        print(f"--plant {spec}: the simulation applies the servos, the joints' offsets, the IMU's mounting, bias "
              f"and latency and the torso; not {', '.join(left)}", file=sys.stderr)
    return plant


def comma_list(text: str | None, valid: Sequence[str], flag: str, what: str) -> list[str] | None:
    """A flag's comma list of names, each one of ``valid``; None when the flag is not given."""
    if not text:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise UsageError(f"{flag}: no {what} {', '.join(unknown)}; {what}s: {', '.join(valid)}")
    return names


def load_gains_file(config: RobotConfig, path: str | None) -> Gains | None:
    """A gains file (TOML or JSON, group -> {kp, kd}, optionally under ``gains``), validated
    against the robot's bounds; None when no path is given."""
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--gains: no such file {path}")
    text = p.read_text()
    kind = "JSON" if p.suffix == ".json" else "TOML"
    try:
        data = json.loads(text) if kind == "JSON" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"--gains: {path} is not valid {kind}: {exc}") from exc
    return Gains.from_dict(config, data.get("gains", data))

