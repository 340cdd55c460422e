"""What the stepping parts measure once, on the robot standing: soles, legs, reach."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from controller.estimator import Estimate
from controller.model import RobotModel, convex_hull_xy
from controller.stepping.ik import LegIK

REACH_SHARE = 0.97
"""Of the leg's full stretch, for swing goals and the landed pelvis (the knee still bent a little)."""


class StanceGeometry:
    """The robot's legs and soles in the nominal pose, and the questions asked of them.

    Every position is world frame with the standing feet centred on the origin [m]; per foot
    in the configuration's ``feet.bodies`` order.
    """

    def __init__(self, rm: RobotModel, ik: LegIK) -> None:
        self.ik = ik
        stand = rm.standing_pose()
        m = rm.model
        d = mujoco.MjData(m)
        d.qpos[:] = stand.qpos
        mujoco.mj_kinematics(m, d)
        corners = rm.sole_corners_world_flat(d)
        corner_foot = np.repeat(rm.sole_foot, 8)
        self.sole_center0 = np.array([corners[corner_foot == f, :2].mean(axis=0) for f in range(2)])
        # Per foot: sole corner xy relative to its sole centre (flat, unrotated), and the foot
        # body's pose relative to the sole centre on the ground.
        self.foot_outline = [convex_hull_xy(corners[corner_foot == f, :2]) - self.sole_center0[f]
                             for f in range(2)]
        self.pelvis0 = d.xpos[rm.root_body].copy()
        self.body_offset = [d.xpos[b] - np.array([*self.sole_center0[f], 0.0]) for f, b in enumerate(ik.foot_body)]
        body_rot = [d.xmat[b].reshape(3, 3).copy() for b in ik.foot_body]
        self.flat_from_body = [r.T for r in body_rot]
        """Per foot: the rotation from its body frame to its sole's (flat when standing)."""
        self.stance_width = float(abs(self.sole_center0[0, 1] - self.sole_center0[1, 1]))
        self.left_is_positive_y = bool(self.sole_center0[0, 1] > self.sole_center0[1, 1])
        # Per leg: hip pitch (3rd joint) to knee (4th) to ankle pitch (5th) at full stretch.
        lengths = []
        self.hip_in_pelvis, self.ankle_from_foot = [], []
        for f, idx in enumerate(ik.joint_index):
            anchors = d.xanchor[rm.joint_ids[idx]]
            hip, knee, ankle = anchors[2], anchors[3], anchors[4]
            lengths.append(float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)))
            self.hip_in_pelvis.append(hip - self.pelvis0)
            self.ankle_from_foot.append(ankle - d.xpos[ik.foot_body[f]])
        self.leg_reach = min(lengths)
        self.reach = REACH_SHARE * self.leg_reach
        self.com_from_pelvis = stand.com[:2] - self.pelvis0[:2]
        """Where the CoM stands relative to the pelvis, horizontally, in the nominal pose."""
        self.stand_height = [float(self.pelvis0[2] - d.xpos[b][2]) for b in ik.foot_body]
        """How high the pelvis stands above each foot body, upright at the nominal pose."""

    def support_polygon(self, anchors: np.ndarray) -> np.ndarray:
        """The double-support polygon with both feet flat at these sole centres (2, 2), (k, 2)."""
        return convex_hull_xy(np.vstack([self.foot_outline[f] + anchors[f] for f in range(2)]))

    def foot_now(self, foot: int, est: Estimate, q_measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where a foot body is (the estimate's frame) (3,) and how it is turned (3, 3), from the encoders."""
        rel, r = self.ik.foot_pose(foot, q_measured[self.ik.joint_index[foot]])
        return est.base_rotation @ rel + est.base_position, est.base_rotation @ r

    def is_flat(self, foot: int, rotation: np.ndarray, tolerance_rad: float) -> bool:
        """Whether a foot body turned so has its sole within ``tolerance_rad`` of flat."""
        return float((rotation @ self.flat_from_body[foot])[2, 2]) > math.cos(tolerance_rad)

    def within_reach(self, foot: int, goal: np.ndarray, pelvis: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """A foot body goal (world) moved along the floor toward under the hip until the leg
        reaches it with the knee still bent a little: a pelvis carried on by the push leaves a
        foot that has not yet travelled behind, out of reach, where the IK has no answer and a
        best effort throws the leg about."""
        hip = pelvis + rot @ self.hip_in_pelvis[foot]
        ankle = goal + self.ankle_from_foot[foot]
        reach = self.reach
        dz = float(hip[2] - ankle[2])
        if abs(dz) >= reach:
            return goal
        across = ankle[:2] - hip[:2]
        n = float(np.linalg.norm(across))
        most = math.sqrt(reach * reach - dz * dz)
        if n <= most:
            return goal
        out = goal.copy()
        out[:2] -= across * (1.0 - most / n)
        return out

    def pelvis_height_over(self, feet_at: list[np.ndarray], floor_z: float, pelvis_xy: np.ndarray,
                           upright: np.ndarray) -> float:
        """The pelvis height (the estimate's frame) over feet standing at ``feet_at``: as standing,
        or as high as both legs reach from a pelvis turned ``upright`` at ``pelvis_xy``."""
        z = floor_z + min(self.stand_height)
        for f in range(2):
            ankle = feet_at[f] + self.ankle_from_foot[f]
            hip_xy = pelvis_xy + upright[:2, :] @ self.hip_in_pelvis[f]
            across = float(np.linalg.norm(hip_xy - ankle[:2]))
            reach = self.reach
            if across < reach:
                z = min(z, float(ankle[2]) + math.sqrt(reach * reach - across * across) - self.hip_in_pelvis[f][2])
        return z
