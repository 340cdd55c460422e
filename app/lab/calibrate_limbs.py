"""The zero offsets of the joints the legs' kinematics do not see: the arms' and the head's,
from their servos' present current as each swings slowly.

A joint of a limb that hangs off the IMU's body (an arm, the head) carries the weight of what
lies beyond it, and its servo's current is that weight's torque on its axis, plus what follows
the motion (inertia, damping, the gears' friction). The weight's torque depends on where the
limb hangs against gravity: on the world's up in the IMU's frame (the board, its mount turned
back) and on the joints' true angles (their readings less their offsets). So each limb joint
whose axis is not upright swings in turn, slowly (:data:`SWING_DEG` at :data:`SWING_HZ`, whole
cycles), about the goal its servo holds, and each limb's offsets are fitted to its joints'
torques through the model's weights (MuJoCo's gravity torques with gravity along the up the
IMU measured), by Gauss-Newton with a prior, after the part of every torque at the swing's
frequency is taken out (in phase with the swing: its inertia; with its rate: damping and
friction). What is left is the torque's mean and its harmonics, which only the weights make.

Measured in the simulation given a random plant (research: 2026-12-25, surena_mini, the left
arm; current in 2.69 mA steps, the encoders in 4096): within 0.11 deg on three plants. A dither
on the swinging limb, which helped the torso's mass (:mod:`app.lab.identify`), made it 0.5 deg
worse here: its inertial torque does not average out of a limb this light.

Assumed: the model's limb masses and the servos' torque constant. A limb held off its hanging
pose by an angle ``a`` moves its offset by about that fraction of ``a`` for a fraction's error in
either (an elbow bent 17 deg, a 10 % error: 1.7 deg). Joints whose axis stands upright at the
nominal pose (a wrist's or the head's yaw) carry no weight that turns with them, a joint on
the way from the IMU's body to the floating base (a waist) moves the IMU with it, and a joint
whose weight's torque changes too little for the current's steps (:data:`RESOLUTION`: the
head's tilt on a short lever) cannot be told: all are reported as not measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from app.lab.calibrate_zero import offsets_dict
from app.lab.identify import Experimenter
from backends.dynamixel.control_table import CURRENT_UNIT_A, TORQUE_PER_AMP_NM
from backends.plant import mount_quat
from controller.config import RobotConfig
from controller.estimator import quat_to_mat
from controller.model import RobotModel
from controller.stepping.reach import leg_chains

SWING_DEG = 15.0
"""Each joint's swing either way about where it holds [deg] (less where its range ends)."""
SWING_HZ = 0.25
SWING_CYCLES = 6
"""Whole cycles fitted, after one that ramps up and before one that ramps down."""
UPRIGHT = 0.9
"""A joint whose axis is this close to the world's vertical (|cos|) at the nominal pose is not swung."""
MASS_FRACTION = 0.2
"""A joint that carries more than this fraction of the robot's mass is not swung: a waist
swinging the G1's upper body (0.45 of it) would rock the robot off its feet. An arm's shoulder
carries 0.07-0.11 (surena_mini, the OP3, the G1)."""
PRIOR_DEG = 1.5
MEASURED_SD_DEG = 0.3
"""A limb joint whose offset's posterior sd is above this is reported as not measured."""
RESOLUTION = 0.2
"""A limb joint whose own torque moves by less than this fraction of the current's step (X
series: 2.69 mA) for a 0.5 deg offset is reported as not measured: a staircase that fine does
not average out. surena_mini's head tilt is 0.15 of a step, and came out 0.2-0.8 deg off in
five runs through the wire (0.5 or more in four) at a posterior sd of 0.27-0.61; its elbows
are 0.31, its shoulders 0.98."""
GN_ITERATIONS = 4
BLOCK_S = 0.1
"""The torques are compared in blocks this long (the current's steps and noise averaged)."""


@dataclass
class LimbSwing:
    """One swing as recorded, in the joints' own frame."""

    joints: list[int]
    """The joints swung (configuration order)."""
    t: np.ndarray
    q: np.ndarray
    """(n, joints): readings [rad]."""
    torque: np.ndarray
    """(n, joints): present current times the torque constant [N*m]."""
    up: np.ndarray
    """(n, 3): the world's up in the IMU site's frame."""


@dataclass
class LimbFit:
    offsets_rad: dict[str, float]
    sd_rad: dict[str, float]
    not_measured: list[str]
    residual_Nm: float

    def to_dict(self) -> dict:
        return {**offsets_dict(self.offsets_rad, self.sd_rad, self.not_measured), "residual_Nm": round(self.residual_Nm, 5)}


def limbs(rm: RobotModel) -> list[list[int]]:
    """The joints (configuration order) of each limb hanging off the trunk (the bodies from the
    IMU's up to the floating base), legs left out: an arm, the head."""
    m, config = rm.model, rm.config
    trunk, b = set(), int(m.site_bodyid[rm.imu_site])
    while b > 0:
        trunk.add(b)
        b = int(m.body_parentid[b])
    legs = {j for chain in leg_chains(rm) for j in chain}
    out: dict[int, list[int]] = {}
    for k, name in enumerate(config.joints):
        b = int(m.jnt_bodyid[rm.joint_ids[k]])
        if name in legs or b in trunk:
            continue
        while int(m.body_parentid[b]) not in trunk and int(m.body_parentid[b]) > 0:
            b = int(m.body_parentid[b])
        out.setdefault(b, []).append(k)
    return list(out.values())


def swings_to_make(rm: RobotModel) -> list[list[int]]:
    """The swings, each a list of joints moved together: a gain group's limb joints together
    (both arms' shoulders), then each other limb joint alone; upright axes and joints carrying
    much of the robot (:data:`MASS_FRACTION`) left out."""
    m, config = rm.model, rm.config
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_kinematics(m, d)
    limb = {k for chain in limbs(rm) for k in chain}
    light = {k for k in limb
             if m.body_subtreemass[m.jnt_bodyid[rm.joint_ids[k]]] <= MASS_FRACTION * rm.total_mass}
    tilted = {k for k in light if abs(float(d.xaxis[rm.joint_ids[k]][2])) < UPRIGHT}
    out, done = [], set()
    for g in config.groups:
        idx = [config.joints.index(j) for j in g.joints]
        if idx and all(k in tilted for k in idx):
            out.append(idx)
            done.update(idx)
    out += [[k] for k in sorted(tilted - done)]
    return out


def record_limbs(ex: Experimenter, config: RobotConfig, mount_rad: Sequence[float] = (0.0, 0.0),
                 reversed_joints: Sequence[str] = (), log: Callable[[str], None] = print) -> list[LimbSwing]:
    """On the robot (through ``ex``, its backend reading the current): each swing of
    :func:`swings_to_make` about the goals the servos hold, on the robot's clock."""
    flip = np.ones(len(config.joints))
    flip[[config.joints.index(j) for j in reversed_joints]] = -1.0
    board = quat_to_mat(mount_quat(*mount_rad))
    reading, held = ex.backend.sense().q, ex.held_goals()
    q_here = flip * np.where(np.isfinite(held), held, reading)
    lo, hi = ex.lo.copy(), ex.hi.copy()  # the joints' ranges, physical
    # The servos near their limit that stop a swing are the limbs': legs whose zero offsets are
    # not yet written press on each other with the torque that makes (random:7's ankle 2.4 N*m).
    watch = np.zeros(len(config.joints), dtype=bool)
    watch[[k for chain in limbs(ex.rm) for k in chain]] = True
    ex.torque_watch, before = watch, ex.torque_watch
    try:
        return _swings(ex, config, flip, board, q_here, lo, hi, log)
    finally:
        ex.torque_watch = before


def _swings(ex: Experimenter, config: RobotConfig, flip: np.ndarray, board: np.ndarray, q_here: np.ndarray,
            lo: np.ndarray, hi: np.ndarray, log: Callable[[str], None]) -> list[LimbSwing]:
    amp = math.radians(SWING_DEG)
    period, w = 1.0 / SWING_HZ, 2.0 * math.pi * SWING_HZ
    seconds = (SWING_CYCLES + 2) * period
    out = []
    for joints in swings_to_make(ex.rm):
        # Within the range either way (a joint near its end swings less).
        a = max(0.0, min(amp, float(np.min(np.minimum(hi[joints] - q_here[joints], q_here[joints] - lo[joints])))))

        def physical(t: float, joints: list[int] = joints, a: float = a) -> np.ndarray:
            s = min(1.0, max(0.0, t / period), max(0.0, (seconds - t) / period))
            g = q_here.copy()
            g[joints] += a * s * s * (3 - 2 * s) * math.sin(w * t)
            return g

        names = ", ".join(config.joints[k] for k in joints)
        problem = ex.dry(f"limb swing {names}", None, physical, seconds, a)
        if problem:
            log(f"calibrate: limb offsets: {names} not swung: {problem} in the dry run")
            continue
        log(f"calibrate: limb offsets: {names} swing {math.degrees(a):.0f} deg ({seconds:.0f} s)")
        # A joint that reads reversed is sent its angle's negative, outside the model's range.
        ends = flip * np.stack([q_here - a, q_here + a])
        ex.lo, ex.hi = np.minimum(ex.lo, ends.min(axis=0) - 1e-3), np.maximum(ex.hi, ends.max(axis=0) + 1e-3)

        def sent(t: float, physical: Callable[[float], np.ndarray] = physical) -> np.ndarray:
            return flip * physical(t)

        trace = ex.run(f"limb swing {names}", sent, seconds, robot_clock=True)
        inside = (trace.t >= period) & (trace.t < period + SWING_CYCLES * period)
        up = np.array([board @ quat_to_mat(q)[2] for q in trace.quat[inside]])
        out.append(LimbSwing(joints, trace.t[inside], flip * trace.q[inside], flip * trace.torque[inside], up))
        ex.run("limb rest", lambda t: flip * q_here, 1.0)
    return out


class _Weights:
    """The model's gravity torques at readings less offsets, gravity along a measured up."""

    def __init__(self, rm: RobotModel) -> None:
        self.rm, self.model = rm, rm.model
        self.data = mujoco.MjData(rm.model)
        self.free = slice(rm.root_qpos_adr + 3, rm.root_qpos_adr + 7)  # the floating base's orientation

    def torques(self, q: np.ndarray, up: np.ndarray, joints: list[int]) -> np.ndarray:
        m, d, rm = self.model, self.data, self.rm
        out = np.empty((len(q), len(joints)))
        g = float(np.linalg.norm(m.opt.gravity)) or 9.81
        saved = m.opt.gravity.copy()
        try:
            for k in range(len(q)):
                d.qpos[:] = m.qpos0
                d.qpos[self.free] = (1.0, 0.0, 0.0, 0.0)
                d.qpos[rm.qpos_adr] = q[k]
                d.qvel[:] = 0.0
                mujoco.mj_kinematics(m, d)
                site = d.site_xmat[rm.imu_site].reshape(3, 3)
                m.opt.gravity[:] = -g * (site @ up[k])  # the world's up, as the IMU saw it
                mujoco.mj_forward(m, d)
                out[k] = d.qfrc_bias[rm.dof_adr[joints]]
        finally:
            m.opt.gravity[:] = saved
        return out


def _blocks(x: np.ndarray, n: int) -> np.ndarray:
    k = len(x) // n
    return x[:k * n].reshape(k, n, *x.shape[1:]).mean(axis=1)


def fit_limbs(config: RobotConfig, swings: Sequence[LimbSwing], rm: RobotModel | None = None,
              log: Callable[[str], None] = print) -> LimbFit:
    """Each limb's offsets from the swings (see the module's docstring)."""
    rm = rm or RobotModel(config)
    weights = _Weights(rm)
    n_block = max(1, round(BLOCK_S / config.control_period_s))
    offsets, sds, miss = {}, {}, []
    fine: list[str] = []  # below the current's resolution
    step = CURRENT_UNIT_A * TORQUE_PER_AMP_NM  # one step of the current, as a torque [N*m]
    swung = {k for s in swings for k in s.joints}
    for chain in limbs(rm):
        if not swung & set(chain):
            continue
        data = []
        for s in swings:
            if not np.all(np.isfinite(s.torque[:, chain])):
                continue
            phase = 2.0 * math.pi * SWING_HZ * _blocks(s.t, n_block)
            basis = np.column_stack([np.sin(phase), np.cos(phase)])
            project = np.eye(len(phase)) - basis @ np.linalg.pinv(basis)  # less the swing's own frequency
            data.append((s, project, project @ _blocks(s.torque[:, chain], n_block)))
        if not data:
            continue

        def residual(d: np.ndarray, chain: list[int] = chain, data: list = data) -> np.ndarray:
            out = []
            for s, project, y in data:
                q = s.q.copy()
                q[:, chain] -= d
                out.append((y - project @ _blocks(weights.torques(q, s.up, chain), n_block)).ravel())
            return np.concatenate(out)

        d = np.zeros(len(chain))
        prior, h = math.radians(PRIOR_DEG), math.radians(0.2)
        for _ in range(GN_ITERATIONS):
            r = residual(d)
            jac = np.column_stack([(residual(d + h * e) - r) / h for e in np.eye(len(chain))])
            sigma = max(float(np.sqrt(np.mean(r ** 2))), 1e-4)
            a = np.vstack([jac / sigma, np.eye(len(chain)) / prior])
            b = np.concatenate([-r / sigma, -d / prior])
            d += np.linalg.lstsq(a, b, rcond=None)[0]
        r = residual(d)
        sigma = max(float(np.sqrt(np.mean(r ** 2))), 1e-4)
        a = np.vstack([jac / sigma, np.eye(len(chain)) / prior])
        sd = np.sqrt(np.diag(np.linalg.inv(a.T @ a)))
        miss.append(r)
        # How far each joint's own torque moves per radian of its offset (the blocks' rms).
        own = np.sqrt(np.mean(jac.reshape(-1, len(chain), len(chain)) ** 2, axis=0)).diagonal()
        for k, v, e, moves in zip(chain, d, sd, own, strict=True):
            offsets[config.joints[k]], sds[config.joints[k]] = float(v), float(e)
            if moves * math.radians(0.5) < RESOLUTION * step:
                fine.append(config.joints[k])
        log("calibrate: limb offsets: " + ", ".join(f"{config.joints[k]} {math.degrees(v):+.2f} (sd {math.degrees(e):.2f})"
                                                    for k, v, e in zip(chain, d, sd, strict=True)))
    not_measured = [j for j, e in sds.items() if e > math.radians(MEASURED_SD_DEG) or j in fine]
    limb_joints = {config.joints[k] for chain in limbs(rm) for k in chain}
    not_measured += sorted(limb_joints - set(sds), key=config.joints.index)
    residual_Nm = float(np.sqrt(np.mean(np.concatenate(miss) ** 2))) if miss else 0.0
    return LimbFit({j: v for j, v in offsets.items() if j not in not_measured}, sds, not_measured, residual_Nm)


def calibrate_limbs(ex: Experimenter, config: RobotConfig, mount_rad: Sequence[float] = (0.0, 0.0),
                    reversed_joints: Sequence[str] = (), log: Callable[[str], None] = print) -> LimbFit:
    """On the robot (through ``ex``): :func:`record_limbs`, then :func:`fit_limbs`."""
    return fit_limbs(config, record_limbs(ex, config, mount_rad, reversed_joints, log), ex.rm, log)
