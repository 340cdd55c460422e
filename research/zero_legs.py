"""The legs' zero offsets as `pushlab robot calibrate` finds them, without the wire.

    python -m research.zero_legs [--seed 5] [--corrections 2] [--quantise] [--noise-seed N]
                                 [--cycles 40] [--size-mm MM] [--replay-hidden] [--as-on-the-wire]

The robot is the simulation given a random plant (zero offsets within 1.5 deg, its servos,
friction and play, its torso), read as :func:`app.lab.calibrate_zero.replay` reads a
simulation (the accelerometer averaged over each tick, as an IMU's filter does) with the
virtual IMU's white noise added; the fit is :func:`app.lab.calibrate_zero.fit_zero_offsets`
with its replays on the model's servos, as calibrate's without ``--plant``.

Measured 2026-12-25 on surena_mini: every leg joint but the hips' yaw within 0.30 deg
(random:5) and 0.17 deg (random:3) with two corrections; 0.4-1.1 deg with none (the flat-feet
kinematics alone: the feet rock a milliradian and slide a tenth of a millimetre as the robot
swings, and a leg's offsets press it against the other). The hips' and the waist's yaw stay
at their prior (not measured). Through the wire the same fit found them within 0.30 and 0.51
deg (docs/hardware.md). With the swings at 20 mm (was 12) random:5 came within 0.08-0.12 deg and
random:7 within 0.27-0.29 (two noise draws each); random:1585 within 0.17; with the replays on
random:7's own servos (``--replay-hidden``) 0.20 against 0.28.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from app.lab import calibrate_zero
from app.lab.calibrate_zero import SWINGS, fit_zero_offsets, replay, swing_vector
from backends.dynamixel.virtual import IMU_NOISE
from backends.mujoco_backend import build_model
from backends.plant import random_plant
from controller.model import RobotModel
from robots import resolve_robot

STEP = 2.0 * math.pi / 4096


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--corrections", type=int, default=2, help="fits made again without a replay's miss")
    ap.add_argument("--quantise", action="store_true", help="the readings in a 4096-step encoder's steps")
    ap.add_argument("--cycles", type=int, default=calibrate_zero.SWING_CYCLES, help="whole cycles a swing")
    ap.add_argument("--size-mm", type=float, default=None, help="the torso's travel either way (default: calibrate's)")
    ap.add_argument("--replay-hidden", action="store_true", help="the fit's replays on the hidden plant's servos (as with an identified plant)")
    ap.add_argument("--as-on-the-wire", action="store_true",
                    help="stand at the nominal goals read through the offsets, and swing about them, as calibrate does")
    ap.add_argument("--noise-seed", type=int, default=None, help="the IMU noise's draw (default --seed)")
    args = ap.parse_args()
    calibrate_zero.SWING_CYCLES = args.cycles
    config = resolve_robot(args.robot)
    model = build_model(config)
    plant = random_plant(config, model, args.seed)
    rm = RobotModel(config, model)
    if args.size_mm is not None:
        calibrate_zero.SWING_PER_COM_HEIGHT = 1e-3 * args.size_mm / rm.standing_pose().com_height
    hidden = np.array([plant.zero_offset_rad.get(j, 0.0) for j in config.joints])
    vectors = {kind: swing_vector(rm, kind) for kind in SWINGS}
    # On the robot the goals are the nominal pose in the encoders' frame, so it stands at the
    # nominal pose less its offsets (``--as-on-the-wire``), and the swings are about those goals.
    q0 = rm.q_nominal - hidden if args.as_on_the_wire else rm.q_nominal.copy()
    still_q, still_up, swings = replay(config, plant, hidden, q0, vectors)
    rng = np.random.default_rng(args.noise_seed if args.noise_seed is not None else args.seed)
    for s in swings:
        s.accel += IMU_NOISE[1] * plant.imu_noise_scale * rng.standard_normal(s.accel.shape)
        if args.quantise:
            s.q = np.round(s.q / STEP) * STEP
    if args.quantise:
        still_q = np.round(still_q / STEP) * STEP
    fit = fit_zero_offsets(config, still_q, swings, still_up, plant=plant if args.replay_hidden else None,
                           corrections=args.corrections, centre=rm.q_nominal.copy() if args.as_on_the_wire else None)
    errors = {j: math.degrees(v - plant.zero_offset_rad.get(j, 0.0)) for j, v in fit.offsets_rad.items()}
    for j, e in errors.items():
        print(f"  {j:16s} found {math.degrees(fit.offsets_rad[j]):+6.2f} deg, error {e:+5.2f} "
              f"(sd {math.degrees(fit.sd_rad[j]):.2f})")
    print(f"worst {max(abs(e) for e in errors.values()):.2f} deg; not measured: {', '.join(fit.not_measured)}; "
          f"delay {1e3 * fit.delay_s:.1f} ms, residual {fit.residual:.2f}")


if __name__ == "__main__":
    main()
