"""Which joint zero offsets can a robot with encoders and an IMU measure standing on its feet?

    python -m research.zero_offsets [--robot surena_mini] [--tau-noise 0.005] [--tilt-noise 0.0003]

A zero offset moves where a servo holds its joint (its goal acts less the offset) and what its
encoder reads. Standing on both feet in a few poses, what the host can compare with the
model is the IMU's gravity direction and each servo's present current (its torque). This
measures, in the simulation given a plant (:mod:`backends.plant_effects`, the robot's own
gears), how each unknown moves those readings: the zero offsets of the legs and arms, the
IMU's mounting tilt and the torso's centre of mass. From that linear model and the readings'
noise (``--tilt-noise`` per averaged pose [rad], ``--tau-noise`` per averaged torque [N*m]:
a servo's current LSB is 2.7 mN*m, and friction the dither leaves) it prints how well a
least-squares fit could find each unknown (its standard deviation), and the least observable
combinations. Coulomb friction and backlash are left out of the linear model: a real fit
must dither them out, as ``identify``'s lean does.

``surena_mini``, 2026-12-24, the defaults (7 poses, 175 readings, 22 unknowns): every leg
joint's offset to 0.02-0.14 deg (one standard deviation; the hip pitch the worst), the IMU's
mounting to 0.01 deg roll and 0.10 deg pitch, the torso's CoM to 0.4-0.6 mm; the arms only to
0.5-0.7 deg (shoulders) and 1.6 deg (elbows), the two elbows together the least observable.
The figures the currents carry grow with ``--tau-noise``: at 20 mN*m (friction not dithered
out) expect about four times these, the legs' near 0.5 deg (not run). Standing statics can
calibrate the legs and the IMU, not the arms.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from backends.mujoco_backend import MuJoCoBackend, build_model
from backends.plant import plant_from_dict
from controller.types import Command
from robots import resolve_robot

SETTLE_S = 1.5
AVERAGE_S = 0.4


def poses(config) -> dict[str, np.ndarray]:
    """Standing poses that change the legs' angles and where the mass is: each from the nominal."""
    q0 = np.array(config.nominal_vector())
    j = {n: k for k, n in enumerate(config.joints)}

    def pose(**moves: float) -> np.ndarray:
        q = q0.copy()
        for name, v in moves.items():
            for side in ("l", "r"):
                key = f"{side}_{name}"
                if key in j:
                    q[j[key]] += v
        return q

    out = {"nominal": q0,
           "squat": pose(hip_pitch=-0.15, knee=0.3, ankle_pitch=-0.15),
           "lean forward": pose(hip_pitch=-0.12),
           "lean back": pose(hip_pitch=0.08),
           "arms forward": pose(shoulder_pitch=-0.6),
           "arms out": pose(elbow=-0.6)}
    sway = q0.copy()
    for side, s in (("l", 1.0), ("r", 1.0)):
        sway[j[f"{side}_hip_roll"]] += 0.06 * s
        sway[j[f"{side}_ankle_roll"]] -= 0.06 * s
    out["sway"] = sway
    return out


def readings(config, plant_data: dict, goal: np.ndarray) -> np.ndarray:
    """The IMU's gravity direction (x, y in the IMU frame) and every joint's torque, averaged."""
    model = build_model(config, shared=True)
    b = MuJoCoBackend(config, plant=plant_from_dict(plant_data, config, model) if plant_data else None)
    b.reset()
    n = round(SETTLE_S / config.control_period_s)
    avg = round(AVERAGE_S / config.control_period_s)
    rows = []
    for k in range(n):
        obs = b.step(Command(goal))
        if k >= n - avg:
            w, x, y, z = obs.imu_quat
            gravity = np.array([2 * (x * z - w * y), 2 * (y * z + w * x)])  # the world's z in the IMU frame
            rows.append(np.concatenate([gravity, b.data.actuator_force[b.rm.actuator_ids]]))
    b.close()
    return np.mean(rows, axis=0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="surena_mini")
    p.add_argument("--tau-noise", type=float, default=0.005)
    p.add_argument("--tilt-noise", type=float, default=0.0003)
    args = p.parse_args()
    config = resolve_robot(args.robot)
    legs_arms = [n for n in config.joints if any(k in n for k in ("hip", "knee", "ankle", "shoulder", "elbow"))]
    step_rad, step_m = math.radians(0.5), 0.002
    unknowns: list[tuple[str, dict, float, str]] = [
        (n, {"joints": {"zero_offset_rad": {n: step_rad}}}, step_rad, "deg") for n in legs_arms]
    unknowns += [("imu tilt roll", {"imu": {"tilt_bias_rad": [step_rad, 0.0]}}, step_rad, "deg"),
                 ("imu tilt pitch", {"imu": {"tilt_bias_rad": [0.0, step_rad]}}, step_rad, "deg"),
                 ("torso com x", {"torso": {"com_offset_m": [step_m, 0.0, 0.0]}}, step_m, "mm"),
                 ("torso com y", {"torso": {"com_offset_m": [0.0, step_m, 0.0]}}, step_m, "mm")]
    rows, sigma = [], []
    for name, goal in poses(config).items():
        base = readings(config, {}, goal)
        cols = [(readings(config, data, goal) - base) / size for _, data, size, _ in unknowns]
        rows.append(np.array(cols).T)
        sigma.append(np.array([args.tilt_noise] * 2 + [args.tau_noise] * (len(base) - 2)))
        print(f"pose {name}: done")
    jac = np.vstack(rows) / np.concatenate(sigma)[:, None]  # whitened
    info = jac.T @ jac
    cov = np.linalg.pinv(info)
    print(f"\n{len(jac)} readings, {len(unknowns)} unknowns; standard deviation a least-squares fit reaches:")
    for k, (name, _, _, unit) in enumerate(unknowns):
        sd = math.sqrt(max(cov[k, k], 0.0))
        print(f"  {name:22s} {math.degrees(sd) if unit == 'deg' else 1000 * sd:8.3f} {unit}")
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    print("\nleast observable combinations (singular value; the largest parts):")
    for k in np.argsort(s)[:4]:
        parts = sorted(zip(np.abs(vt[k]), vt[k], [x[0] for x in unknowns], strict=True), reverse=True)[:4]
        print(f"  {s[k]:9.3g}: " + ", ".join(f"{v:+.2f} {n}" for _, v, n in parts))


if __name__ == "__main__":
    main()
