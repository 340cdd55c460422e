"""How far calibrate's leg swings take the feet's centre of pressure, without the wire.

    python -m research.zero_tip [--robot surena_mini] [--model PATH] [--seeds nominal,8989,11]
                                [--kinds thigh,shank] [--hz 0.1,0.3,0.5,0.8,1.0]

For each plant (``nominal`` or a random plant's seed; its zero offsets left out): the
sagittal ankles' stiffness against the model's; the centre of pressure's swing per mm of the
torso's travel at each frequency (a 5 mm thigh swing, as :class:`app.lab.calibrate_tip.TipGauge`
reads it from the ankles' torques); and each full swing's peak share of the way to the soles'
edge, and whether the robot tipped (its torso 20 deg from where it stood).

Measured 2026-12-25 on surena_mini (12 s): the nominal plant's centre of pressure 1.4, 2.5 and
6.6 mm per mm at 0.1, 0.5 and 0.8 Hz, its 20 mm swings 0.71 of the way to the edge;
random:8989's (ankles 0.66) 2.7, 5.9 and 16.6: its sway on the ankles resonates near 0.85 Hz,
and both 20 mm swings tipped it (1.7); random:4446 (0.85) 1.02-1.06, standing; random:7
(1.26) 0.54.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from app.lab import calibrate_zero as cz
from app.lab.calibrate_tip import TipGauge
from backends.mujoco_backend import MuJoCoBackend, build_model
from backends.plant import nominal_plant, random_plant
from controller.model import RobotModel
from controller.types import Command
from robots import resolve_robot


def per_mm(config, plant, rm: RobotModel, gauge: TipGauge, hz: float, size: float = 0.005) -> float:
    """The centre of pressure's swing [m] per m of a thigh swing's travel at ``hz``."""
    b = MuJoCoBackend(config, plant=plant)
    b.reset()
    dt, q0, vec = config.control_period_s, rm.q_nominal.copy(), cz.swing_vector(rm, "thigh", size)
    for _ in range(round(2.0 / dt)):
        b.step(Command(q0))
    w, ts, xs = 2.0 * math.pi * hz, [], []
    for k in range(round((3.0 + 4.0 / hz) / dt)):
        t = k * dt
        goal = q0 + vec * min(1.0, t / 3.0) * math.sin(w * t)
        obs = b.step(Command(goal))
        if t > 3.0 + 1.0 / hz:
            ts.append(t)
            xs.append(gauge.ahead(obs.q, goal))
    b.close()
    t = np.array(ts)
    coef, *_ = np.linalg.lstsq(np.stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)], axis=1), np.array(xs), rcond=None)
    return float(np.hypot(coef[1], coef[2])) / size


def full_swing(config, plant, rm: RobotModel, gauge: TipGauge, kind: str, seconds: float = 20.0) -> tuple[float, bool]:
    """A full swing's peak share of the way to the soles' edge, and whether the robot tipped."""
    b = MuJoCoBackend(config, plant=plant)
    b.reset()
    dt, q0 = config.control_period_s, rm.q_nominal.copy()
    for _ in range(round(2.0 / dt)):
        b.step(Command(q0))
    at, _ = cz.swing_plan(q0, cz.swing_vector(rm, kind), np.ones(len(q0)))
    site = rm.imu_site
    up0 = b.data.site_xmat[site].reshape(3, 3)[2].copy()
    peak, tipped = 0.0, False
    for k in range(round(seconds / dt)):
        goal = at(k * dt)
        obs = b.step(Command(goal))
        peak = max(peak, gauge.share(gauge.ahead(obs.q, goal)))
        if float(b.data.site_xmat[site].reshape(3, 3)[2] @ up0) < math.cos(math.radians(20.0)):
            tipped = True
            break
    b.close()
    return peak, tipped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model", default=None)
    ap.add_argument("--seeds", default="nominal,8989,11")
    ap.add_argument("--kinds", default="thigh,shank")
    ap.add_argument("--hz", default="0.1,0.3,0.5,0.8,1.0")
    args = ap.parse_args()
    config = resolve_robot(args.robot, model=args.model)
    model = build_model(config)
    rm = RobotModel(config, model)
    gauge = TipGauge(rm)
    nominal = nominal_plant(config, model)
    for seed in args.seeds.split(","):
        plant = nominal if seed == "nominal" else random_plant(config, model, int(seed))
        plant = dataclasses.replace(plant, zero_offset_rad={}, reversed_joints=(), tilt_bias_rad=(0.0, 0.0),
                                    imu_latency_s=0.0)
        ankle = plant.servo["sagittal.ankle"].stiffness_Nm_per_rad / nominal.servo["sagittal.ankle"].stiffness_Nm_per_rad
        freq = " ".join(f"{hz}:{per_mm(config, plant, rm, gauge, float(hz)):.1f}" for hz in args.hz.split(","))
        swings = " ".join(f"{kind} {p:.2f}{' TIPPED' if t else ''}"
                          for kind in args.kinds.split(",") for p, t in [full_swing(config, plant, rm, gauge, kind)])
        print(f"{seed}: ankles {ankle:.2f} of the model's; centre of pressure per mm by Hz {freq}; "
              f"full swings' peak share {swings}", flush=True)


if __name__ == "__main__":
    main()
