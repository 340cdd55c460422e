"""The IMU's registers as the body's orientation, angular velocity and specific force: the
fields decoded (``[dynamixel.imu]``'s addresses, sizes and scales), then turned back by the
board's mount (``mount_rad``, what ``pushlab robot calibrate`` finds)."""

from __future__ import annotations

import math
import struct

import mujoco
import numpy as np

from backends.dynamixel.config import ImuConfig, ImuField
from backends.plant import mount_quat, rotated


class ImuDecoder:
    def __init__(self, imu: ImuConfig) -> None:
        self.imu = imu
        self._mount: tuple[np.ndarray, np.ndarray] | None = None
        """The board's mount: its rotation matrix, and the inverse rotation as a quaternion."""
        if any(imu.mount_rad):
            q = mount_quat(*imu.mount_rad)
            m = np.empty(9)
            mujoco.mju_quat2Mat(m, q)
            self._mount = (m.reshape(3, 3), q * np.array([1.0, -1.0, -1.0, -1.0]))

    def _field(self, raw: bytes, f: ImuField) -> np.ndarray:
        fmt = "<" + ("i" if f.size == 4 else "h") * f.count
        off = f.address - self.imu.start
        return np.array(struct.unpack(fmt, raw[off:off + f.size * f.count]), dtype=float) * f.scale

    def decode(self, raw: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(orientation wxyz, gyro [rad/s], accelerometer [m/s^2]) of the body; ValueError for an
        orientation that is not a unit quaternion."""
        quat = self._field(raw, self.imu.quat)
        norm = math.sqrt(float(quat @ quat))
        if not math.isfinite(norm) or norm < 0.5:
            raise ValueError(f"IMU orientation is not a unit quaternion: {quat}")
        quat, gyro, accel = quat / norm, self._field(raw, self.imu.gyro), self._field(raw, self.imu.accel)
        if self._mount is not None:  # the board turned back: the body's orientation and rates
            m, m_conj = self._mount
            quat = rotated(quat, m_conj)
            gyro, accel = m @ gyro, m @ accel
        return quat, gyro, accel
