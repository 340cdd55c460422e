"""A trial of the legs' zero offsets from the accelerometer's lever arm: what standing cannot split.

    python -m research.zero_sway [--seed 3] [--motion group|thigh|squat] [--hz 0.7] [--amp 5]
                                 [--seconds 40] [--no-latency] [--no-tilt]

Standing on both feet, the IMU sees each leg's sum of pitch offsets and the two feet's relative
pose what differs between the legs (research/zero_fit.py); how a sum common to both legs splits
between ankle, knee and hip needs something that sees where the joints are, not how the torso
is turned. An accelerometer does while the robot moves: the torso's acceleration is the joints'
motion times lever arms, and a lever arm is where the joints are. The robot here is the
simulation given a random plant (zero offsets within 1.5 deg, its IMU's tilt and latency, its
servos), moved sinusoidally through one leg motion; the readings are locked in at the drive's
frequency (in-phase and quadrature, whole cycles after a 2 s ramp) and compared with the
feet-flat kinematics of the encoders' readings less candidate offsets (the specific force
``R^T (p'' + g)`` of the IMU site, ``p`` fitted to three harmonics).

Measured 2026-12-25 on surena_mini (random:3, 7, 11; 40 s each):

* The ankles swayed (``--motion group``, sagittal.ankle 2 deg): the accelerometer's axis along
  the torso sees the ankle-to-IMU lever arm's horizontal part, but mostly the torso's pitch
  (the sum again): per degree of offset 3.75 / 3.95 / 4.26 mm/s^2 (in phase; ankle / knee /
  hip) and -11.6 / -12.6 / -13.9 (quadrature) at 0.5 Hz. Moving a degree from ankle to hip
  changes it by 0.5 and 2.2 mm/s^2. Above 0.7 Hz the robot sways near its resonance (about
  1 Hz) and its feet rock on the floor: at 1 Hz the feet turned a fifth of what the ankles did.
* A squat is no excitation for a robot standing on nearly straight legs: 10 mm of it takes
  48 deg of knee on surena_mini.
* A thigh swing (``--motion thigh``: hip pitch and knee 2.4 deg, the ankles held, the torso
  5 mm forward and back at 0.7 Hz) moves the IMU along the thigh's normal: the split (hip
  against ankle) moves the torso-axis reading by 0.8-4.5 mm/s^2 in phase and 2.6-2.7 in
  quadrature per degree, against a lock-in noise of 0.4 mm/s^2 (the virtual IMU's
  15 mm/s^2 white noise) and the feet-flat model's error with the true offsets of 0.2-2 mm/s^2.
* **The simulated accelerometer aliases.** Sampled once a control tick, MuJoCo's accelerometer
  carries the contact's chatter (15-90 mm/s^2 at the physics step), and the sway modulates it:
  the samples' lock-in along the torso read -12.1 / -21.7 mm/s^2 where the site's kinematics
  (and the tick-averaged accelerometer, its velocity's change over the tick) read 4.8 / -19.4
  (random:3; random:7: -8.6 against 2.6). A real MEMS IMU filters before it is read (a DLPF):
  the virtual robot's accelerometer now averages its last 10 ms
  (``backends.dynamixel.virtual.ACCEL_FILTER_S``), and through the wire the swing then reads
  0.5-1 mm/s^2 from the kinematics (6-8 bare).

So the accelerometer can tell the split, to a few tenths of a degree per leg motion, where
statics cannot: ``pushlab robot calibrate`` now fits every leg's offsets to the standing
gravity and three swings at 0.5 Hz (thigh, shank, sideways; ``app/lab/calibrate_zero.py``,
``research/zero_legs.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import mujoco
import numpy as np

from app.lab.calibrate_zero import swing_vector
from backends.mujoco_backend import MuJoCoBackend, build_model
from backends.plant import mount_quat, random_plant
from controller.estimator import quat_to_mat
from controller.model import RobotModel
from controller.types import Command
from research.zero_fit import squat
from robots import resolve_robot

G = 9.81


class Kinematics:
    """The IMU site's pose in a foot's frame, for joint angles."""

    def __init__(self, config, model: mujoco.MjModel, foot: int = 0) -> None:
        self.m = model
        self.d = mujoco.MjData(model)
        self.rm = RobotModel(config, model)
        self.foot = int(self.rm.foot_body_ids[foot])
        self.site = self.rm.imu_site
        sp = self.rm.standing_pose()
        self.d.qpos[:] = sp.qpos
        mujoco.mj_kinematics(model, self.d)
        self.foot_world = self.d.xmat[self.foot].reshape(3, 3).copy()  # the foot's orientation standing

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.d
        d.qpos[self.rm.qpos_adr] = q
        mujoco.mj_kinematics(self.m, d)
        rf = d.xmat[self.foot].reshape(3, 3)
        p = rf.T @ (d.site_xpos[self.site] - d.xpos[self.foot])
        r = rf.T @ d.site_xmat[self.site].reshape(3, 3)
        return p, r


def leg_motion(rm: RobotModel, kind: str, size: float) -> np.ndarray:
    """Joint moves that move the torso ``size`` [m] over flat feet, its orientation kept: the
    swings of ``pushlab robot calibrate`` (thigh, shank, lateral; :func:`swing_vector`) or a
    squat (down; :func:`research.zero_fit.squat`)."""
    if kind != "squat":
        return swing_vector(rm, kind, size)
    q = squat(rm, size)
    if q is None:
        raise SystemExit("no squat: a leg cannot keep its foot flat")
    return q - rm.q_nominal


def basis(t: np.ndarray, w: float, harmonics: int = 3) -> np.ndarray:
    cols = [np.ones_like(t), t - t.mean()]
    for h in range(1, harmonics + 1):
        cols += [np.cos(h * w * t), np.sin(h * w * t)]
    return np.stack(cols, axis=1)


def predicted_accel(kin: Kinematics, q: np.ndarray, t: np.ndarray, w: float) -> np.ndarray:
    """The specific force at the IMU site, in its frame, for the joints at ``q`` (n, J), feet flat."""
    n = len(t)
    p = np.empty((n, 3))
    r = np.empty((n, 3, 3))
    for k in range(n):
        p[k], r[k] = kin.pose(q[k])
    b = basis(t, w)
    coef, *_ = np.linalg.lstsq(b, p, rcond=None)
    acc = np.zeros((n, 3))
    for h in range(1, 4):
        c, s = coef[2 * h], coef[2 * h + 1]
        acc += -(h * w) ** 2 * (np.outer(np.cos(h * w * t), c) + np.outer(np.sin(h * w * t), s))
    fw = kin.foot_world
    out = np.empty((n, 3))
    for k in range(n):
        rw = fw @ r[k]
        out[k] = rw.T @ (fw @ acc[k] + np.array([0.0, 0.0, G]))
    return out


def lockin(x: np.ndarray, t: np.ndarray, w: float) -> np.ndarray:
    """In-phase and quadrature at ``w`` of each column: (2*cols,)."""
    b = basis(t, w)
    coef, *_ = np.linalg.lstsq(b, x, rcond=None)
    return np.concatenate([coef[2], coef[3]])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--hz", type=float, default=1.5)
    ap.add_argument("--amp", type=float, default=1.5)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--group", default="sagittal.ankle")
    ap.add_argument("--no-latency", action="store_true")
    ap.add_argument("--no-tilt", action="store_true")
    ap.add_argument("--motion", default="group", help="group, squat or thigh (amp in mm)")
    args = ap.parse_args()
    config = resolve_robot(args.robot)
    model = build_model(config)
    plant = random_plant(config, model, args.seed)
    if args.no_latency:
        plant = dataclasses.replace(plant, imu_latency_s=0.0)
    if args.no_tilt:
        plant = dataclasses.replace(plant, tilt_bias_rad=(0.0, 0.0))
    print("imu latency", plant.imu_latency_s, "command latency", plant.command_latency_s)
    robot = MuJoCoBackend(config, plant=plant)
    robot.reset()
    rm = robot.rm
    q0 = rm.q_nominal.copy()
    J = config.joints
    if args.motion == "group":
        group = next(g for g in config.groups if g.key == args.group)
        idx = np.array([J.index(j) for j in group.joints])
        vec = np.zeros(len(J))
        vec[idx] = np.asarray(group.signs, dtype=float) * math.radians(args.amp)
    else:
        vec = leg_motion(rm, args.motion, args.amp * 1e-3)
        print("motion [deg]:", {j: round(math.degrees(v), 2) for j, v in zip(J, vec, strict=True) if abs(v) > 1e-4})
    dt = config.control_period_s
    w = 2 * math.pi * args.hz
    rng = np.random.default_rng(1)
    for _ in range(200):
        robot.step(Command(q0))
    n = round(args.seconds / dt)
    qs, acc, gyro = np.empty((n, len(J))), np.empty((n, 3)), np.empty((n, 3))
    t = np.arange(n) * dt
    footang = np.empty(n)
    truep, truer = np.empty((n, 3)), np.empty((n, 3, 3))
    truev = np.empty((n, 3))
    ramp = np.clip(t / 2.0, 0, 1)
    for k in range(n):
        goal = q0.copy()
        goal += vec * ramp[k] * np.sin(w * t[k])
        obs = robot.step(Command(goal))
        fm = robot.data.xmat[int(rm.foot_body_ids[0])].reshape(3, 3)
        footang[k] = math.atan2(fm[0, 2], fm[2, 2])
        truep[k] = robot.data.site_xpos[rm.imu_site]
        v6 = np.zeros(6)
        mujoco.mj_objectVelocity(robot.model, robot.data, mujoco.mjtObj.mjOBJ_SITE, rm.imu_site, v6, 0)
        truev[k] = v6[3:]
        truer[k] = robot.data.site_xmat[rm.imu_site].reshape(3, 3)
        qs[k], acc[k], gyro[k] = obs.q, obs.accel + 0.015 * plant.imu_noise_scale * rng.standard_normal(3), obs.gyro
    keep = t >= 2.0  # whole cycles after the ramp
    cycles = int((t[keep][-1] - t[keep][0]) * args.hz)
    keep &= t < t[keep][0] + cycles / args.hz
    t, qs, acc, gyro, footang = t[keep], qs[keep], acc[keep], gyro[keep], footang[keep]
    avg = np.vstack([np.zeros((1, 3)), np.diff(truev, axis=0) / dt])
    favg = np.array([r.T @ (a + np.array([0, 0, G])) for r, a in zip(truer, avg, strict=True)])[keep][1:]
    truep, truer = truep[keep], truer[keep]
    print("  tick-averaged accelerometer", np.round(1000 * lockin(favg, t[1:], w), 2))
    coef = np.linalg.lstsq(basis(t, w), truep, rcond=None)[0]
    pdd = np.zeros_like(truep)
    for h in range(1, 4):
        pdd += -(h * w) ** 2 * (np.outer(np.cos(h * w * t), coef[2 * h]) + np.outer(np.sin(h * w * t), coef[2 * h + 1]))
    ftrue = np.array([r.T @ (a + np.array([0, 0, G])) for r, a in zip(truer, pdd, strict=True)])
    print("  ground-truth kinematics", np.round(1000 * lockin(ftrue, t, w), 2))
    fc = np.linalg.lstsq(basis(t, w), footang, rcond=None)[0]
    print("  foot pitch rate lock-in [mrad/s]", np.round(1000 * w * np.array([fc[3], -fc[2]]), 2))
    mount = quat_to_mat(mount_quat(*plant.tilt_bias_rad))
    acc_site = acc @ mount.T  # the board's reading turned back into the site's frame
    kin = Kinematics(config, model)
    zero = np.array([plant.zero_offset_rad.get(j, 0.0) for j in J])
    meas = lockin(acc_site, t, w)
    true_pred = lockin(predicted_accel(kin, qs - zero, t, w), t, w)
    nominal_pred = lockin(predicted_accel(kin, qs, t, w), t, w)
    gyr = lockin(gyro @ mount.T, t, w)
    rs = np.array([kin.pose(qk - zero)[1] for qk in qs])
    # the pitch angle of the site about the foot's y, from FK, its rate's lock-in
    ang = np.array([math.atan2(r[0, 2], r[2, 2]) for r in rs])
    coef = np.linalg.lstsq(basis(t, w), ang, rcond=None)[0]
    print("  FK pitch rate lock-in [mrad/s]", np.round(1000 * w * np.array([coef[3], -coef[2]]), 2))
    print(f"{cycles} cycles; lock-in (x,y,z in-phase | x,y,z quadrature) [mm/s^2]")
    print("  measured      ", np.round(1000 * meas, 2))
    print("  true offsets  ", np.round(1000 * true_pred, 2))
    print("  no offsets    ", np.round(1000 * nominal_pred, 2))
    print("  gyro [mrad/s] ", np.round(1000 * gyr, 2))
    legs = [j for j in J if j.startswith(("l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle"))]
    print("  sensitivity per deg of offset [mm/s^2]:")
    for j in legs:
        dq = np.zeros(len(J))
        dq[J.index(j)] = math.radians(1.0)
        s = lockin(predicted_accel(kin, qs - zero - dq, t, w), t, w) - true_pred
        print(f"    {j:16s} {np.round(1000 * s, 2)}   hidden offset {math.degrees(zero[J.index(j)]):+.2f}")
    noise = acc_site - (basis(t, w) @ np.linalg.lstsq(basis(t, w), acc_site, rcond=None)[0])
    print("  residual std per axis [mm/s^2]", np.round(1000 * noise.std(axis=0), 1),
          " lock-in sd ~", np.round(1000 * noise.std(axis=0) * math.sqrt(2 / len(t)), 2))
    robot.close()


if __name__ == "__main__":
    main()
