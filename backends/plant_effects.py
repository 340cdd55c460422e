"""What a plant (:mod:`backends.plant`) puts between the controller and the joints, and between
the torso and the readings: the servos' gears (zero offset, mounting, deadband, backlash) and
the IMU's board (its mounting tilt, latency and gyro bias).

One implementation for the two places that apply a plant: the virtual Dynamixel robot, behind
its bus, and the simulation backend given ``--plant`` (:class:`backends.mujoco_backend.MuJoCoBackend`),
so that a simulation of an identified plant is the same robot as the virtual robot hiding it.
The IMU's white noise stays each side's own (the virtual robot's registers, the simulation's
``--realism``).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence

import numpy as np

from backends.plant import Plant, group_of_joint, mount_quat, rotated
from controller.config import RobotConfig
from controller.estimator import quat_to_mat


class Gears:
    """Per servo: how its encoder sees its joint (reading = sign * q + zero) and what stands
    between a goal and the joint's target: the encoder's zero and mounting, a deadband (a goal
    that close to the one held is ignored) and the gears' backlash (the output follows within
    half the play either side of the goal held)."""

    def __init__(self, sign: np.ndarray, zero: np.ndarray, deadband: np.ndarray, backlash: np.ndarray) -> None:
        self.sign = np.asarray(sign, dtype=float)
        self.zero = np.asarray(zero, dtype=float)
        self.deadband = np.asarray(deadband, dtype=float)
        self.backlash = np.asarray(backlash, dtype=float)
        self._held: np.ndarray | None = None  # after the deadband
        self._output: np.ndarray | None = None  # after the backlash

    @classmethod
    def of(cls, plant: Plant, config: RobotConfig, joints: Sequence[str]) -> Gears:
        """The gears of ``joints`` (in that order) in ``plant``."""
        groups = group_of_joint(config)
        return cls(sign=np.array([-1.0 if j in plant.reversed_joints else 1.0 for j in joints]),
                   zero=np.array([plant.zero_offset_rad.get(j, 0.0) for j in joints]),
                   deadband=np.array([plant.servo[groups[j]].deadband_rad for j in joints]),
                   backlash=np.array([plant.servo[groups[j]].backlash_rad for j in joints]))

    @property
    def idle(self) -> bool:
        """Nothing between goals and targets, or joints and readings."""
        return bool(np.all(self.sign > 0) and not self.zero.any() and not self.deadband.any()
                    and not self.backlash.any())

    def reset(self) -> None:
        """Forget the goal held (the next goal is taken as it is, the play centred on it)."""
        self._held = self._output = None

    def target(self, goals: np.ndarray) -> np.ndarray:
        """Goals (what each encoder is to read) -> the joints' targets."""
        q = self.sign * (np.asarray(goals, dtype=float) - self.zero)
        if self._held is None or self._output is None:
            self._held, self._output = q.copy(), q.copy()
        moved = np.abs(q - self._held) >= self.deadband
        self._held = np.where(moved, q, self._held)
        half = 0.5 * self.backlash
        self._output = np.clip(self._output, self._held - half, self._held + half)
        return self._output.copy()

    def reading(self, q: np.ndarray) -> np.ndarray:
        """Joint angles -> what the encoders read."""
        return self.sign * np.asarray(q, dtype=float) + self.zero

    def rate(self, qd: np.ndarray) -> np.ndarray:
        """Joint velocities -> what the encoders read."""
        return self.sign * np.asarray(qd, dtype=float)


class ImuBoard:
    """The IMU as mounted in a plant: turned by its mounting tilt, ``latency`` samples late (a
    fraction interpolated between two samples), its gyro biased. Fed one sample per step of
    whoever samples it (the virtual robot's physics step, the simulation's control tick)."""

    def __init__(self, tilt_bias_rad: Sequence[float], gyro_bias_rad_s: Sequence[float], latency: float) -> None:
        if not latency >= 0.0:
            raise ValueError("an IMU's latency is >= 0 samples")
        self.mount_quat = mount_quat(*tilt_bias_rad)
        self.mount = quat_to_mat(self.mount_quat)
        self.gyro_bias = np.asarray(gyro_bias_rad_s, dtype=float)
        self.latency = float(latency)
        self._history: collections.deque = collections.deque(maxlen=int(math.floor(self.latency)) + 2)

    @classmethod
    def of(cls, plant: Plant, sample_period_s: float) -> ImuBoard:
        return cls(plant.tilt_bias_rad, plant.gyro_bias_rad_s, plant.imu_latency_s / sample_period_s)

    @property
    def idle(self) -> bool:
        return bool(not self.gyro_bias.any() and np.allclose(self.mount_quat, [1.0, 0.0, 0.0, 0.0])
                    and self.latency == 0.0)

    def reset(self) -> None:
        self._history.clear()

    def sense(self, gyro: np.ndarray, accel: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The board's reading of the site's gyro, accelerometer and orientation (wxyz) now."""
        m = self.mount
        self._history.append((m.T @ gyro, m.T @ accel, rotated(quat, self.mount_quat)))
        whole = int(math.floor(self.latency))
        frac = self.latency - whole
        h = self._history
        newer = h[max(0, len(h) - 1 - whole)]
        older = h[max(0, len(h) - 2 - whole)]
        if frac == 0.0 or newer is older:
            g, a, q = newer
        else:
            g = (1.0 - frac) * newer[0] + frac * older[0]
            a = (1.0 - frac) * newer[1] + frac * older[1]
            q0, q1 = newer[2], older[2] if float(newer[2] @ older[2]) >= 0 else -older[2]
            q = (1.0 - frac) * q0 + frac * q1
            q = q / np.linalg.norm(q)
        return g + self.gyro_bias, a.copy(), q.copy()


def in_the_loop(plant: Plant | None) -> bool:
    """Whether ``plant`` puts anything between the controller and the simulated robot (gears,
    the IMU's board, a command latency) beyond the values written into the model."""
    if plant is None:
        return False
    return bool(plant.reversed_joints or any(plant.zero_offset_rad.values())
                or any(s.deadband_rad > 0 or s.backlash_rad > 0 for s in plant.servo.values())
                or any(plant.tilt_bias_rad) or any(plant.gyro_bias_rad_s) or plant.imu_latency_s > 0
                or plant.command_latency_s > 0)
