"""The IMU board's mounting tilt, and the torso's centre of mass across the axis it turns on,
from the gyro while a joint of the IMU's own body turns that body.

A hinge joint of the body that carries the IMU (a waist yaw) turns it about an axis fixed in
it. A gyro mounted turned by the board's tilt reads part of that rotation about its other axes:
their ratio to the rotation about the axis is the tilt (turning about a yaw axis, roll and
pitch). Gravity, the legs' zero offsets and the torso's pitch do not enter, which is why this
finds the tilt where standing cannot (docs/hardware.md, "Zero offsets").

The robot also leans as its torso turns when the torso's centre of mass is off the axis, and
the gyro reads that lean too. In the joint's steps the turn is fast, and the reaction rocks the
robot on its feet: on ``surena_mini``, +0.12 deg of apparent roll per mm of the torso's CoM off
the yaw axis sideways (measured on the virtual robot; the replay gives 0.116). In a slow turn
(:attr:`app.lab.identify.Excitation.turn_hz`, well below the robot's sway on its feet) the robot
leans where the torso's mass goes instead: -0.047 deg/mm (the replay: -0.043). The tilt reads
the same in both, the CoM offset with opposite signs: each experiment replayed at the servos
just identified, with the CoM moved and with the gyro turned, gives how its ratios move with
each, and a least squares with a prior on each unknown finds the tilt and the offset across the
axis. The offset along the axis's other direction barely moves either ratio, and keeps its prior.

The steps' ratios are taken on the gyro less its running mean over :data:`HP_SAMPLES` (the
robot still rocking from the experiment before); the turn's over its full-amplitude cycles, with
a constant and a trend. The replay goes through the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from app.lab.identify import imu_body_joints
from app.lab.trace import Recording, Trace
from backends.plant import group_of_joint, mount_quat

if TYPE_CHECKING:  # identify_fit imports this module
    from app.lab.replay import Replay

HP_SAMPLES = 25
"""The running mean taken off the steps' gyro [samples]."""
SIGMA_RATIO = math.radians(0.05)
"""What one ratio is taken to be good to (the gyro's noise and the replay's misfit) [rad/rad]."""
PRIOR_TILT = math.radians(5.0)
PRIOR_COM = 0.01
"""The priors: a board mounted within degrees of level, a torso's CoM within a centimetre [rad, m]."""
DELTA_TILT, DELTA_COM = 0.01, 0.005
"""The finite differences of the replay [rad, m]."""
DETERMINED_TILT = math.radians(0.3)
DETERMINED_COM = 0.003
"""A value is reported as identified when its standard deviation is under these."""


@dataclass
class ImuFit:
    tilt_rad: tuple[float, float]
    """Roll about x, then pitch, as :func:`backends.plant.mount_quat` turns the board."""
    com_m: tuple[float, float]
    """The torso's CoM offset in x and y."""
    sigma: np.ndarray
    """Standard deviations of (roll, pitch, CoM x, CoM y)."""
    residual: float
    """The fit's ratio misfit, rms [rad/rad]."""
    experiments: list[str]

    @property
    def tilt_determined(self) -> bool:
        return bool(np.all(self.sigma[:2] < DETERMINED_TILT))

    def com_determined(self) -> list[bool]:
        return [bool(s < DETERMINED_COM) for s in self.sigma[2:]]


def _highpass(x: np.ndarray, k: int = HP_SAMPLES) -> np.ndarray:
    pad = np.pad(x, ((k // 2, k // 2), (0, 0)), mode="edge")
    kernel = np.ones(k) / k
    return x - np.stack([np.convolve(pad[:, i], kernel, mode="valid") for i in range(x.shape[1])], axis=1)


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors across ``axis``: the site's x and y for a yaw axis."""
    seed = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = seed - (seed @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def ratios(gyro: np.ndarray, trace: Trace, axis: np.ndarray, fast: bool, start_s: float) -> np.ndarray:
    """The regression of the gyro across ``axis`` on the gyro about it (two numbers)."""
    e1, e2 = _basis(axis)
    if fast:
        w = _highpass(gyro)
        about = w @ axis
        return np.array([(w @ e) @ about / (about @ about) for e in (e1, e2)])
    sel = trace.t >= start_s
    w, t = gyro[sel], trace.t[sel]
    design = np.column_stack([w @ axis, np.ones(len(t)), t - t[0]])
    return np.array([np.linalg.lstsq(design, w @ e, rcond=None)[0][0] for e in (e1, e2)])


def mounted(gyro: np.ndarray, roll: float, pitch: float) -> np.ndarray:
    """The site's angular velocities as a board mounted turned by (roll, pitch) reads them."""
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, mount_quat(roll, pitch))
    return gyro @ m.reshape(3, 3)  # each row: M^T w


def replay_gyro(replay: Replay, trace: Trace, site: int, com: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The IMU site's angular velocity (its own frame) at the trace's readings, in the replay of
    its goals, the torso's CoM moved by ``com`` (x, y)."""
    model, data, torso = replay.model, replay.data, replay.torso
    ipos = model.body_ipos[torso].copy()
    model.body_ipos[torso] = ipos + np.array([com[0], com[1], 0.0])
    mujoco.mj_setConst(model, data)
    out, velocity = np.zeros((len(trace.t), 3)), np.zeros(6)

    def watch(k: int) -> None:
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, velocity, 1)
        out[k] = velocity[:3]

    try:
        replay.run(trace, watch=watch)
    finally:
        model.body_ipos[torso] = ipos
        mujoco.mj_setConst(model, data)
    return out


def fit_imu(rec: Recording, replay: Replay, gyro_bias: np.ndarray) -> ImuFit | None:
    """The board's tilt and the torso's CoM offset from each IMU-body joint's steps and slow
    turn (see the module's docstring); None when the recording has no such pair."""
    config, rm, model = replay.config, replay.rm, replay.model
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, config.imu_site)
    site_in_body = np.empty(9)
    mujoco.mju_quat2Mat(site_in_body, model.site_quat[site])
    groups = group_of_joint(config)
    start_s = 1.0 / rec.excitation.turn_hz  # the turn's amplitude ramps over its first cycle
    rows, meas, names = [], [], []
    for j in imu_body_joints(config, rm):
        name = config.joints[j]
        step, turn = rec.traces.get(f"step {groups[name]}"), rec.traces.get(f"turn {name}")
        if step is None or turn is None:
            continue
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        axis = site_in_body.reshape(3, 3).T @ model.jnt_axis[jid]
        axis /= np.linalg.norm(axis)
        for tr, fast in ((step, True), (turn, False)):
            measured = ratios(tr.gyro - gyro_bias, tr, axis, fast, start_s)
            sim = replay_gyro(replay, tr, site)
            base = ratios(sim, tr, axis, fast, start_s)
            cols = [(ratios(mounted(sim, *(DELTA_TILT * np.eye(2)[i])), tr, axis, fast, start_s) - base) / DELTA_TILT
                    for i in range(2)]
            cols += [(ratios(replay_gyro(replay, tr, site, tuple(DELTA_COM * np.eye(2)[i])), tr, axis, fast, start_s)
                      - base) / DELTA_COM for i in range(2)]
            rows.append(np.column_stack(cols))
            meas.append(measured - base)
            names.append(tr.name)
    if not rows:
        return None
    a = np.vstack(rows) / SIGMA_RATIO
    b = np.concatenate(meas) / SIGMA_RATIO
    prior = np.diag(1.0 / np.array([PRIOR_TILT, PRIOR_TILT, PRIOR_COM, PRIOR_COM]))
    lhs = a.T @ a + prior.T @ prior
    x = np.linalg.solve(lhs, a.T @ b)
    sigma = np.sqrt(np.diag(np.linalg.inv(lhs)))
    residual = float(np.sqrt(np.mean((np.vstack(rows) @ x - np.concatenate(meas)) ** 2)))
    return ImuFit(tilt_rad=(float(x[0]), float(x[1])), com_m=(float(x[2]), float(x[3])), sigma=sigma,
                  residual=residual, experiments=names)
