"""The legs' zero offsets: standing says each leg's sums, three swings say how they split.

A zero offset ``e`` makes a joint's encoder read ``q + e``. Standing on flat feet, the IMU's
gravity in the torso against each leg's kinematics from its foot gives the sum of a leg's
pitch offsets and of its roll offsets; how a sum splits between ankle, knee and hip standing
cannot tell (research/zero_fit.py). An accelerometer can while the robot moves: the torso's
acceleration is the joints' motion times lever arms, and a lever arm is where the joints are
(research/zero_sway.py). Three swings, each a slow sinusoid of the torso over flat feet with
its orientation kept:

* ``thigh``: the hips and knees move, the ankles' pitch held: the torso moves across the thigh,
  whose angle is the ankle's and the knee's offsets;
* ``shank``: the ankles and knees move, the hips' pitch held: across the shank (the ankle's);
* ``lateral``: the legs sway sideways as a parallelogram: across the legs' roll.

Each is locked in at its frequency (in phase and in quadrature), along the torso's axis (where
gravity enters only at second order) and forward (for the accelerometer's delay behind the
encoders, a nuisance fitted with the offsets); and the IMU's gravity is averaged over each
swing (the sums: standing still, a joint reads one encoder step for up to half of one, 0.04
deg on a 4096-step encoder; swinging, its readings dither across the steps). Each leg's offsets (every joint between its
foot and the IMU, with a prior) are fitted to all of it through that leg's kinematics, by
Gauss-Newton. The feet are not quite flat while the robot swings (they rock a milliradian and
slide a tenth of a millimetre on the floor, and a leg's offsets make the legs press against
each other): a replay of the same swings in the simulation, given the offsets found, says
what of the readings the flat-feet kinematics miss, and the fit is made again without it.

What the legs' kinematics cannot see is reported, not guessed: a hip's yaw, the waist's, the
arms' and the head's offsets (:data:`MEASURED_SD_DEG`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from app.lab import calibrate_tip as tip
from app.lab.calibrate_tip import TipGauge, fitting_size, smoothstep, tip_watch
from app.lab.identify import Experimenter, IdentifyError
from app.lab.trace import Trace
from backends.mujoco_backend import MuJoCoBackend
from backends.plant import Plant, mount_quat, nominal_plant
from controller.config import RobotConfig
from controller.estimator import quat_to_mat
from controller.model import RobotModel, load_mj_model
from controller.types import Command

SWINGS = ("thigh", "shank", "lateral")
SWING_HZ = 0.5
"""Below the robot's sway on its ankles, not far below: at 0.7 Hz and above the feet rock, and
the flat-feet kinematics err by more than a degree's split moves the reading; at 0.5 the sway
still doubles the centre of mass's travel on surena_mini (:mod:`app.lab.calibrate_tip`)."""
SWING_PER_COM_HEIGHT = 0.057
"""The torso's travel either way, per metre of the CoM's height standing (20 mm on surena_mini, 15
on the OP3), so that the joints turn about as far on any robot (at the hips in the thigh swing:
10 deg on surena_mini, 8 on the OP3) and a large robot swings farther. An offset's signal
is the travel times its angle (how far the torso rises for it), so the farther the better, as
far as the feet stay flat: in the simulation given random:5 the worst leg offset came out
0.21-0.30 deg off at 12 mm and 0.08-0.12 at 20 (two noise draws each; random:7 0.24-0.38 and
0.27-0.29)."""
SWING_CYCLES = 40
"""Whole cycles locked in (80 s a swing): the lock-ins are noise-limited (random:5's IMU, at
1.5 times the virtual one's white noise: 15 cycles left a leg offset 0.34-0.75 deg off over
three noise draws in the simulation, 40 cycles 0.23-0.28)."""
RAMP_S = 2.0
"""The swing's amplitude ramps up over this, the cycles after it are locked in, and it ramps
down over this again."""
STILL_S = 2.0
PRIOR_DEG = 1.5
"""One standard deviation of an offset before measuring: a horn assembled within a degree or two."""
DELAY_PRIOR_S = 0.02
SIGMA_GRAVITY = 1e-3
"""What the standing gravity is taken to be off by [rad]: the feet not quite flat."""
SIGMA_ACCEL = (3e-3, 1e-3)
"""What a lock-in is taken to be off by [m/s^2], forward and along the torso."""
MEASURED_SD_DEG = 0.75
"""An offset whose posterior standard deviation is under this is measured; above, it is
reported as not measured and left as it was."""
GN_ITERATIONS = 3
G = 9.81


def _joints_up(rm: RobotModel, body: int) -> list[int]:
    """The joints (configuration order) from ``body`` up to the root."""
    m, index = rm.model, {int(j): k for k, j in enumerate(rm.joint_ids)}
    out = []
    while body > 0:
        adr = int(m.body_jntadr[body])
        out += [index[j] for j in range(adr, adr + int(m.body_jntnum[body])) if j in index]
        body = int(m.body_parentid[body])
    return out


def leg_chain(rm: RobotModel, foot: int) -> list[int]:
    """The joints (configuration order) between foot ``foot`` and the IMU's body."""
    a = _joints_up(rm, int(rm.foot_body_ids[foot]))
    b = _joints_up(rm, int(rm.model.site_bodyid[rm.imu_site]))
    return sorted(set(a) ^ set(b))


def swing_size(rm: RobotModel) -> float:
    """The torso's travel either way in the swings [m] (:data:`SWING_PER_COM_HEIGHT`)."""
    return SWING_PER_COM_HEIGHT * rm.standing_pose().com_height


def swing_vector(rm: RobotModel, kind: str, size: float | None = None) -> np.ndarray:
    """The joints' move [rad] that moves the torso ``size`` over flat feet with its orientation
    kept and its height free: forward (``thigh``: the sagittal ankle group held; ``shank``: the
    sagittal hip group held) or sideways (``lateral``); ``size`` defaults to :func:`swing_size`.
    From each leg's Jacobian at the standing pose, so any robot's."""
    size = swing_size(rm) if size is None else size
    config, m = rm.config, rm.model
    held_group = {"thigh": "sagittal.ankle", "shank": "sagittal.hip"}.get(kind)
    held = {j for g in config.groups if g.key == held_group for j in g.joints}
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_forward(m, d)
    out = np.zeros(len(config.joints))
    want = np.array([0.0, -size, 0.0, 0, 0, 0]) if kind == "lateral" else np.array([-size, 0.0, 0.0, 0, 0, 0])
    weight = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])  # the height follows
    for foot in rm.foot_body_ids.tolist():
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, d, jacp, jacr, int(foot))  # the foot's move against the torso's: reversed
        joints = [k for k in _joints_up(rm, int(foot)) if config.joints[k] not in held]
        jac = np.vstack([jacp, jacr])[:, rm.dof_adr[joints]]
        dq, *_ = np.linalg.lstsq(jac * weight[:, None], want * weight, rcond=None)
        out[joints] += dq
    return out


def swing_plan(q0: np.ndarray, vec: np.ndarray, flip: np.ndarray,
               cycles: int | None = None) -> tuple[Callable[[float], np.ndarray], float]:
    """Goals in the encoders' frame (``flip``: -1 for a joint that reads reversed) of a swing
    about ``q0`` (the physical pose) of ``cycles`` whole cycles (default ``SWING_CYCLES``)
    after its ramp, and its length [s]."""
    w = 2.0 * math.pi * SWING_HZ
    seconds = 2.0 * RAMP_S + (SWING_CYCLES if cycles is None else cycles) / SWING_HZ

    def at(t: float) -> np.ndarray:
        # Up over RAMP_S, the cycles locked in, then down over RAMP_S: the swing ended at its
        # crest once, and the rest's hold stepped the torso back by its travel in one tick (random:7's
        # ankle then held 2.4 N*m, and the robot fell in the next swing).
        s = min(1.0, max(t, 0.0) / RAMP_S, max(seconds - t, 0.0) / RAMP_S)
        return flip * (q0 + vec * s * math.sin(w * t))

    return at, seconds


@dataclass
class Swing:
    """One swing as read: times [s], the joints' physical readings (n, joints) [rad], the
    accelerometer (n, 3) [m/s^2] and the world's up (n, 3), both in the IMU site's frame."""

    kind: str
    t: np.ndarray
    q: np.ndarray
    accel: np.ndarray
    up: np.ndarray
    size: float | None = None
    """The torso's travel either way it was planned at [m] (None: :func:`swing_size`'s)."""
    n_cycles: int | None = None
    """Its whole cycles after the ramp (None: ``SWING_CYCLES``)."""

    def cycles(self) -> Swing:
        """The whole cycles after the ramp."""
        n = SWING_CYCLES if self.n_cycles is None else self.n_cycles
        keep = (self.t >= RAMP_S) & (self.t < RAMP_S + n / SWING_HZ)
        return dataclasses.replace(self, t=self.t[keep], q=self.q[keep], accel=self.accel[keep], up=self.up[keep])


def _basis(t: np.ndarray, harmonics: int = 3) -> np.ndarray:
    w = 2.0 * math.pi * SWING_HZ
    cols = [np.ones_like(t), t - t.mean()]
    for h in range(1, harmonics + 1):
        cols += [np.cos(h * w * t), np.sin(h * w * t)]
    return np.stack(cols, axis=1)


def lock_in(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(2, columns): each column's component in phase (cos) and in quadrature (sin) at the swing's frequency."""
    coef, *_ = np.linalg.lstsq(_basis(t), x, rcond=None)
    return coef[2:4]


class FootKinematics:
    """The IMU site's pose in a foot's frame for joint angles; the foot flat as it stands."""

    def __init__(self, rm: RobotModel, foot: int) -> None:
        self.rm, self.m = rm, rm.model
        self.d = mujoco.MjData(self.m)
        self.foot = int(rm.foot_body_ids[foot])
        self.d.qpos[:] = rm.standing_pose().qpos
        mujoco.mj_kinematics(self.m, self.d)
        self.foot_world = self.d.xmat[self.foot].reshape(3, 3).copy()

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.d
        d.qpos[self.rm.qpos_adr] = q
        mujoco.mj_kinematics(self.m, d)
        rf = d.xmat[self.foot].reshape(3, 3)
        return rf.T @ (d.site_xpos[self.rm.imu_site] - d.xpos[self.foot]), rf.T @ d.site_xmat[self.rm.imu_site].reshape(3, 3)

    def up(self, q: np.ndarray) -> np.ndarray:
        """The world's up in the IMU site's frame, the joints at ``q``."""
        return (self.foot_world @ self.pose(q)[1])[2]

    def swing(self, q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the joints at ``q`` (n, joints): the world's up in the IMU site's frame, averaged
        (3,), and the lock-in (2, 3) of what an accelerometer at the site reads."""
        poses = [self.pose(qk) for qk in q]
        p = np.array([x[0] for x in poses])
        coef, *_ = np.linalg.lstsq(_basis(t), p, rcond=None)
        w = 2.0 * math.pi * SWING_HZ
        acc = np.zeros_like(p)
        for h in range(1, 4):  # the fitted motion's second derivative
            acc -= (h * w) ** 2 * (np.outer(np.cos(h * w * t), coef[2 * h]) + np.outer(np.sin(h * w * t), coef[2 * h + 1]))
        fw = self.foot_world
        world = np.array([fw @ r for _, r in poses])  # the site's orientation, the foot flat
        up = world[:, 2, :]  # each row: the world's up in the site's frame
        force = np.einsum("nji,nj->ni", world, acc @ fw.T + np.array([0.0, 0.0, G]))
        return up.mean(axis=0), lock_in(force, t)


def _delayed(li: np.ndarray, delay: float) -> np.ndarray:
    """A lock-in (2, k) of a signal delayed by ``delay`` [s]."""
    c, s = math.cos(2 * math.pi * SWING_HZ * delay), math.sin(2 * math.pi * SWING_HZ * delay)
    return np.array([li[0] * c - li[1] * s, li[0] * s + li[1] * c])


def features(ups: Sequence[np.ndarray], lock_ins: Sequence[np.ndarray], still_up: np.ndarray | None = None) -> np.ndarray:
    """Per swing: the world's up in the IMU site's frame over it (x, y: the legs' sums, each
    joint's reading dithered by the swing through its encoder's steps, where a still pose reads
    one step for up to half of one) and its lock-in forward and along the torso, in units of
    what each is taken to be off by."""
    out = [] if still_up is None else [still_up[:2] / np.linalg.norm(still_up) / SIGMA_GRAVITY]
    for up, li in zip(ups, lock_ins, strict=True):
        out += [up[:2] / np.linalg.norm(up) / SIGMA_GRAVITY, (li[:, [0, 2]] / np.array(SIGMA_ACCEL)).ravel()]
    return np.concatenate(out)


def measured_features(swings: Sequence[Swing], still_up: np.ndarray | None = None) -> np.ndarray:
    return features([s.up.mean(axis=0) for s in swings], [lock_in(s.accel, s.t) for s in swings], still_up)


def predicted_features(kin: FootKinematics, swings: Sequence[Swing], offsets: np.ndarray, delay: float,
                       still_q: np.ndarray | None = None) -> np.ndarray:
    ups, lock_ins = [], []
    for s in swings:
        up, li = kin.swing(s.q - offsets, s.t)
        ups.append(up)
        lock_ins.append(_delayed(li, delay))
    return features(ups, lock_ins, None if still_q is None else kin.up(still_q - offsets))


@dataclass
class LegFit:
    joints: list[int]
    offsets: np.ndarray
    """(joints of the configuration,): the offsets found, zero outside ``joints``."""
    sd: np.ndarray
    """(len(joints),): their posterior standard deviations [rad]."""
    delay_s: float
    residual: np.ndarray


def fit_leg(kin: FootKinematics, joints: list[int], swings: Sequence[Swing], y: np.ndarray, n_joints: int,
            still_q: np.ndarray | None = None) -> LegFit:
    """Offsets of ``joints`` and the accelerometer's delay fitted to ``y`` (:func:`features`)."""
    d, delay = np.zeros(n_joints), 0.0
    prior = np.concatenate([np.full(len(joints), math.radians(PRIOR_DEG)), [DELAY_PRIOR_S]])
    step = np.concatenate([np.full(len(joints), math.radians(0.5)), [0.002]])
    for _ in range(GN_ITERATIONS):
        f0 = predicted_features(kin, swings, d, delay, still_q)
        jac = np.empty((len(f0), len(joints) + 1))
        for c in range(len(joints) + 1):
            dd, tau = d.copy(), delay
            if c < len(joints):
                dd[joints[c]] += step[c]
            else:
                tau += step[c]
            jac[:, c] = (predicted_features(kin, swings, dd, tau, still_q) - f0) / step[c]
        x = np.concatenate([d[joints], [delay]])
        a = np.vstack([jac, np.diag(1.0 / prior)])
        b = np.concatenate([y - f0, -x / prior])
        dx, *_ = np.linalg.lstsq(a, b, rcond=None)
        d[joints] += dx[:-1]
        delay += float(dx[-1])
    sd = np.sqrt(np.diag(np.linalg.inv(a.T @ a)))[:-1]
    return LegFit(joints, d, sd, delay, y - predicted_features(kin, swings, d, delay, still_q))


def replay(config: RobotConfig, plant: Plant, offsets: np.ndarray, q0: np.ndarray,
           vectors: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, list[Swing]]:
    """The still stand at ``q0`` (the physical pose) and the swings about it in the simulation
    given ``plant`` with ``offsets`` as its zero offsets: what the robot would read if it were
    that plant (the accelerometer averaged over each tick, as an IMU's filter does). Returns
    the still readings, the world's up in the IMU site's frame then, and the swings."""
    sim = dataclasses.replace(plant, zero_offset_rad={j: float(v) for j, v in zip(config.joints, offsets, strict=True)},
                              reversed_joints=(), tilt_bias_rad=(0.0, 0.0), imu_latency_s=0.0)
    b = MuJoCoBackend(config, plant=sim)
    b.reset()
    dt, site = config.control_period_s, b.rm.imu_site
    hold = Command(q0 + offsets)
    for _ in range(round(STILL_S / dt)):
        b.step(hold)
    qs, ups = [], []
    for _ in range(round(STILL_S / dt)):
        obs = b.step(hold)
        qs.append(obs.q)
        ups.append(b.data.site_xmat[site].reshape(3, 3)[2].copy())
    swings = []
    ones = np.ones(len(config.joints))
    for kind in SWINGS:
        at, seconds = swing_plan(q0, vectors[kind], ones)
        n = round(seconds / dt)
        t, q, acc, up = np.arange(n) * dt, np.empty((n, len(q0))), np.empty((n, 3)), np.empty((n, 3))
        v_prev = np.zeros(3)
        for k in range(n):
            obs = b.step(Command(at(t[k]) + offsets))
            v6 = np.zeros(6)
            mujoco.mj_objectVelocity(b.model, b.data, mujoco.mjtObj.mjOBJ_SITE, site, v6, 0)
            r = b.data.site_xmat[site].reshape(3, 3)
            q[k], acc[k], up[k] = obs.q, r.T @ ((v6[3:] - v_prev) / dt + np.array([0.0, 0.0, G])), r[2]
            v_prev = v6[3:].copy()
        swings.append(Swing(kind, t, q, acc, up).cycles())
        for _ in range(round(1.0 / dt)):
            b.step(hold)
    b.close()
    return np.mean(qs, axis=0), np.mean(ups, axis=0), swings


@dataclass
class ZeroFit:
    """The legs' offsets found (physical joint frame: a joint reads its angle plus this)."""

    offsets_rad: dict[str, float]
    sd_rad: dict[str, float]
    not_measured: list[str]
    delay_s: float
    residual: float
    """The features' RMS residual, in units of what each is taken to be off by."""

    def to_dict(self) -> dict:
        return {**offsets_dict(self.offsets_rad, self.sd_rad, self.not_measured),
                "accelerometer_delay_s": round(self.delay_s, 4), "residual": round(self.residual, 3)}


def offsets_dict(offsets_rad: dict[str, float], sd_rad: dict[str, float], not_measured: list[str]) -> dict:
    """Offsets found, their posterior sd and what was not measured, as calibrate's JSON has them."""
    return {"offsets_rad": {j: round(v, 6) for j, v in offsets_rad.items()},
            "sd_rad": {j: round(v, 6) for j, v in sd_rad.items()}, "not_measured": not_measured}


def fit_zero_offsets(config: RobotConfig, still_q: np.ndarray, swings: Sequence[Swing],
                     still_up: np.ndarray | None = None, plant: Plant | None = None, corrections: int = 2,
                     log: Callable[[str], None] = print, centre: np.ndarray | None = None) -> ZeroFit:
    """Every leg's offsets from the swings (``still_q``: the readings standing still between
    them; ``still_up``: the world's up in the IMU site's frame then, fitted too when given),
    each fit made again ``corrections`` times without what a replay at the offsets found says
    the flat-feet kinematics miss. ``centre``: the goals the swings were about (default
    ``still_q``), which the replays send too."""
    model = load_mj_model(config)
    rm = RobotModel(config, model)
    plant = plant or nominal_plant(config, model)
    n = len(config.joints)
    y = measured_features(swings, still_up)
    at = None if still_up is None else still_q
    kins = [FootKinematics(rm, f) for f in range(len(rm.foot_body_ids))]
    chains = [leg_chain(rm, f) for f in range(len(kins))]
    vectors = {s.kind: swing_vector(rm, s.kind, s.size) for s in swings}  # the replays swing as the robot did
    misses = [np.zeros_like(y) for _ in kins]
    q0 = (still_q if centre is None else centre).copy()
    for it in range(corrections + 1):
        fits = [fit_leg(kin, chain, swings, y - miss, n, at) for kin, chain, miss in zip(kins, chains, misses, strict=True)]
        est = np.zeros(n)
        counts = np.zeros(n)
        for f in fits:
            est[f.joints] += f.offsets[f.joints]
            counts[f.joints] += 1
        est = est / np.maximum(counts, 1)  # a joint both legs' chains share (the waist): their mean
        log(f"calibrate: zero offsets, fit {it + 1}: residual {np.sqrt(np.mean(np.concatenate([f.residual for f in fits]) ** 2)):.2f}")
        if it == corrections:
            break
        rq, rup, rswings = replay(config, plant, est, q0 - est, vectors)
        y_sim = measured_features(rswings, None if still_up is None else rup)
        misses = [y_sim - predicted_features(kin, rswings, est, 0.0, None if still_up is None else rq) for kin in kins]
    offsets: dict[str, float] = {}
    sds: dict[str, float] = {}
    for f in fits:
        for k, j in enumerate(f.joints):
            name = config.joints[j]
            sd = float(f.sd[k])
            if name not in sds or sd < sds[name]:
                offsets[name], sds[name] = float(est[j]), sd
    not_measured = [j for j, sd in sds.items() if sd > math.radians(MEASURED_SD_DEG)]
    residual = float(np.sqrt(np.mean(np.concatenate([f.residual for f in fits]) ** 2)))
    return ZeroFit({j: v for j, v in offsets.items() if j not in not_measured},
                   sds, not_measured, float(np.mean([f.delay_s for f in fits])), residual)


def calibrate_zero(ex: Experimenter, config: RobotConfig, mount_rad: Sequence[float] = (0.0, 0.0),
                   reversed_joints: Sequence[str] = (), plant: Plant | None = None,
                   log: Callable[[str], None] = print) -> ZeroFit:
    """On the robot (through ``ex``): :func:`record_zero`, then :func:`fit_zero_offsets`."""
    centre, still_q, still_up, swings = record_zero(ex, config, mount_rad, reversed_joints, log)
    return fit_zero_offsets(config, still_q, swings, still_up, plant=plant, log=log, centre=centre)


def record_zero(ex: Experimenter, config: RobotConfig, mount_rad: Sequence[float] = (0.0, 0.0),
                reversed_joints: Sequence[str] = (),
                log: Callable[[str], None] = print) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Swing]]:
    """On the robot (through ``ex``): stand still, then the three swings about where it stands.
    ``mount_rad``: the IMU board's tilt beyond what the backend already turns back (what
    :func:`app.lab.calibrate.calibrate_imu` found this run); ``reversed_joints``: joints that
    read reversed (their goals and readings are flipped). Returns, in the joints' own frame,
    the goals the swings are about and the readings standing still there, the world's up in
    the IMU site's frame then, and the swings."""
    flip = np.ones(len(config.joints))
    flip[[config.joints.index(j) for j in reversed_joints]] = -1.0
    board = quat_to_mat(mount_quat(*mount_rad))  # v_board = M^T v_site
    # Around the goals the servos hold, not where the joints read: a loaded servo stands off
    # its goal by what it holds over its stiffness (a knee 2-3 deg), and a goal sent where it
    # reads lets it sink by that again (one robot so sank into a fall).
    reading = ex.backend.sense().q
    held = ex.held_goals()
    q_here = flip * np.where(np.isfinite(held), held, reading)
    vectors = {kind: swing_vector(ex.rm, kind) for kind in SWINGS}
    # A joint that reads reversed reads outside its range in the model (its angle's negative):
    # the goals keep the swings' own extent around where it reads.
    extent = np.max([np.abs(v) for v in vectors.values()], axis=0)
    ends = flip * np.stack([q_here - extent, q_here + extent])
    ex.lo = np.minimum(ex.lo, ends.min(axis=0) - 1e-3)
    ex.hi = np.maximum(ex.hi, ends.max(axis=0) + 1e-3)
    still = ex.run("zero still", lambda t: flip * q_here, STILL_S)
    still_q = flip * still.q.mean(axis=0)  # where the joints read: the kinematics' pose
    still_up = np.mean([board @ quat_to_mat(q)[2] for q in still.quat], axis=0)
    gauge = TipGauge(ex.rm)
    # The ankles' torques say where the centre of pressure is; the fall check's torque limit
    # stays off, as it was: the unwritten offsets press the legs on each other.
    reading_current, watched = ex.backend.dx.read_current, ex.torque_watch
    ex.backend.set_read_current(True)
    ex.torque_watch = np.zeros(len(config.joints), dtype=bool)
    swings = []
    try:
        for kind in SWINGS:
            trace, size, cycles = _swing_within_the_feet(ex, gauge, kind, q_here, flip, log)
            assert trace.accel is not None
            up = np.array([board @ quat_to_mat(q)[2] for q in trace.quat])  # the world's up in the site's frame
            swings.append(Swing(kind, trace.t, flip * trace.q, trace.accel @ board.T, up, size, cycles).cycles())
            ex.run("zero rest", lambda t: flip * q_here, 1.0)
    finally:
        ex.backend.set_read_current(reading_current)
        ex.torque_watch = watched
    return q_here, still_q, still_up, swings


def _swing_within_the_feet(ex: Experimenter, gauge: TipGauge, kind: str, q_here: np.ndarray, flip: np.ndarray,
                           log: Callable[[str], None]) -> tuple[Trace, float, int]:
    """One swing of ``kind`` about ``q_here``, sized by a short swing first so that the feet's
    centre of pressure stays within :data:`~app.lab.calibrate_tip.TIP_PLAN` of the way to the
    soles' edge (up to :func:`swing_size`), stopped where it comes past
    :data:`~app.lab.calibrate_tip.TIP_SHARE` and made again smaller; a smaller swing is made for
    more cycles (:data:`~app.lab.calibrate_tip.MORE_CYCLES`). Returns it, its travel and its cycles."""
    full = swing_size(ex.rm)

    def swing(name: str, size: float, cycles: int | None = None) -> Trace:
        at, seconds = swing_plan(q_here, swing_vector(ex.rm, kind, size), flip, cycles)
        # On the robot's own clock (its servos'), as the lock-in is: a virtual robot starved of CPU
        # runs slow, and a swing on the host's clock reached it faster, near its sway (one fell so).
        trace = ex.run(name, at, seconds, robot_clock=True, watch=tip_watch(gauge, flip))
        if trace.stopped is not None:  # back to the stand from where it stopped, smoothly; settle
            last = trace.goal[-1].copy()
            ex.run("zero return", lambda t: last + smoothstep(t / tip.RETURN_S) * (flip * q_here - last), tip.RETURN_S)
            ex.run("zero rest", lambda t: flip * q_here, tip.SETTLE_S)
        return trace

    small = tip.PROBE_SHARE * full
    log(f"calibrate: zero offsets: the {kind} swing, first at {1e3 * small:.0f} mm")
    probe = swing(f"zero probe {kind}", small, tip.PROBE_CYCLES)
    size = None if probe.stopped else fitting_size(gauge, probe, flip, small, full, RAMP_S)
    if size is None:
        why = probe.stopped or f"the centre of pressure past {tip.TIP_PLAN:.0%} of the way to the soles' edge"
        raise IdentifyError(f"calibrate: zero swing {kind}: {why} even at {1e3 * small:.0f} mm either way: the feet "
                            "would not stay flat")
    for _ in range(tip.SWING_TRIES):
        cycles = round(SWING_CYCLES * min(tip.MORE_CYCLES, (full / size) ** 2))
        log(f"calibrate: zero offsets: the {kind} swing, {1e3 * size:.0f} mm ({2 * RAMP_S + cycles / SWING_HZ:.0f} s)")
        trace = swing(f"zero swing {kind}", size, cycles)
        if trace.stopped is None:
            return trace, size, cycles
        log(f"calibrate: zero offsets: the {kind} swing stopped at {trace.t[-1]:.1f} s: {trace.stopped}")
        size *= tip.SWING_SHRINK
    raise IdentifyError(f"calibrate: zero swing {kind}: {trace.stopped} after {tip.SWING_TRIES} tries, the last at "
                        f"{1e3 * size / tip.SWING_SHRINK:.0f} mm either way: the feet would not stay flat")
