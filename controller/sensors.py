"""Sensor sanity checks: what the controller refuses to act on.

A real robot's encoders and IMU fail in a few recognisable ways: a value that is
not a number, a quaternion that is not a rotation, an encoder that jumps further
in one tick than the joint can move, an IMU whose output has stopped changing.
:class:`SensorCheck` names the first of these it finds in an observation.
"""

from __future__ import annotations

import math

import numpy as np

from controller.types import Observation


class SensorCheck:
    """Checks one observation at a time against the previous ones.

    Args:
        n_joints: Joints per observation.
        max_joint_step: Largest believable change of a joint angle in one tick [rad].
        frozen_ticks: The IMU counts as frozen when orientation and gyro repeat bit for
            bit this many ticks in a row (real sensors always jitter).
    """

    def __init__(self, n_joints: int, max_joint_step: float, frozen_ticks: int = 25) -> None:
        self.n_joints = n_joints
        self.max_joint_step = max_joint_step
        self.frozen_ticks = frozen_ticks
        self.reset()

    def reset(self) -> None:
        self._q_prev: np.ndarray | None = None
        self._imu_prev: bytes | None = None
        self._same = 0

    def __call__(self, obs: Observation) -> str | None:
        """None when the observation is usable, else what is wrong with it."""
        q, qd = np.asarray(obs.q, dtype=float), np.asarray(obs.qd, dtype=float)
        quat, gyro, accel = (np.asarray(v, dtype=float) for v in (obs.imu_quat, obs.gyro, obs.accel))
        if q.shape != (self.n_joints,) or qd.shape != (self.n_joints,):
            return f"expected {self.n_joints} joint readings"
        # One sum per array: it is finite exactly when every element is (the magnitudes
        # here are far from overflow); name the culprit only when something is wrong.
        if not math.isfinite(q.sum() + qd.sum() + sum(quat.tolist()) + sum(gyro.tolist()) + sum(accel.tolist())):
            for name, value in (("joint angle", q), ("joint velocity", qd), ("IMU orientation", quat),
                                ("gyro", gyro), ("accelerometer", accel)):
                if not np.isfinite(value).all():
                    return f"{name} is not finite"
        norm = math.sqrt(float(quat.dot(quat)))
        if abs(norm - 1.0) > 0.1:
            return f"IMU orientation is not a unit quaternion (norm {norm:.3f})"
        if self._q_prev is not None:
            jump = np.abs(q - self._q_prev)
            if jump.max() > self.max_joint_step:
                worst = int(np.argmax(jump))
                return f"encoder jump on joint {worst}: {jump[worst]:.3f} rad in one tick"
        self._q_prev = q.copy()
        imu = quat.tobytes() + gyro.tobytes()
        self._same = self._same + 1 if imu == self._imu_prev else 0
        self._imu_prev = imu
        if self._same >= self.frozen_ticks:
            return f"IMU frozen ({self._same} identical readings)"
        return None
