"""The leg inverse kinematics the stepping parts solve with: six joints, one foot pose."""

from __future__ import annotations

import mujoco
import numpy as np

from controller.model import RobotModel

MAX_IK_STEP_RAD = 0.2
"""The largest joint change of one IK iteration: far from reach the solver creeps, not jumps."""
KNEE_START_RAD = 0.05
"""A straight knee is a singularity; the solver starts from a knee bent this far its own way."""


class LegIK:
    """Damped least-squares IK of one leg's six joints for a foot pose in the pelvis frame.

    Runs on its own ``MjData`` with the floating base at the origin, unrotated.
    """

    def __init__(self, rm: RobotModel, legs: tuple[tuple[str, ...], ...], damping: float = 0.01) -> None:
        self.rm = rm
        m = rm.model
        self.m = m
        self.d = mujoco.MjData(m)
        qpos = rm.standing_pose().qpos.copy()
        a = rm.root_qpos_adr
        qpos[a:a + 3] = 0.0
        qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
        self.d.qpos[:] = qpos
        joints = list(rm.config.joints)
        self.joint_index = [np.array([joints.index(j) for j in leg]) for leg in legs]
        self._qpos_adr = [rm.qpos_adr[idx] for idx in self.joint_index]
        self._dof = [rm.dof_adr[idx] for idx in self.joint_index]
        self._lo = [rm.q_min[idx].copy() for idx in self.joint_index]
        self._hi = [rm.q_max[idx].copy() for idx in self.joint_index]
        self.foot_body = [int(b) for b in rm.foot_body_ids]
        self._knee_sign: list[float] = []
        # The knee (4th joint, hip to ankle) bends only the human way, which is the sign that
        # moves the ankle backwards: no solution through the straight knee into hyperextension.
        for f, idx in enumerate(self.joint_index):
            q0 = rm.q_nominal[idx]
            bent = q0.copy()
            bent[3] += 0.1
            backwards = self.foot_pose(f, bent)[0][0] < self.foot_pose(f, q0)[0][0]
            if backwards:
                self._lo[f][3] = max(self._lo[f][3], 0.0)
            else:
                self._hi[f][3] = min(self._hi[f][3], 0.0)
            self._knee_sign.append(1.0 if backwards else -1.0)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._damping2 = damping * damping

    def foot_pose(self, foot: int, q_leg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Foot body position (3,) and rotation (3, 3) in the pelvis frame for these angles."""
        self.d.qpos[self._qpos_adr[foot]] = q_leg
        mujoco.mj_kinematics(self.m, self.d)
        b = self.foot_body[foot]
        return self.d.xpos[b].copy(), self.d.xmat[b].reshape(3, 3).copy()

    def solve(self, foot: int, q_leg: np.ndarray, p_target: np.ndarray, r_target: np.ndarray, *,
              iterations: int = 6, tolerance: float = 2e-4) -> tuple[np.ndarray, float]:
        """Joint angles (6,) bringing the foot to ``p_target``/``r_target`` (pelvis frame), from
        ``q_leg``; and the remaining error norm (position [m] + orientation [rad])."""
        m, d, b = self.m, self.d, self.foot_body[foot]
        q = np.minimum(np.maximum(np.asarray(q_leg, dtype=float), self._lo[foot]), self._hi[foot])
        # A straight knee is a singularity: there the knee moves the foot only along the leg's
        # normal, the way it may not bend, so the solver would keep it straight. Start from a
        # knee bent a little its own way (the OP3 stands on straight knees).
        if abs(q[3]) < KNEE_START_RAD:
            q[3] = self._knee_sign[foot] * KNEE_START_RAD
        dof = self._dof[foot]
        err = np.inf
        for _ in range(iterations):
            d.qpos[self._qpos_adr[foot]] = q
            mujoco.mj_kinematics(m, d)
            r = d.xmat[b].reshape(3, 3)
            e = np.empty(6)
            e[:3] = p_target - d.xpos[b]
            e[3:] = 0.5 * (np.cross(r[:, 0], r_target[:, 0]) + np.cross(r[:, 1], r_target[:, 1])
                           + np.cross(r[:, 2], r_target[:, 2]))
            err = float(np.linalg.norm(e))
            if err < tolerance:
                break
            mujoco.mj_comPos(m, d)  # the Jacobians need cdof
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, b)
            jac = np.vstack([self._jacp[:, dof], self._jacr[:, dof]])
            dq = np.linalg.solve(jac.T @ jac + self._damping2 * np.eye(6), jac.T @ e)
            biggest = float(np.abs(dq).max())
            if biggest > MAX_IK_STEP_RAD:  # far from reach: creep, do not jump
                dq *= MAX_IK_STEP_RAD / biggest
            q = np.minimum(np.maximum(q + dq, self._lo[foot]), self._hi[foot])
        return q, err


