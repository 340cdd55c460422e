"""``pushlab robot init`` and ``pushlab robot check``: a new robot's configuration."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.cli.args import robot_from_args
from app.lab.robot_check import check_robot
from app.lab.robot_init import draft_config
from controller.errors import UsageError


def robot_init(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists; give --force to overwrite it, or -o another file")
    if not Path(args.model).is_file():
        raise UsageError(f"no such model file: {args.model}")
    start = time.monotonic()

    def progress(what: str) -> None:
        print(f"  ... {what} ({time.monotonic() - start:.0f} s)", file=sys.stderr, flush=True)

    print(f"pushlab robot init: reading {args.model}", file=sys.stderr, flush=True)
    draft = draft_config(args.model, out, name=args.name, try_gains=not args.quick, workers=args.workers,
                         progress=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(draft.text)
    print(f"{draft.name}: wrote {out} in {time.monotonic() - start:.0f} s")
    for key, signs in draft.groups.items():
        print(f"  {key:<18} " + ", ".join(f"{j} {s:+d}" for j, s in signs.items()))
    for choice in draft.choices:
        row = choice.chosen_Ns
        print(f"  {choice.plane}: gains x{choice.scale[0]:g} (kd x{choice.scale[1]:g}) recover "
              + ", ".join(f"{d:g} deg {row[d]:.2f}" for d in sorted(row))
              + " N*s (passive " + ", ".join(f"{choice.passive_Ns[d]:.2f}" for d in sorted(row)) + ")")
    for w in draft.warnings:
        print(f"  warning: {w}")
    print(f"next: pushlab robot check --robot-config {out}")
    return 0


def robot_check(args: argparse.Namespace) -> int:
    config = robot_from_args(args)
    report = check_robot(config, stand_s=args.seconds)
    for line in report.lines():
        print(line)
    print(f"{config.name}: {'PASSED' if report.passed else 'FAILED'}")
    return 0 if report.passed else 1
