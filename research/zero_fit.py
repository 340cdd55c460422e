"""A trial of calibrating zero offsets from standing statics, and why it does not yet hold.

    python -m research.zero_fit [--robot surena_mini] [--seed 3] [--ideal] [--dither 0.8]

The robot here is the simulation given a random plant (:func:`backends.plant.random_plant`:
zero offsets within 1.5 deg, IMU mounting tilt within 2 deg, torso CoM and mass errors, and the
servos' stiffness, friction and play), driven through the same plans a robot would be;
``--ideal`` keeps only the offsets, the tilt and the CoM (the fit's own frictionless model
otherwise). The fit: below, as it would run in ``pushlab robot calibrate``.

Measured 2026-12-24 on surena_mini, random:3 (22 s a run):

* Standing on its servos, the passive robot sways in pitch for 5 s after a move (period 1.1 s):
  damping the simulation's floating base (:data:`BASE_DAMPING`) reaches the same static
  equilibrium in 1.3 s, to 0.05 mrad of the IMU's gravity and 1 mN*m of every torque.
* Any lateral move of one leg group (both hip rolls, or both ankle rolls) squeezes the legs
  against each other: the feet creep in the simulation for seconds, and what the pose reads
  depends on how it was reached (up to 0.1 N*m at the hip rolls). Such moves are left out; the
  squeeze is fitted as a nuisance per pose (:attr:`Pose.spread`).
* ``--ideal --dither 0``: the whitened residual falls from 48 to 2.9, the offsets are found
  to 0.0-0.7 deg (legs), the IMU's roll to 0.05 deg, its pitch to 0.2 deg; the sagittal pitch
  joints (hip pitch, IMU pitch) stay nearly degenerate (0.8 deg standard deviation) even with
  a squat, and the chord iterations still step 1.6 deg at the third: the joints' derivatives,
  taken from the settled state, carry the squeeze too.
* With the dither the robot needs against friction (0.8 deg on every joint at 2.5 Hz), even the
  true plant's simulation reads 1-2 mrad and 0.06-0.13 N*m off the robot's averaged readings
  (11 mrad on the pose leaning on its toes): the dither rocks the robot on its feet, and a
  rocking average is not the static equilibrium.

* Without the dither, each pose approached from both sides (every joint 1.5 deg over, then
  back; the two readings averaged): the two sides differ by 15-17 mrad of torso pitch and up to
  0.13 N*m (each joint stops anywhere in its friction band and play: 24 N*m/rad against up to
  0.06 N*m and 0.5 deg, three pitch joints in series), and their mean is still 1.3 mrad and
  0.04-0.05 N*m off the true plant's simulation (12.7 mrad in the squat). A servo's friction
  holds as much torque as a degree of offset loads it with.

So standing statics as built here do not reach the issue's 0.5 deg (``research/zero_offsets.py``
found the legs to 0.02-0.14 deg at 5 mN*m of torque noise; the gears' friction is ten times
that). What is left to try: a dither that moves one leg joint at a time (no rocking), poses
reached by one fixed path on the robot and in the simulation alike, derivatives from whole
settles, and the friction band itself as a nuisance per joint and pose. Better still, the
design this trial points to: a Dynamixel's encoder reads its output shaft, so the joints'
readings (not the goals) give the legs' true angles up to the offsets, whatever friction and
play did. With both feet flat and unmoved, each pose's IMU gravity against the legs'
kinematics (each foot level: the sum of a leg's pitch and of its roll offsets, with the IMU's
tilt, to the IMU's noise) and the two feet's relative pose through the legs (the same in every
pose: what differs between the legs) are then exact; only what is the same in both legs and
splits between hip, knee and ankle needs the torques, at the friction's 0.03-0.06 N*m.

And some of it standing cannot tell at all. The robot on both feet knows its torso's pitch
only as the IMU's reading less the board's tilt, or as the legs' angles less their offsets;
the servos' torques see where the mass above each joint is, and a torso pitched by an angle
puts its mass where a torso upright with its CoM moved forward does. On surena_mini
(2.78 kg above the hips, its CoM 0.136 m over them, the torso 1.68 kg) 1 deg of IMU tilt
with the legs' pitch offsets summing to it reads, in every pose on both feet, as a torso CoM
3.9 mm forward: within the CoM's own spread (10 mm), and told apart only by how the arms'
poses move the upper body's CoM, at a few mN*m. The same holds in roll. What standing can
calibrate is what the controller's estimate depends on (where the CoM is over the feet, and
what differs between the legs), not each offset and the IMU's tilt to 0.5 deg.

The method: a zero offset ``d`` makes an encoder read ``q + d`` for a joint at ``q``, so a
servo sent ``g`` holds ``g - d``, which the encoders cannot see; standing on both feet, the
IMU's gravity and every servo's current can. The robot stands in the nominal pose, a squat,
each gain group moved either way and each two leg groups of a plane together, each pose
simulated first; each held with a dither and averaged over whole dither periods. The fit is
linearised least squares with a prior on every unknown (:data:`PRIORS`), relinearised twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from app.lab.calibrate import _leg_joints as calibrate_leg_joints
from backends.mujoco_backend import MuJoCoBackend, build_model
from backends.plant import Plant, mount_quat, nominal_plant, plant_from_dict, random_plant, torque_limits
from controller.config import RobotConfig
from controller.estimator import quat_to_mat
from controller.model import RobotModel
from controller.types import Command
from robots import resolve_robot

RAMP_S = 1.5
"""Each pose's ramp from the nominal and back [s]: slow, so that the robot hardly sways."""
HOLD_S = 4.5
DITHER_DEG = 0.8
"""Every joint's dither while a pose is held [deg]: over the friction band and half the play."""
DITHER_HZ = 2.5
AVERAGE_PERIODS = 6
"""The readings are averaged over the last this many whole dither periods of each hold."""
SQUAT = 0.06
"""The squat's depth, a fraction of the CoM's height (and a rise of half that, where the knees allow)."""
LEG_MOVE_DEG = 4.0
LIMB_MOVE_DEG = 30.0
TORQUE_FRACTION = 0.5
TIP_DEG = 6.0
"""A pose that tilts the simulated torso more than this from the nominal's is not taken."""
SETTLE_S = 2.0
"""The simulation's settling on a pose [s]; a perturbation's after the settled state: :data:`PERTURB_TICKS`."""
PERTURB_TICKS = 100
BASE_DAMPING = (20.0, 2.0)
"""Damping on the fit simulation's floating base, linear [N*s/m] and angular [N*m*s/rad]:
a standing robot sways for seconds on its servos' stiffness, and a static equilibrium does not
depend on damping, so the simulation reaches it in a fraction of the time."""
AVERAGE_TICKS = 10
PRIORS = {"joint": math.radians(1.5), "tilt": math.radians(2.0), "com": 0.01, "mass": 0.1}
"""One standard deviation of each unknown before measuring: a horn's assembly, a board's
mounting, the torso's parts placed unevenly, the torso's mass (a factor)."""
STEPS = {"joint": math.radians(0.5), "tilt": math.radians(0.5), "com": 0.002, "mass": 0.05}
NOISE = {"gravity": 3e-4, "torque": 0.005}
"""The least a pose's averaged reading is taken to be off by: the IMU's gravity [rad], a
servo's torque [N*m] (a current's LSB is 2.7 mN*m, and what friction the dither leaves)."""
MEASURED_DEG = 0.25
"""An offset whose posterior standard deviation is under this is measured (written); above,
reported but left as it was."""


def leg_joints(config: RobotConfig, rm: RobotModel) -> list[str]:
    """The joints on a chain from the root to a foot, in the configuration's order."""
    legs = calibrate_leg_joints(config, rm)
    return [j for j in config.joints if j in legs]


def unknown_joints(config: RobotConfig, rm: RobotModel) -> list[str]:
    """The joints whose offset standing can tell: the legs' and every gain group's (the arms)."""
    legs = set(leg_joints(config, rm))
    grouped = {j for g in config.groups for j in g.joints}
    return [j for j in config.joints if j in legs or j in grouped]


def candidate_poses(config: RobotConfig, rm: RobotModel) -> list[tuple[str, np.ndarray]]:
    """The nominal, then each gain group's joints moved either way by its signs (a leg group
    :data:`LEG_MOVE_DEG`, any other :data:`LIMB_MOVE_DEG`), then each two leg groups of one
    plane moved together, all four ways (one of them sways the robot on parallel legs, where
    each alone squeezes the legs against each other), inside the joints' ranges."""
    legs = set(leg_joints(config, rm))
    q0 = rm.q_nominal.copy()
    lo, hi = rm.q_min + math.radians(2.0), rm.q_max - math.radians(2.0)

    def moved(*moves: tuple[object, float]) -> np.ndarray:
        q = q0.copy()
        for g, way in moves:
            size = math.radians(LEG_MOVE_DEG if any(j in legs for j in g.joints) else LIMB_MOVE_DEG)
            q[[config.joints.index(j) for j in g.joints]] += way * size * np.asarray(g.signs, dtype=float)
        return np.clip(q, lo, hi)

    def sign(way: float) -> str:
        return "+" if way > 0 else "-"

    out = [("nominal", q0)]
    for depth in (SQUAT, -0.5 * SQUAT):
        q = squat(rm, depth * rm.standing_pose().com_height)
        if q is not None:
            out.append((f"{'squat' if depth > 0 else 'rise'} {abs(depth):.0%}", np.clip(q, lo, hi)))
    for g in config.groups:
        out += [(f"{g.key} {sign(w)}", moved((g, w))) for w in (1.0, -1.0)]
    leg_groups = [g for g in config.groups if any(j in legs for j in g.joints)]
    for a, ga in enumerate(leg_groups):
        for gb in leg_groups[a + 1:]:
            if ga.key.split(".")[0] != gb.key.split(".")[0]:
                continue
            out += [(f"{ga.key} {sign(wa)} {gb.key} {sign(wb)}", moved((ga, wa), (gb, wb)))
                    for wa in (1.0, -1.0) for wb in (1.0, -1.0)]
    return out


def squat(rm: RobotModel, depth: float) -> np.ndarray | None:
    """The nominal pose with the torso ``depth`` [m] lower over feet that stay flat where they
    are (each leg's joints by its Jacobian at the nominal pose), or None when a leg cannot."""
    m = rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_forward(m, d)
    q = rm.q_nominal.copy()
    dof_of = {int(a): k for k, a in enumerate(rm.dof_adr)}
    for foot in rm.foot_body_ids.tolist():
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, d, jacp, jacr, int(foot))
        chain, b = [], int(foot)
        while b > 0:
            for j in range(m.body_jntnum[b]):
                dof = int(m.jnt_dofadr[int(m.body_jntadr[b]) + j])
                if dof in dof_of:
                    chain.append(dof)
            b = int(m.body_parentid[b])
        if len(chain) < 3:
            return None
        jac = np.vstack([jacp, jacr])[:, chain]
        want = np.array([0.0, 0.0, depth, 0.0, 0.0, 0.0])  # the foot up to the torso: the torso down
        dq, *_ = np.linalg.lstsq(jac, want, rcond=None)
        if np.linalg.norm(jac @ dq - want) > 0.1 * abs(depth):
            return None
        for dof, v in zip(chain, dq, strict=True):
            q[dof_of[dof]] += v
    return q


def dithered(q0: np.ndarray, goal: np.ndarray, joints: np.ndarray) -> tuple[Callable[[float], np.ndarray], float]:
    """From ``q0`` to ``goal`` (a smooth ramp), held with the dither on ``joints``, back to ``q0``."""
    amp = math.radians(DITHER_DEG)
    hold = HOLD_S

    def s(x: float) -> float:
        x = min(max(x, 0.0), 1.0)
        return x * x * (3 - 2 * x)

    def at(t: float) -> np.ndarray:
        if t < RAMP_S:
            return q0 + s(t / RAMP_S) * (goal - q0)
        if t < RAMP_S + hold:
            q = goal.copy()
            q[joints] += amp * math.sin(2 * math.pi * DITHER_HZ * (t - RAMP_S))
            return q
        return goal + s((t - RAMP_S - hold) / RAMP_S) * (q0 - goal)

    return at, RAMP_S + hold + RAMP_S + 0.2


def averaging_window() -> tuple[float, float]:
    """The part of a pose's plan [s] its readings are averaged over: whole dither periods."""
    end = RAMP_S + HOLD_S
    return end - AVERAGE_PERIODS / DITHER_HZ, end


def gravity_xy(quat: np.ndarray) -> np.ndarray:
    """The world's z axis in the IMU's frame, its x and y, from wxyz quaternions (n, 4)."""
    w, x, y, z = np.asarray(quat, dtype=float).T
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x)], axis=-1)


@dataclass(frozen=True)
class Pose:
    name: str
    goal: np.ndarray
    spread: tuple[np.ndarray, ...] = ()
    """How the simulation's reading of the pose changes with the way it was reached (through
    each squeeze of the legs, one way against the other, halved): what the robot's feet, stuck
    to the floor, keep of its path. The fit takes each as a nuisance of its own."""


@dataclass(frozen=True)
class PoseReading:
    name: str
    goal: np.ndarray
    gravity: np.ndarray
    """(3,): the world's z axis in the IMU's frame, averaged."""
    torque: np.ndarray
    """(joints,) [N*m], averaged (NaN: not read)."""

    def vector(self) -> np.ndarray:
        return np.concatenate([self.gravity[:2], self.torque])


def frictionless(plant: Plant | None, config: RobotConfig, model: mujoco.MjModel) -> dict:
    """A plant's data for the fit's simulation: its stiffness, damping, torque limits and torso;
    no friction, play, deadband, latency, bias or offset (what the dither or the fit takes)."""
    data = (plant or nominal_plant(config, model)).to_dict()
    for s in data["servo"].values():
        s.update(friction_Nm=0.0, backlash_rad=0.0, deadband_rad=0.0)
        if s["torque_limit_Nm"] is None:
            del s["torque_limit_Nm"]
    if data["torso"]["mass_kg"] is None:
        del data["torso"]["mass_kg"]
    return {"servo": data["servo"], "torso": data["torso"]}


class StandingModel:
    """The simulation's readings of the standing poses, and their derivatives by each unknown."""

    def __init__(self, config: RobotConfig, plant: Plant | None = None) -> None:
        self.config = config
        self.model = build_model(config, shared=True)
        self.base = frictionless(plant, config, self.model)
        self.joints: list[str] = []
        self._backends: dict[tuple, MuJoCoBackend] = {}

    def backend(self, com: Sequence[float] = (0.0, 0.0), mass: float = 0.0) -> MuJoCoBackend:
        key = (round(com[0], 6), round(com[1], 6), round(mass, 6))
        if key not in self._backends:
            data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.base.items()}
            torso = dict(data["torso"])
            offset = torso.get("com_offset_m", [0.0, 0.0, 0.0])
            torso["com_offset_m"] = [offset[0] + com[0], offset[1] + com[1], offset[2]]
            if "mass_kg" in torso:
                torso["mass_kg"] = torso["mass_kg"] * (1.0 + mass)
            data["torso"] = torso
            b = MuJoCoBackend(self.config, plant=plant_from_dict(data, self.config, self.model))
            free = [j for j in range(b.model.njnt) if b.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
            for j in free:
                adr = int(b.model.jnt_dofadr[j])
                b.model.dof_damping[adr:adr + 3] += BASE_DAMPING[0]
                b.model.dof_damping[adr + 3:adr + 6] += BASE_DAMPING[1]
            self._backends[key] = b
        return self._backends[key]

    def settle(self, b: MuJoCoBackend, goal: np.ndarray,
               via: np.ndarray | None = None) -> tuple[np.ndarray, bytes, float, float]:
        """The pose settled from the standing one (through ``via`` first, when given): its
        reading, the state, the torso's largest tilt [deg] and the largest torque as a fraction
        of its servo's limit."""
        b.reset()
        q0 = b.rm.q_nominal
        n = round(SETTLE_S / self.config.control_period_s)
        ramp = max(1, n // 3)
        limit = torque_limits(b.model, b.rm.actuator_ids)
        tilt = frac = 0.0
        for k in range(n + (ramp if via is not None else 0)):
            if via is not None and k < ramp:
                s = (k + 1) / ramp
                target = q0 + s * s * (3 - 2 * s) * (via - q0)
            else:
                start = q0 if via is None else via
                s = min(1.0, (k + 1 - (ramp if via is not None else 0)) / ramp)
                target = start + s * s * (3 - 2 * s) * (goal - start)
            b.step(Command(target))
            tilt = max(tilt, b.ground_truth().tilt)
            frac = max(frac, float(np.max(np.abs(b.data.actuator_force[b.rm.actuator_ids]) / limit)))
        state = np.empty(mujoco.mj_stateSize(b.model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(b.model, b.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        return self._average(b, goal, state), state.tobytes(), math.degrees(tilt), frac

    def _average(self, b: MuJoCoBackend, goal: np.ndarray, state: np.ndarray, ticks: int = 0) -> np.ndarray:
        mujoco.mj_setState(b.model, b.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(b.model, b.data)
        rows = []
        for k in range(ticks + AVERAGE_TICKS):
            obs = b.step(Command(goal))
            if k >= ticks:
                rows.append(np.concatenate([gravity_xy(obs.imu_quat[None])[0],
                                            b.data.actuator_force[b.rm.actuator_ids]]))
        return np.mean(rows, axis=0)

    def reading(self, goal: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """The pose's reading for the unknowns ``theta`` (:meth:`unknowns`' order)."""
        theta = np.zeros(len(self.unknowns())) if theta is None else theta
        J = len(self.joints)
        b = self.backend(theta[J + 2:J + 4], float(theta[J + 4]))
        g = goal.copy()
        for k, name in enumerate(self.joints):
            g[self.config.joints.index(name)] -= theta[k]
        r, _, _, _ = self.settle(b, g)
        return tilted(r, theta[J:J + 2])

    def unknowns(self) -> list[tuple[str, str]]:
        """(name, kind) of each unknown, in the fit's order."""
        return ([(j, "joint") for j in self.joints] + [("imu tilt roll", "tilt"), ("imu tilt pitch", "tilt"),
                ("torso com x", "com"), ("torso com y", "com"), ("torso mass", "mass")])

    def jacobian(self, goal: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose's reading at ``theta`` and its derivatives (readings, unknowns)."""
        J = len(self.joints)
        b = self.backend(theta[J + 2:J + 4], float(theta[J + 4]))
        g = goal.copy()
        idx = [self.config.joints.index(n) for n in self.joints]
        g[idx] -= theta[:J]
        base, state_bytes, _, _ = self.settle(b, g)
        state = np.frombuffer(state_bytes)
        tilt = theta[J:J + 2]
        r0 = tilted(base, tilt)
        settled = self._average(b, g, state, PERTURB_TICKS)  # the perturbations' own reference
        cols = []
        for k in range(J):
            h = STEPS["joint"]
            moved = g.copy()
            moved[idx[k]] -= h
            cols.append((tilted(self._average(b, moved, state, PERTURB_TICKS), tilt) - tilted(settled, tilt)) / h)
        for axis in range(2):
            h = STEPS["tilt"]
            t = tilt.copy()
            t[axis] += h
            cols.append((tilted(base, t) - r0) / h)
        for axis in range(2):
            h = STEPS["com"]
            com = theta[J + 2:J + 4].copy()
            com[axis] += h
            r, _, _, _ = self.settle(self.backend(com, float(theta[J + 4])), g)
            cols.append((tilted(r, tilt) - r0) / h)
        h = STEPS["mass"]
        r, _, _, _ = self.settle(self.backend(theta[J + 2:J + 4], float(theta[J + 4]) + h), g)
        cols.append((tilted(r, tilt) - r0) / h)
        return r0, np.array(cols).T

    def close(self) -> None:
        for b in self._backends.values():
            b.close()
        self._backends.clear()


def tilted(reading: np.ndarray, tilt: Sequence[float]) -> np.ndarray:
    """A reading as an IMU mounted ``tilt`` (roll, pitch) [rad] reads its gravity."""
    if not np.any(tilt):
        return reading
    x, y = reading[:2]
    up = np.array([x, y, math.sqrt(max(0.0, 1.0 - x * x - y * y))])
    m = quat_to_mat(mount_quat(float(tilt[0]), float(tilt[1])))
    out = reading.copy()
    out[:2] = (m.T @ up)[:2]
    return out


@dataclass(frozen=True)
class ZeroFit:
    """What the poses said about each unknown (:meth:`StandingModel.unknowns`' order)."""

    names: list[str]
    kinds: list[str]
    estimate: np.ndarray
    sigma: np.ndarray
    """Each unknown's posterior standard deviation (scaled up by the fit's residual when that is
    larger than the readings' noise)."""
    residual: dict[str, float]
    """RMS of what the fitted simulation leaves of the readings: gravity [rad], torque [N*m]."""
    poses: list[str]

    def offsets(self) -> dict[str, float]:
        """The joints' offsets measured to :data:`MEASURED_DEG` [rad]."""
        return {n: float(v) for n, k, v, s in zip(self.names, self.kinds, self.estimate, self.sigma, strict=True)
                if k == "joint" and s < math.radians(MEASURED_DEG)}

    def to_dict(self) -> dict:
        rows = {}
        for n, k, v, s in zip(self.names, self.kinds, self.estimate, self.sigma, strict=True):
            if k in ("joint", "tilt"):
                rows[n] = {"deg": round(math.degrees(v), 3), "sigma_deg": round(math.degrees(s), 3),
                           **({"measured": bool(s < math.radians(MEASURED_DEG))} if k == "joint" else {})}
            elif k == "com":
                rows[n] = {"mm": round(1000 * v, 2), "sigma_mm": round(1000 * s, 2)}
            else:
                rows[n] = {"factor": round(1.0 + v, 4), "sigma": round(s, 4)}
        return {"unknowns": rows, "residual": {k: round(v, 6) for k, v in self.residual.items()},
                "poses": self.poses}


def fit(model: StandingModel, poses: Sequence[Pose], readings: Sequence[PoseReading], relinearise: int = 2,
        log: Callable[[str], None] = print) -> ZeroFit:
    """The unknowns that make the simulation's readings the robot's (see the module's docstring)."""
    unknowns = model.unknowns()
    n_main = len(unknowns)
    n_extra = sum(len(p.spread) for p in poses)
    prior = np.concatenate([[PRIORS[k] for _, k in unknowns], np.ones(n_extra)])
    theta = np.zeros(n_main + n_extra)
    measured = [r.vector() for r in readings]
    sigma = [np.concatenate([[NOISE["gravity"]] * 2, [NOISE["torque"]] * (len(m) - 2)]) for m in measured]
    jac, predicted = [], []
    col = n_main
    for p, r in zip(poses, readings, strict=True):
        r0, jr = model.jacobian(r.goal, theta[:n_main])
        extra = np.zeros((len(r0), n_extra))
        for v in p.spread:
            extra[:, col - n_main] = v
            col += 1
        predicted.append(r0)
        jac.append(np.hstack([jr, extra]))
    keep = [np.isfinite(m) for m in measured]
    A = np.vstack([(j / s[:, None])[k] for j, s, k in zip(jac, sigma, keep, strict=True)])
    info = A.T @ A + np.diag(1.0 / prior**2)
    for it in range(relinearise + 1):
        resid = np.concatenate([((m - p) / s)[k] for m, p, s, k in zip(measured, predicted, sigma, keep, strict=True)])
        step = np.linalg.solve(info, A.T @ resid - theta / prior**2)
        theta = theta + step
        log(f"calibrate: zero fit {it + 1}: whitened residual {math.sqrt(np.mean(resid**2)):.2f}, "
            f"largest step {math.degrees(float(np.max(np.abs(step[:len(model.joints) + 2])))):.3f} deg")
        predicted = [model.reading(r.goal, theta[:n_main]) + np.array(j[:, n_main:] @ theta[n_main:])
                     for r, j in zip(readings, jac, strict=True)]
    left = [(m - p)[k] for m, p, k in zip(measured, predicted, keep, strict=True)]
    whitened = np.concatenate([((m - p) / s)[k] for m, p, s, k in zip(measured, predicted, sigma, keep, strict=True)])
    scale = max(1.0, float(np.sqrt(np.mean(whitened**2))))
    cov = np.linalg.inv(info) * scale**2
    residual = {"gravity_rad": float(np.sqrt(np.mean(np.concatenate([x[:2] for x in left]) ** 2))),
                "torque_Nm": float(np.sqrt(np.mean(np.concatenate([x[2:] for x in left]) ** 2)))}
    return ZeroFit([n for n, _ in unknowns], [k for _, k in unknowns], theta[:n_main],
                   np.sqrt(np.diag(cov))[:n_main], residual,
                   [r.name for r in readings])


def reading_of(name: str, goal: np.ndarray, t: np.ndarray, quat: np.ndarray, torque: np.ndarray) -> PoseReading:
    """A pose's reading from a trace of its plan (:func:`dithered`, ``t`` from the plan's start)."""
    lo, hi = averaging_window()
    sel = (t >= lo) & (t < hi)
    g = gravity_xy(quat[sel]).mean(axis=0)
    up = np.array([g[0], g[1], math.sqrt(max(0.0, 1.0 - float(g @ g)))])
    with np.errstate(all="ignore"):
        tau = np.nanmean(torque[sel], axis=0) if np.isfinite(torque[sel]).any() else np.full(torque.shape[1], np.nan)
    return PoseReading(name, goal, up, tau)


def safe_poses(model: StandingModel, log: Callable[[str], None] = print) -> list[Pose]:
    """The candidate poses the nominal simulation stands still in: within :data:`TIP_DEG` of
    the nominal's tilt and :data:`TORQUE_FRACTION` of every servo's limit. A leg group whose move
    alone leaves readings that still drift after :data:`SETTLE_S` squeezes the legs against each
    other (the feet creep in the simulation; a real robot's stick), so it is not a pose, and
    every pose's :attr:`Pose.spread` is its readings reached through that squeeze either way."""
    b = model.backend()
    tilt0, noise = None, None
    kept, squeezes = [], []
    settle_ticks = round(SETTLE_S / model.config.control_period_s)
    for name, goal in candidate_poses(model.config, b.rm):
        r, state, tilt, frac = model.settle(b, goal)
        later = model._average(b, goal, np.frombuffer(state), settle_ticks)
        if noise is None:
            noise = np.concatenate([[NOISE["gravity"]] * 2, [NOISE["torque"]] * (len(r) - 2)])
        drift = float(np.max(np.abs(later - r) / noise))
        tilt0 = tilt if tilt0 is None else tilt0
        if tilt - tilt0 > TIP_DEG or frac > TORQUE_FRACTION or drift > 2.0:
            log(f"calibrate: pose {name} left out: in the simulation the torso tilts {tilt:.1f} deg, "
                f"a servo at {frac:.0%} of its limit, the readings drift {drift:.1f} noise")
            if drift > 2.0 and name.endswith(" +") and name.count(" ") == 1:
                squeezes.append(goal - b.rm.q_nominal)
            continue
        kept.append((name, goal))
    out = []
    for name, goal in kept:
        spread = []
        for move in squeezes:
            plus, _, _, _ = model.settle(b, goal, via=goal + move)
            minus, _, _, _ = model.settle(b, goal, via=goal - move)
            spread.append(0.5 * (plus - minus))
        out.append(Pose(name, goal, tuple(spread)))
    return out


def robot_readings(config: RobotConfig, plant: Plant, poses: Sequence[Pose], joints: np.ndarray) -> list[PoseReading]:
    """The poses on the simulated robot given ``plant``, one after the other as on a robot."""
    robot = MuJoCoBackend(config, plant=plant)
    robot.reset()
    q0 = robot.rm.q_nominal.copy()
    for _ in range(100):
        robot.step(Command(q0))
    out = []
    for pose in poses:
        at, seconds = dithered(q0, pose.goal, joints)
        n = round(seconds / config.control_period_s)
        t = np.arange(n) * config.control_period_s
        quat, tau = np.empty((n, 4)), np.empty((n, len(config.joints)))
        for k in range(n):
            obs = robot.step(Command(at(t[k])))
            quat[k], tau[k] = obs.imu_quat, robot.data.actuator_force[robot.rm.actuator_ids]
        out.append(reading_of(pose.name, pose.goal, t, quat, tau))
    robot.close()
    return out


def main() -> None:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="surena_mini")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--ideal", action="store_true", help="a plant of offsets, tilt and CoM only, frictionless")
    p.add_argument("--dither", type=float, default=0.8, help="every joint's dither [deg] (DITHER_DEG)")
    args = p.parse_args()
    global DITHER_DEG
    DITHER_DEG = args.dither
    config = resolve_robot(args.robot)
    model = StandingModel(config)
    plant = random_plant(config, model.model, args.seed)
    if args.ideal:
        drawn = plant.to_dict()
        data = frictionless(None, config, model.model)
        data["joints"] = {"zero_offset_rad": drawn["joints"]["zero_offset_rad"]}
        data["imu"] = {"tilt_bias_rad": drawn["imu"]["tilt_bias_rad"]}
        data["torso"]["com_offset_m"] = drawn["torso"]["com_offset_m"]
        plant = plant_from_dict(data, config, model.model)
    model.joints = unknown_joints(config, model.backend().rm)
    poses = safe_poses(model)
    print("poses:", ", ".join(p.name for p in poses))
    idx = np.array([config.joints.index(j) for j in model.joints])
    result = fit(model, poses, robot_readings(config, plant, poses, idx))
    print(f"residual: gravity {1000 * result.residual['gravity_rad']:.2f} mrad, "
          f"torque {1000 * result.residual['torque_Nm']:.1f} mN*m")
    truth = {**plant.zero_offset_rad, "imu tilt roll": plant.tilt_bias_rad[0],
             "imu tilt pitch": plant.tilt_bias_rad[1]}
    for name, kind, v, sd in zip(result.names, result.kinds, result.estimate, result.sigma, strict=True):
        if kind in ("joint", "tilt"):
            t = truth.get(name, 0.0)
            print(f"  {name:18s} found {math.degrees(v):+6.2f} deg, hidden {math.degrees(t):+6.2f}, "
                  f"error {math.degrees(v - t):+5.2f} (sd {math.degrees(sd):.2f})")


if __name__ == "__main__":
    main()
