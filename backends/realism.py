"""What a simulated robot gets wrong on purpose: a real robot's imperfections (``--realism``)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from controller.errors import RequestError


@dataclass(frozen=True)
class Realism:
    """Imperfections of a real robot, each off by default.

    Attributes:
        encoder_ticks: Encoder resolution [ticks/rev] (4096 on Dynamixel X/MX); 0 = exact.
        gyro_noise: Gyro white noise std [rad/s].
        accel_noise: Accelerometer white noise std [m/s^2].
        tilt_noise: Orientation noise std [rad] (small random rotation per sample).
        gyro_bias: Std of a constant gyro bias drawn at reset [rad/s].
        latency_ticks: Commands take effect this many control ticks late (0 to 3).
        deadband: Servo deadband [rad]: a target closer than this to the last one is ignored.
        seed: Seed of the noise generator.
    """

    encoder_ticks: int = 0
    gyro_noise: float = 0.0
    accel_noise: float = 0.0
    tilt_noise: float = 0.0
    gyro_bias: float = 0.0
    latency_ticks: int = 0
    deadband: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.latency_ticks not in (0, 1, 2, 3):
            raise RequestError("latency_ticks must be 0, 1, 2 or 3")
        if self.encoder_ticks < 0 or min(self.gyro_noise, self.accel_noise, self.tilt_noise,
                                         self.gyro_bias, self.deadband) < 0:
            raise RequestError("realism settings must be >= 0")

    @classmethod
    def typical(cls, seed: int = 0) -> Realism:
        """What a Dynamixel humanoid with a MEMS IMU is like."""
        return cls(encoder_ticks=4096, gyro_noise=0.01, accel_noise=0.05, tilt_noise=0.003,
                   gyro_bias=0.005, latency_ticks=1, deadband=0.002, seed=seed)


VELOCITY_UNIT = 0.024
"""[rad/s] a Dynamixel's velocity register unit (0.229 rpm): what encoder realism rounds speeds to."""


def tilt_turn(rng: np.random.Generator, std: float) -> np.ndarray:
    """A small random rotation (wxyz): about a random axis, by an angle of ``std`` [rad]
    standard deviation (an IMU's orientation noise)."""
    axis = rng.normal(0.0, 1.0, 3)
    dq = np.empty(4)
    mujoco.mju_axisAngle2Quat(dq, axis / np.linalg.norm(axis), rng.normal(0.0, std))
    return dq


def tilted(quat: np.ndarray, rng: np.random.Generator, std: float) -> np.ndarray:
    """An orientation (wxyz) turned by :func:`tilt_turn`."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, quat, tilt_turn(rng, std))
    return out


def noise_draws(rng: np.random.Generator, r: Realism, n: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random draws of ``n`` observations, in the order :meth:`MuJoCoBackend._observe`
    consumes them, one observation after the other: gyro noise (n, 3), accelerometer noise
    (n, 3), the orientation's turn (n, 4; the identity where ``r`` leaves it exact). A
    Generator's ``normal(loc, scale)`` is ``loc + scale`` times one standard normal per value,
    in the order asked whatever the size, so the backend drawing one observation at a time and
    the compiled loop drawing a whole test ahead get the same numbers from the same seed."""
    widths = [3 if (r.gyro_noise or r.gyro_bias) else 0, 3 if r.accel_noise else 0, 4 if r.tilt_noise else 0]
    z = rng.standard_normal((n, sum(widths)))
    gyro, acc, turns = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 4))
    turns[:, 0] = 1.0
    at = 0
    if widths[0]:
        gyro[:] = 0.0 + r.gyro_noise * z[:, at:at + 3]
        at += 3
    if widths[1]:
        acc[:] = 0.0 + r.accel_noise * z[:, at:at + 3]
        at += 3
    if widths[2]:
        for k in range(n):  # as tilt_turn: a random axis, then the angle
            axis = z[k, at:at + 3]
            mujoco.mju_axisAngle2Quat(turns[k], axis / np.linalg.norm(axis), 0.0 + r.tilt_noise * z[k, at + 3])
    return gyro, acc, turns
