"""Values that cross the boundary between the controller and a backend.

All are frozen dataclasses holding numpy arrays in SI units. Joint vectors are
ordered as :attr:`controller.config.RobotConfig.joints`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """What a real robot measures: encoders and one IMU.

    Attributes:
        time: Backend time [s].
        q: Joint positions [rad], shape (n_joints,).
        qd: Joint velocities [rad/s], shape (n_joints,).
        imu_quat: IMU orientation in the world, wxyz, shape (4,). Yaw may drift
            on hardware; the estimator only relies on roll and pitch.
        gyro: IMU angular velocity in the IMU frame [rad/s], shape (3,).
        accel: IMU specific force in the IMU frame [m/s^2], shape (3,).
    """

    time: float
    q: np.ndarray
    qd: np.ndarray
    imu_quat: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class Command:
    """Joint position targets [rad], shape (n_joints,)."""

    q_target: np.ndarray
