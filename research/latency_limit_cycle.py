"""How much command latency a set of gains stands, and how much the wire has.

    python -m research.latency_limit_cycle [--gains FILE] [--latencies-ms 0,4,6,8,10]

1. The robot unpushed for 4 s in the simulation, the controller on, with each command latency
   (the plant's ``bus.command_latency_s``, exact sensors and ``--realism``'s noise): the
   estimated CP error's and the ``sagittal.shoulder`` output's standard deviation over the
   last 2 s. Gains that stand still read a millimetre or less; a limit cycle reads centimetres
   and radians.
2. The same 4 s on the virtual Dynamixel robot's wire (``pushlab virtual-robot``, the host at
   the control rate through the real backend), and the backend's command latency (a tick's
   reading start to its goals sent), median.
3. Five goal steps of one elbow (0.15 rad) on the wire, read back every tick, against the same
   step in the simulation at command latencies of 0 to 24 ms: which latency the wire's
   response matches best (the goal-to-joint delay of the wire, the reading's age included).

``surena_mini``'s defaults on 2026-12-24: 0.5 mm / 0.12 rad at 4 ms, 6.9 mm / 1.5 rad at 6 ms,
10.6 mm / 2.2 rad at 10 ms; on the wire 15.7-17.8 mm / 3.1-3.4 rad with 2.5-3.0 ms of command
latency; the elbow's step matched 4 ms best. ``gains-hardware.toml``: 0.0-1.2 mm in the
simulation at 4 and 10 ms, 0.1 mm on the wire (docs/hardware.md, "transfer").
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import time

import numpy as np

from app.cli.args import load_gains_file
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from backends.mujoco_backend import MuJoCoBackend, Realism, build_model
from backends.plant import plant_from_dict
from controller.balance import BalanceController
from controller.gains import Gains
from controller.types import Command
from robots import resolve_robot


def stand(config, backend, gains: Gains | None, wire: bool, ticks: int = 400) -> tuple[float, float]:
    """The estimated CP error's and the shoulder output's standard deviation, last half [m, rad]."""
    ctrl = BalanceController(config, gains=gains)
    obs = backend.reset()
    ctrl.reset(obs.q)
    shoulder = config.group_keys.index("sagittal.shoulder")
    cp, out = [], []
    t0 = time.monotonic()
    for k in range(ticks):
        if wire:
            delay = t0 + k * config.control_period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            obs = backend.sense()
        step = ctrl.step(obs)
        after = backend.step(step.command)
        if not wire:
            obs = after
        if step.estimate is not None:
            cp.append(step.estimate.cp[0] - step.cp_ref[0])
            out.append(step.group_u[shoulder])
    half = ticks // 2
    return float(np.std(cp[-half:])), float(np.std(out[-half:]))


def elbow_steps(config, backend, wire: bool, step: float = 0.15) -> np.ndarray:
    """The elbow's reading from a tick before its goal steps, relative to it [rad] (30 ticks)."""
    j = config.joints.index("r_elbow")
    q0 = np.array(config.nominal_vector())
    obs = backend.reset()
    rows = []
    t0 = time.monotonic()
    for k in range(60):
        if wire:
            delay = t0 + k * config.control_period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            obs = backend.sense()
        goal = q0.copy()
        if k >= 20:
            goal[j] -= step
        rows.append(obs.q[j])
        after = backend.step(Command(goal))
        if not wire:
            obs = after
    r = np.array(rows)
    return r[19:49] - r[19]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gains", default=None, help="gains file (default: the robot's defaults)")
    p.add_argument("--latencies-ms", default="0,4,6,8,10")
    args = p.parse_args()
    config = resolve_robot("surena_mini")
    gains = load_gains_file(config, args.gains)
    model = build_model(config, shared=True)
    noisy = dataclasses.replace(Realism.typical(seed=1), latency_ticks=0, deadband=0.0, gyro_bias=0.0)

    def plant(latency_s: float):
        return plant_from_dict({"bus": {"command_latency_s": latency_s}}, config, model)

    for ms in [float(x) for x in args.latencies_ms.split(",")]:
        for name, realism in (("exact", Realism()), ("noise", noisy)):
            cp, sh = stand(config, MuJoCoBackend(config, plant=plant(ms / 1000), realism=realism), gains, False)
            print(f"simulation, {ms:4.1f} ms, {name}: CP error std {cp * 1000:5.1f} mm, shoulder std {sh:.2f} rad")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "virtual-robot"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdout.readline()
    device = proc.stdout.readline().strip()
    try:
        b = DynamixelBackend(config, dynamixel_config(config, port=device))
        b.reset()
        b.arm()
        cp, sh = stand(config, b, gains, True)
        print(f"wire: CP error std {cp * 1000:.1f} mm, shoulder std {sh:.2f} rad, command latency "
              f"{1000 * float(np.median(b.command_latencies_s)):.1f} ms median")
        wire = np.mean([elbow_steps(config, b, True) for _ in range(5)], axis=0)
        b.close()
    finally:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        proc.wait(timeout=10)
    fits = []
    for ms in range(0, 25, 2):
        sim = elbow_steps(config, MuJoCoBackend(config, plant=plant(ms / 1000)), False)
        fits.append((float(np.sqrt(np.mean((sim - wire) ** 2))), ms))
        print(f"elbow step, simulation at {ms:2d} ms: {fits[-1][0] * 1000:.2f} mrad RMS from the wire's")
    print(f"the wire's elbow step matches {min(fits)[1]} ms of command latency best")


if __name__ == "__main__":
    main()
