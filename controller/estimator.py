"""State estimation from what a real robot has: joint encoders and one IMU.

The estimator runs forward kinematics of the robot model (mujoco as a
kinematics library, on its own ``MjData``) from the encoder angles and the IMU
orientation. It assumes the feet do not slip:

* Position: the floating base is rotated by the IMU orientation, lowered so the
  lowest sole corner is on the ground (z = 0), and shifted so the centre of the
  soles sits at the anchor the feet had at reset (the origin: the simulation
  places the feet there, on a real robot it defines the frame).
* Velocity: the contact points of the feet have zero velocity, which fixes the
  base's linear velocity; the gyro gives the base's angular velocity and the
  encoders the joint velocities. The CoM velocity is then the CoM Jacobian times
  that velocity, lightly low-pass filtered. No finite differences of position,
  so no lag from them.

It never reads simulator ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np

from controller import kernels
from controller.config import RobotConfig
from controller.kernels import as_f64, as_slice
from controller.mjcalls import MjCalls
from controller.model import GRAVITY, RobotModel, convex_hull_xy
from controller.types import Observation

CONTACT_TOLERANCE_M = 0.003
"""Sole corners within this height of the lowest one count as touching the ground."""


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """Smoothing factor of a first-order low-pass filter sampled every ``dt`` [s]."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + tau)


def quat_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (wxyz), shape (3, 3)."""
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat_wxyz, dtype=float))
    return out.reshape(3, 3)


@dataclass(frozen=True)
class Estimate:
    """The estimator's output for one tick (world frame, SI units).

    Attributes:
        time: [s].
        com: CoM [m], (3,).
        com_vel: CoM velocity [m/s], (3,), filtered.
        cp: Capture point xi = c + c_dot / omega [m], (2,).
        cp_rate: Filtered d(xi)/dt [m/s], (2,).
        cmp: LIPM estimate of the CMP, xi - xi_dot / omega [m], (2,).
        omega: LIPM natural frequency sqrt(g / z_c) [1/s].
        contact_points: Sole corners touching the ground [m], (k, 2).
        feet_center: Centre of all sole corners [m], (2,).
        feet_in_contact: Per foot, whether it stands: a corner touches the ground and the
            stepper has not lifted it, (n_feet,).
        feet_touching: Per foot, whether any corner touches the ground, (n_feet,).
        tilt: Angle between the floating base's z axis and the vertical [rad].
        base_rotation: Orientation of the floating base (pelvis) in the world, (3, 3).
        base_position: Position of the floating base's origin in the world [m], (3,).
    """

    time: float
    com: np.ndarray
    com_vel: np.ndarray
    cp: np.ndarray
    cp_rate: np.ndarray
    cmp: np.ndarray
    omega: float
    contact_points: np.ndarray
    feet_center: np.ndarray
    feet_in_contact: np.ndarray
    feet_touching: np.ndarray
    tilt: float
    base_rotation: np.ndarray
    base_position: np.ndarray

    @cached_property
    def support_polygon(self) -> np.ndarray:
        """CCW convex hull of the contact points [m], (k, 2) (computed when first asked)."""
        return convex_hull_xy(self.contact_points)


class Estimator:
    """CoM, CP, CMP and support polygon from encoders and the IMU.

    Args:
        config: The robot configuration.
        robot_model: A bound model; built from ``config`` when omitted.
    """

    def __init__(self, config: RobotConfig, robot_model: RobotModel | None = None) -> None:
        self.config = config
        self.rm = robot_model if robot_model is not None else RobotModel(config)
        m = self.rm.model
        self._data = mujoco.MjData(m)
        standing = self.rm.standing_pose()
        self.com_height = standing.com_height
        """Nominal CoM height z_c [m]; the LIPM's omega uses it."""
        self.omega = math.sqrt(GRAVITY / self.com_height)
        self.dt = config.control_period_s
        self._alpha_vel = lowpass_alpha(config.com_vel_filter_hz, self.dt)
        self._alpha_rate = lowpass_alpha(config.cp_rate_filter_hz, self.dt)
        self._qpos = standing.qpos.copy()
        a = self.rm.root_qpos_adr
        self._qpos[a:a + 3] = 0.0
        self._qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
        self._data.qpos[:] = self._qpos
        self._qpos_view = self._data.qpos  # a view of the MjData buffer, made once
        self._calls = MjCalls(m, self._data)
        # Joint addresses as slices where they are contiguous (a slice copy is cheaper).
        self._qpos_index = as_slice(self.rm.qpos_adr)
        self._n_feet = len(self.rm.foot_body_ids)
        # Per foot, which of the flattened (n_soles * 8) corners are its own.
        corner_foot = np.repeat(self.rm.sole_foot, 8)
        self._foot_corner_mask = [corner_foot == f for f in range(self._n_feet)]
        # moves[k, b]: configured joint k lies between the floating base and body b.
        moves = np.zeros((self.rm.n_joints, m.nbody), dtype=np.bool_)
        joint_index = {int(j): k for k, j in enumerate(self.rm.joint_ids)}
        for b in range(m.nbody):
            a_b = b
            while a_b > 0:
                for j in range(m.body_jntadr[a_b], m.body_jntadr[a_b] + m.body_jntnum[a_b]):
                    if j in joint_index:
                        moves[joint_index[j], b] = True
                a_b = int(m.body_parentid[a_b])
        bodies = self.rm.robot_bodies.astype(np.int64)
        d = self._data
        # What kernels.estimate reads, in its order: views of the MjData buffers (valid for the
        # life of the data), then the model's constants.
        self._kin_views = (
            d.site_xmat[self.rm.imu_site], d.geom_xpos, d.geom_xmat, d.xipos, d.xaxis, d.xanchor,
            d.xanchor[self.rm.root_joint], self.rm.joint_ids.astype(np.int64), moves, bodies,
            m.body_mass[bodies] / m.body_mass[bodies].sum(), self.rm.sole_geom_ids.astype(np.int64),
            np.ascontiguousarray(self.rm.sole_corners_local), corner_foot.astype(np.int64),
            self.rm.foot_body_ids.astype(np.int64), int(self.rm.imu_site), int(m.site_bodyid[self.rm.imu_site]),
            CONTACT_TOLERANCE_M,
        )
        # Where each foot's sole centre is in the world frame (xy). Feet on the ground
        # hold the frame; a foot in the air follows the kinematics and is re-anchored
        # where it lands, so the frame survives a step.
        corners = self.rm.sole_corners_world_flat(self._standing_data())
        self._foot_anchor0 = np.array([corners[mask, :2].mean(axis=0) for mask in self._foot_corner_mask])
        self.reset()

    def _standing_data(self) -> mujoco.MjData:
        d = mujoco.MjData(self.rm.model)
        d.qpos[:] = self.rm.standing_pose().qpos
        mujoco.mj_kinematics(self.rm.model, d)
        return d

    def body_poses(self) -> np.ndarray:
        """World poses of the robot's bodies as estimated at the last update, (n_bodies, 7):
        position and wxyz (for drawing a real robot the way the estimator sees it)."""
        d, bodies = self._data, self.rm.robot_bodies
        r = getattr(self, "_last_rotation", np.eye(3))
        shift = getattr(self, "_last_shift", np.zeros(3))
        pos = d.xpos[bodies] @ r.T + shift
        q_r = np.empty(4)
        mujoco.mju_mat2Quat(q_r, r.reshape(-1))
        w1, x1, y1, z1 = q_r
        w2, x2, y2, z2 = d.xquat[bodies].T
        quat = np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)
        return np.concatenate([pos, quat], axis=1)

    def reset(self) -> None:
        """Forget filter state (call when the robot is reset)."""
        # [has velocity, CoM velocity (3), has previous CP, previous CP (2), CP rate (2)]
        self._filter = np.zeros(9)
        self._foot_anchor = self._foot_anchor0.copy()
        self.swing_foot: int | None = None
        """A foot the stepper has lifted (index into the feet), or None."""
        self._holding = np.ones(self._n_feet, dtype=np.bool_)  # the feet that hold the frame
        self._last_swing = -1

    @property
    def foot_anchors(self) -> np.ndarray:
        """World xy of each foot's sole centre [m], (n_feet, 2): where the feet stand (or,
        for a foot in the air, where it is)."""
        return self._foot_anchor.copy()

    def update(self, obs: Observation) -> Estimate:
        """One estimate from one observation."""
        # The base sits at the origin, unrotated (set once in __init__); only joints change.
        self._qpos_view[self._qpos_index] = obs.q
        self._calls.kinematics()
        swing = -1 if self.swing_foot is None else int(self.swing_foot)
        if swing != self._last_swing:
            if swing >= 0:  # a foot named to swing holds the frame no more (the others keep it)
                self._holding[swing] = False
            self._last_swing = swing
        r, shift, com, com_vel_raw, corners, touching, feet_in_contact, feet_touching = kernels.estimate(
            *self._kin_views, as_f64(obs.imu_quat), as_f64(obs.gyro), as_f64(obs.qd), swing, self._foot_anchor, self._holding)
        com_vel, cp, cp_rate, cmp = kernels.filter_cp(com, com_vel_raw, self._filter, self._alpha_vel,
                                                      self._alpha_rate, self.omega, self.dt)
        self._last_rotation, self._last_shift = r, shift
        return Estimate(
            time=obs.time,
            com=com,
            com_vel=com_vel,
            cp=cp,
            cp_rate=cp_rate,
            cmp=cmp,
            omega=self.omega,
            contact_points=corners[touching, :2],
            feet_center=self._foot_anchor.sum(axis=0) / self._n_feet,
            feet_in_contact=feet_in_contact,
            feet_touching=feet_touching,
            tilt=math.acos(max(-1.0, min(1.0, float(r[2, 2])))),
            base_rotation=r,
            base_position=shift,
        )
