"""The MuJoCo simulation backend.

Physics steps at the configuration's ``physics_dt_s`` (1-2 ms); one
:meth:`MuJoCoBackend.step` is one control period (10 ms by default, checked to
be a whole multiple). Pushes follow docs/control.md: a horizontal force on a body at
a point for a duration, or the paper's swinging ball. Optional realism, each
off by default: encoder quantisation, IMU noise and bias, command latency of
up to three ticks, servo deadband. Optionally a plant (:mod:`backends.plant`): the servos'
stiffness, damping, friction and torque limits and the torso's mass and centre of mass written
into the model, and between the controller and the model the plant's gears (zero offsets,
mounting, deadband, backlash), its IMU board (mounting tilt, latency, gyro bias) and its
command latency (:mod:`backends.plant_effects`, the virtual Dynamixel robot's own).

The physics loop calls ``mj_step2`` then ``mj_step1``, so at the end of every
control period positions, velocities, contacts and sensors describe the same
instant at the cost of exactly one ``mj_step`` per physics step.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np

from backends import mujoco_kernels
from backends.base import Backend, BackendError, BallPush, GroundTruth, PushRequest, SimulationExtras
from backends.plant import Plant, apply_to_model
from backends.plant_effects import Gears, ImuBoard, in_the_loop
from backends.realism import VELOCITY_UNIT, Realism, noise_draws
from backends.scene import add_floor_if_missing, add_push_ball
from controller.config import RobotConfig
from controller.errors import ConfigError, RequestError
from controller.kernels import as_f64, as_slice
from controller.mjcalls import MjCalls
from controller.model import RobotModel
from controller.types import Command, Observation

__all__ = ["MuJoCoBackend", "Realism", "build_model"]  # Realism lives in backends.realism

IMU_SENSORS = ("pushlab_imu_quat", "pushlab_imu_gyro", "pushlab_imu_accel")
FLOOR_SENSOR = "pushlab_floor_contacts"
"""Contacts between the world's geoms and the whole robot (count only)."""
FOOT_SENSOR = "pushlab_grf_{}"
"""Per foot body: its floor contacts' count, net force and torque (world frame) and the point
the torque is about."""
_CONTACT_FOUND, _CONTACT_FORCE, _CONTACT_TORQUE, _CONTACT_POS = 1, 2, 4, 16  # the contact sensor's data
_REDUCE_NONE, _REDUCE_NETFORCE = 0, 3


_PAIR_KIND = np.zeros(16, dtype=np.intp)
for _a, _b in ((1, 2), (2, 1)):
    _PAIR_KIND[_a * 4 + _b] = 1
for _a, _b in ((1, 3), (3, 1)):
    _PAIR_KIND[_a * 4 + _b] = 2


_COMPILED: dict[tuple, mujoco.MjModel] = {}
_PLANTED: dict[tuple, mujoco.MjModel] = {}


def build_model(config: RobotConfig, ball: BallPush | None = None, *, shared: bool = False,
                plant: Plant | None = None) -> mujoco.MjModel:
    """Compile the robot's model with pushlab's IMU sensors (and a push ball), with ``plant``'s
    values written into it (:func:`backends.plant.apply_to_model`) when one is given.

    Without a ball, a model compiled before from the same file (unchanged on disk) with the
    same IMU site, feet and time step: push tests build one simulation each, and compiling
    took a tenth of a short test's time. A copy of it, unless ``shared`` (for a caller that
    never writes to the model: copying the G1's, meshes and all, took a third of its push test)."""
    if ball is not None:
        model = _compile_model(config, ball)
        if plant is not None:
            apply_to_model(plant, config, model)
        return model
    path = Path(config.model_path)
    try:
        stat = path.stat()
    except OSError as exc:
        raise ConfigError(f"cannot load model {config.model_path}: {exc}") from exc
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size, config.imu_site, tuple(config.foot_bodies),
           config.physics_dt_s)
    model = _COMPILED.get(key)
    if model is None:
        model = _COMPILED[key] = _compile_model(config, ball)
    if plant is not None:
        # One planted model per plant, kept as the plain one is (the push tests of a tuning
        # study all run on the same identified plant).
        pkey = (*key, json.dumps(plant.to_dict(), sort_keys=True))
        planted = _PLANTED.get(pkey)
        if planted is None:
            planted = _PLANTED[pkey] = copy.copy(model)
            apply_to_model(plant, config, planted)
        model = planted
    return model if shared else copy.copy(model)


def _compile_model(config: RobotConfig, ball: BallPush | None) -> mujoco.MjModel:
    try:
        spec = mujoco.MjSpec.from_file(str(config.model_path))
    except Exception as exc:
        raise ConfigError(f"cannot load model {config.model_path}: {exc}") from exc
    site = config.imu_site
    site_obj = mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(name=IMU_SENSORS[0], type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, objtype=site_obj, objname=site)
    spec.add_sensor(name=IMU_SENSORS[1], type=mujoco.mjtSensor.mjSENS_GYRO, objtype=site_obj, objname=site)
    spec.add_sensor(name=IMU_SENSORS[2], type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, objtype=site_obj,
                    objname=site)
    # The floor's push on each foot and whether anything else touches it, as MuJoCo's contact
    # sensors (the compiled push test reads them; the backend decodes the contacts itself).
    body = mujoco.mjtObj.mjOBJ_BODY
    for foot in config.foot_bodies:
        spec.add_sensor(name=FOOT_SENSOR.format(foot), type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=body,
                        objname="world", reftype=body, refname=foot,
                        intprm=[_CONTACT_FOUND | _CONTACT_FORCE | _CONTACT_TORQUE | _CONTACT_POS,
                                _REDUCE_NETFORCE, 1])
    root = _root_body_name(spec)
    spec.add_sensor(name=FLOOR_SENSOR, type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=body, objname="world",
                    reftype=mujoco.mjtObj.mjOBJ_XBODY, refname=root,
                    # the force makes it an acceleration-stage sensor: counted with the forces,
                    # after mj_step2, like the foot sensors (found alone is counted in mj_step1)
                    intprm=[_CONTACT_FOUND | _CONTACT_FORCE, _REDUCE_NONE, 1])
    spec.option.timestep = config.physics_dt_s
    add_floor_if_missing(spec, config.model_path.name)
    if ball is not None:
        add_push_ball(spec, config, ball)
    try:
        return spec.compile()
    except Exception as exc:
        raise ConfigError(f"cannot compile model {config.model_path}: {exc}") from exc


def _root_body_name(spec: mujoco.MjSpec) -> str:
    """The body with the robot's free joint (the floating base)."""
    for b in spec.bodies:
        if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in b.joints):
            return b.name
    raise ConfigError("the model has no free joint (a floating base is needed)")


class MuJoCoBackend(Backend, SimulationExtras):
    """A robot simulated in MuJoCo.

    Args:
        config: The robot configuration.
        realism: Imperfections to simulate (none by default).
        ball: Build the model with the paper's swinging ball (released by :meth:`release_ball`).
        shared_model: Use the process's compiled model itself, not a copy: for a caller that
            never writes to ``self.model`` (the push test; the virtual robot changes its gains).
        plant: The robot as identified (``pushlab identify -o plant.toml``) or drawn: its servo
            and torso values replace the model's, and its gears, IMU board and command latency
            stand between the commands and the model, and the model and the observations
            (replacing ``realism``'s latency, deadband and gyro bias: realism keeps its encoder and noise).
    """

    def __init__(self, config: RobotConfig, *, realism: Realism | None = None,
                 ball: BallPush | None = None, keep_lock: bool = True, shared_model: bool = False,
                 plant: Plant | None = None) -> None:
        self.config = config
        realism = realism or Realism()
        if in_the_loop(plant):  # the plant's own latency, deadband and gyro bias replace realism's
            realism = dataclasses.replace(realism, latency_ticks=0, deadband=0.0, gyro_bias=0.0)
        self.realism = realism
        self.ball = ball
        self.plant = plant
        self.model = build_model(config, ball, shared=shared_model, plant=plant)
        self.data = mujoco.MjData(self.model)
        self.rm = RobotModel(config, self.model)
        self.joint_names = config.joints
        self.control_period_s = config.control_period_s
        self.n_substeps = round(config.control_period_s / self.model.opt.timestep)
        m = self.model
        sensor = {n: m.sensor(n) for n in IMU_SENSORS}
        self._s_quat = slice(int(sensor[IMU_SENSORS[0]].adr[0]), int(sensor[IMU_SENSORS[0]].adr[0]) + 4)
        self._s_gyro = slice(int(sensor[IMU_SENSORS[1]].adr[0]), int(sensor[IMU_SENSORS[1]].adr[0]) + 3)
        self._s_acc = slice(int(sensor[IMU_SENSORS[2]].adr[0]), int(sensor[IMU_SENSORS[2]].adr[0]) + 3)
        self._floor_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] == 0])
        robot = set(self.rm.robot_bodies.tolist())
        feet = set(self.rm.foot_body_ids.tolist())
        self._geom_is_robot = np.array([m.geom_bodyid[g] in robot for g in range(m.ngeom)])
        self._geom_is_foot = np.array([m.geom_bodyid[g] in feet for g in range(m.ngeom)])
        self._geom_is_floor = np.zeros(m.ngeom, dtype=bool)
        self._geom_is_floor[self._floor_geoms] = True
        self._ctrl_lo = np.where(m.actuator_ctrllimited[self.rm.actuator_ids].astype(bool),
                                 m.actuator_ctrlrange[self.rm.actuator_ids, 0], -np.inf)
        self._ctrl_hi = np.where(m.actuator_ctrllimited[self.rm.actuator_ids].astype(bool),
                                 m.actuator_ctrlrange[self.rm.actuator_ids, 1], np.inf)
        if ball is not None:
            hinge = m.joint("push_ball_hinge")
            self._ball_qpos = int(hinge.qposadr[0])
            self._ball_dof = int(hinge.dofadr[0])
            self._ball_geom = m.geom("push_ball").id
        self._bad_warnings = np.array([int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS,
                                                        mujoco.mjtWarning.mjWARN_BADQVEL,
                                                        mujoco.mjtWarning.mjWARN_BADQACC)])
        # Per geom: 1 floor, 2 robot foot, 3 robot elsewhere, 0 anything else; a contact's
        # kind is _PAIR_KIND[class(g1) * 4 + class(g2)]: 1 floor-foot, 2 floor-body.
        self._geom_class = np.zeros(m.ngeom, dtype=np.intp)
        self._geom_class[self._geom_is_robot] = 3
        self._geom_class[self._geom_is_foot] = 2
        self._geom_class[self._geom_is_floor] = 1
        self._pyramidal = m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
        # Views of the MjData buffers the tick touches, made once (they live as long as the data).
        d = self.data
        # The control loop keeps the interpreter lock through MuJoCo's calls (controller.mjcalls);
        # a simulation whose process must answer from another thread meanwhile lets it go.
        self._calls = MjCalls(m, d, keep_lock=keep_lock)
        self._ctrl_view, self._qvel_view, self._warning_view = d.ctrl, d.qvel, d.warning.number
        self._qpos_view, self._sensor_view = d.qpos, d.sensordata
        self._act_index = as_slice(self.rm.actuator_ids)
        self._truth_views = (d.subtree_com, d.subtree_linvel, d.xmat, d.xpos, int(self.rm.root_body),
                             self.rm.foot_body_ids.astype(np.int64))
        self._q_index = as_slice(self.rm.qpos_adr)
        self._qd_index = as_slice(self.rm.dof_adr)
        self._omega = math.sqrt(9.81 / self.rm.standing_pose().com_height)
        self._bad_warning_count = 0
        self._closed = False
        gears = Gears.of(plant, config, config.joints) if plant is not None else None
        self._gears = gears if gears is not None and not gears.idle else None
        board = ImuBoard.of(plant, config.control_period_s) if plant is not None else None
        self._board = board if board is not None and not board.idle else None
        latency = round(plant.command_latency_s / m.opt.timestep) if plant is not None else 0
        self._latency_split = divmod(latency, self.n_substeps) if latency else None  # (ticks, substeps)
        self.reset()

    # -- Backend ------------------------------------------------------------------------------

    def reset(self) -> Observation:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._bad_warning_count = 0
        stand = self.rm.standing_pose()
        d.qpos[:] = stand.qpos
        d.ctrl[self.rm.actuator_ids] = self.rm.q_nominal
        if self._gears is not None:
            self._gears.reset()
            d.ctrl[self.rm.actuator_ids] = self._through_gears(self.rm.q_nominal)
        if self._board is not None:
            self._board.reset()
        self._sent: collections.deque[np.ndarray] = collections.deque(
            maxlen=self._latency_split[0] + 2 if self._latency_split else 1)  # the commands still on their way
        self._ctrl_start = d.ctrl[self.rm.actuator_ids].copy()
        self._rng = np.random.default_rng(self.realism.seed)
        self._gyro_bias = self._rng.normal(0.0, self.realism.gyro_bias, 3) if self.realism.gyro_bias else np.zeros(3)
        self._pending: collections.deque[np.ndarray] = collections.deque()
        self._stopped_at: np.ndarray | None = None
        self._applied = self.rm.q_nominal.copy()
        self._push_steps_left = 0
        self._wrench_on = False
        self._push_force = np.zeros(3)
        self._push_point_local = np.zeros(3)
        self._ball_state = "held" if self.ball is not None else "none"
        self._ball_touched = False
        self._ball_speed_in = 0.0
        self.ball_impulse: float | None = None
        """Momentum the ball gave the robot [N*s], known once it has been caught."""
        if self.ball is not None:
            d.qpos[self._ball_qpos] = math.radians(self.ball.angle_deg)
        mujoco.mj_forward(m, d)  # everything mj_step1 computes, and the accelerometer too
        self._grf = np.zeros(3)
        self._cop = np.full(2, np.nan)
        self._contact_xy = np.zeros((0, 2))
        self._body_on_floor = False
        self._foot_xy0 = d.xpos[self.rm.foot_body_ids, :2].copy()
        self._standing_com_z = float(stand.com[2])
        return self._observe()

    def step(self, command: Command) -> Observation:
        if self._closed:
            raise BackendError("the simulation is closed")
        q = as_f64(command.q_target)
        if q.shape != (self.rm.n_joints,):
            raise BackendError(f"command must be {self.rm.n_joints} finite joint targets")
        if self._stopped_at is not None:
            q = self._stopped_at  # stopped: hold, whatever is commanded
        finite, q = mujoco_kernels.command(q, self._ctrl_lo, self._ctrl_hi)  # last line; the controller limits first
        if not finite:
            raise BackendError(f"command must be {self.rm.n_joints} finite joint targets")
        if self.realism.latency_ticks:
            self._pending.append(q)
            q = self._pending.popleft() if len(self._pending) > self.realism.latency_ticks else self._applied
        if self.realism.deadband:
            q = np.where(np.abs(q - self._applied) < self.realism.deadband, self._applied, q)
        self._applied = q
        if self._gears is not None and self._stopped_at is None:
            q = self._through_gears(q)
        # A plant's command latency: the first `split` substeps still act on the command before.
        before, split = q, 0
        if self._latency_split is not None and self._stopped_at is None:
            ticks, split = self._latency_split
            sent = self._sent
            sent.append(q)
            q = sent[-1 - ticks] if len(sent) > ticks else self._ctrl_start
            before = sent[-2 - ticks] if len(sent) > ticks + 1 else self._ctrl_start
        d = self.data
        n = self.n_substeps
        self._ctrl_view[self._act_index] = before if split else q
        if self._push_steps_left > 0 or self._wrench_on or self._ball_state != "none":
            # A push or the ball needs its wrench or its catch updated between substeps.
            for k in range(n):
                if split and k == split:
                    self._ctrl_view[self._act_index] = q
                if self._push_steps_left > 0 or self._wrench_on:
                    self._apply_push()
                if self._ball_state != "none":
                    self._hold_or_catch_ball()
                self._calls.step2()
                if k == n - 1:
                    self._measure_contacts()
                self._calls.step1()
        else:
            # The same sequence in fewer calls: step2, (step1 + step2) = mj_step n - 1 times,
            # the contacts of the last substep, then step1 so the sensors see the final state.
            calls = self._calls
            calls.step2()
            if split:
                if split > 1:
                    calls.step(split - 1)
                self._ctrl_view[self._act_index] = q
                calls.step(n - split)
            else:
                calls.step(n - 1)
            self._measure_contacts()
            calls.step1()
        # MuJoCo resets the data itself on a bad qpos/qvel/qacc and counts a warning: catch both.
        warnings, largest = mujoco_kernels.health(self._qvel_view, self._warning_view, self._bad_warnings)
        if warnings != self._bad_warning_count or not largest <= 1e4:  # NaN fails the <=
            self._bad_warning_count = warnings
            raise BackendError(f"the simulation became unstable at t = {d.time:.3f} s")
        return self._observe()

    def _through_gears(self, goals: np.ndarray) -> np.ndarray:
        """Goals (what the encoders are to read) -> the joints' targets, within the actuators' range."""
        assert self._gears is not None
        return np.clip(self._gears.target(goals), self._ctrl_lo, self._ctrl_hi)

    def stop(self) -> None:
        """Hold the current position (the simulated servos stay on) until :meth:`resume`."""
        self._stopped_at = self.data.qpos[self.rm.qpos_adr].copy()
        self.data.ctrl[self.rm.actuator_ids] = self._stopped_at

    def resume(self) -> None:
        self._stopped_at = None

    def close(self) -> None:
        self._closed = True

    # -- SimulationExtras ---------------------------------------------------------------------

    def push(self, request: PushRequest) -> None:
        self._push_force = np.asarray(request.direction * request.force_n, dtype=float)
        self._push_steps_left = max(1, round(request.duration / self.model.opt.timestep))
        body = self.rm.push_body if request.body is None else self._body_id(request.body)
        self._push_body = body
        if request.point is not None:
            self._push_point_local = np.asarray(request.point, dtype=float)
        elif request.body is None and self.rm.push_site is not None:
            self._push_point_local = self.model.site_pos[self.rm.push_site].copy()
        elif request.body is None and self.config.push_point is not None:
            self._push_point_local = np.array(self.config.push_point)
        else:
            self._push_point_local = np.zeros(3)

    def release_ball(self) -> None:
        """Let the swinging ball go (the model must have been built with ``ball``)."""
        if self.ball is None:
            raise BackendError("this simulation has no push ball; build it with ball=BallPush(...)")
        self._ball_state = "swinging"

    def ground_truth(self) -> GroundTruth:
        d = self.data
        self._calls.subtree_vel()
        v = self._truth_views
        com, com_vel, cp, cmp, tilt, disp = mujoco_kernels.truth(*v, self._foot_xy0, self._grf, self._omega)
        return GroundTruth(
            time=d.time, com=com, com_vel=com_vel, cp=cp, cop=self._cop, cmp=cmp,
            grf=self._grf, contact_points=self._contact_xy, fallen=self._fallen(tilt, com), tilt=tilt,
            push_force=self._push_force.copy() if self._push_steps_left > 0 else np.zeros(3),
            feet_displacement=disp,
        )

    # -- internals ----------------------------------------------------------------------------

    def _body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0 or i not in set(self.rm.robot_bodies.tolist()):
            raise RequestError(f"no robot body named {name!r}")
        return i

    def _apply_push(self) -> None:
        d = self.data
        state = np.array([float(self._push_steps_left), 1.0 if self._wrench_on else 0.0])
        mujoco_kernels.apply_push(self._push_force, self._push_point_local, int(self._push_body), state,
                                  d.xfrc_applied, d.xpos, d.xmat, d.xipos)
        self._push_steps_left, self._wrench_on = int(state[0]), bool(state[1])

    def _hold_or_catch_ball(self) -> None:
        ball = self.ball
        if self._ball_state == "none" or ball is None:
            return
        d = self.data
        if self._ball_state == "swinging":
            touching = bool((d.contact.geom[: d.ncon] == self._ball_geom).any())
            if touching and not self._ball_touched:
                self._ball_speed_in = float(d.qvel[self._ball_dof])
            self._ball_touched |= touching
            # Caught once it has hit and swings back (as the experimenter does).
            if self._ball_touched and not touching and d.qvel[self._ball_dof] > 0:
                self._ball_state = "caught"
                self.ball_impulse = ball.mass * ball.length * (
                    float(d.qvel[self._ball_dof]) - self._ball_speed_in)
        if self._ball_state in ("held", "caught"):
            d.qpos[self._ball_qpos] = math.radians(ball.angle_deg)
            d.qvel[self._ball_dof] = 0.0

    def _measure_contacts(self) -> None:
        """Ground reaction force, CoP and contact points from floor contacts (after mj_step2),
        and whether anything but a foot touches the floor."""
        m, d = self.model, self.data
        n = d.ncon
        if n == 0:
            self._grf = np.zeros(3)
            self._cop = np.full(2, np.nan)
            self._contact_xy = np.zeros((0, 2))
            self._body_on_floor = False
            return
        c = d.contact
        geom = c.geom
        decoded = False
        if self._pyramidal:
            decoded, grf, cop, xy, on_floor = mujoco_kernels.floor_contacts(
                geom, c.efc_address, c.dim, c.frame, c.pos, c.friction, d.efc_force, self._geom_class, _PAIR_KIND)
        if not decoded:  # elliptic cones (or a contact outside the constraint set): MuJoCo decodes
            cls = self._geom_class[geom]
            kind = _PAIR_KIND[cls[:, 0] * 4 + cls[:, 1]]
            on_floor = bool((kind == 2).any())
            sel = np.flatnonzero(kind == 1)
            local = np.zeros((len(sel), 6))
            for k, i in enumerate(sel.tolist()):
                mujoco.mj_contactForce(m, d, i, local[k])
            forces = np.matmul(local[:, None, :3], c.frame[sel].reshape(-1, 3, 3)).reshape(-1, 3)
            forces *= np.where(forces[:, 2:3] < 0, -1.0, 1.0)  # the floor pushes the robot up
            pos = c.pos[sel]
            grf = forces.sum(axis=0)
            cop = (forces[:, 2] @ pos[:, :2]) / grf[2] if grf[2] > 1e-6 else np.full(2, np.nan)
            xy = pos[:, :2].copy()
        self._grf, self._cop, self._contact_xy, self._body_on_floor = grf, cop, xy, bool(on_floor)

    def _fallen(self, tilt: float, com: np.ndarray) -> bool:
        return tilt > self.config.fall_tilt_rad or com[2] < 0.5 * self._standing_com_z or self._body_on_floor

    def _observe(self) -> Observation:
        d, r = self.data, self.realism
        sensors = self._sensor_view
        q = self._qpos_view[self._q_index].copy()
        qd = self._qvel_view[self._qd_index].copy()
        quat = sensors[self._s_quat].copy()
        gyro = sensors[self._s_gyro].copy()
        acc = sensors[self._s_acc].copy()
        if self._gears is not None:
            q, qd = self._gears.reading(q), self._gears.rate(qd)
        if self._board is not None:
            gyro, acc, quat = self._board.sense(gyro, acc, quat)
        if r.encoder_ticks:
            res = 2.0 * math.pi / r.encoder_ticks
            q = np.round(q / res) * res
            qd = np.round(qd / VELOCITY_UNIT) * VELOCITY_UNIT
        if r.gyro_noise or r.gyro_bias or r.accel_noise or r.tilt_noise:
            gyro_noises, acc_noises, turns = noise_draws(self._rng, r)
            gyro_noise, acc_noise, turn = gyro_noises[0], acc_noises[0], turns[0]
            if r.gyro_noise or r.gyro_bias:
                gyro = gyro + self._gyro_bias + gyro_noise
            if r.accel_noise:
                acc = acc + acc_noise
            if r.tilt_noise:
                out = np.empty(4)
                mujoco.mju_mulQuat(out, quat, turn)
                quat = out
        return Observation(time=float(d.time), q=q, qd=qd, imu_quat=quat, gyro=gyro, accel=acc)


def warm_up(config: RobotConfig) -> None:
    """Load the compiled kernels of a simulated tick into this process now, on a throwaway
    simulation: numba loads each from its cache at its first call, 6-11 ms apiece, and in a live
    loop the first tick (25 ms: the command, the contacts, the health check), its first publish
    (10 ms: the ground truth) and the first push (the push kernel) paid for them."""
    sim = MuJoCoBackend(config)
    try:
        obs = sim.reset()
        sim.push(PushRequest(impulse=1e-3, duration=2.0 * sim.model.opt.timestep))
        sim.step(Command(obs.q))
        sim.ground_truth()
    finally:
        sim.close()
