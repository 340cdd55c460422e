"""Sensor sanity checks: what the controller refuses to act on.

A real robot's encoders and IMU fail in a few recognisable ways: a value that is
not a number, a quaternion that is not a rotation, an encoder that jumps further
in one tick than the joint can move, an IMU whose output has stopped changing.
:class:`SensorCheck` names the first of these it finds in an observation.
"""

from __future__ import annotations

import numpy as np

from controller import kernels
from controller.kernels import as_f64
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
        self._q_prev = np.zeros(self.n_joints)
        self._imu_prev = np.zeros(7)
        self._state = np.zeros(2)  # [have a previous reading, identical IMU readings in a row]

    def __call__(self, obs: Observation) -> str | None:
        """None when the observation is usable, else what is wrong with it."""
        q, qd = as_f64(obs.q), as_f64(obs.qd)
        quat, gyro, accel = as_f64(obs.imu_quat), as_f64(obs.gyro), as_f64(obs.accel)
        if q.shape != (self.n_joints,) or qd.shape != (self.n_joints,):
            return f"expected {self.n_joints} joint readings"
        if quat.shape != (4,) or gyro.shape != (3,) or accel.shape != (3,):
            return "expected a quaternion (4), a gyro (3) and an accelerometer (3) reading"
        code, index, value = kernels.check_sensors(q, qd, quat, gyro, accel, self._q_prev, self._imu_prev,
                                                   self._state, self.max_joint_step, self.frozen_ticks)
        if code == 0:
            return None
        if code == 1:
            return f"{_NAMES[index]} is not finite"
        if code == 2:
            return f"IMU orientation is not a unit quaternion (norm {value:.3f})"
        if code == 3:
            return f"encoder jump on joint {index}: {value:.3f} rad in one tick"
        return f"IMU frozen ({int(value)} identical readings)"


_NAMES = ("joint angle", "joint velocity", "IMU orientation", "gyro", "accelerometer")
