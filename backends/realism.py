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


def noise_draws(rng: np.random.Generator, r: Realism) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One observation's random draws, in the order :meth:`MuJoCoBackend._observe` makes them:
    gyro noise, accelerometer noise, the orientation's turn (zeros, and the identity turn, for
    what ``r`` leaves exact). Drawn ahead, they let the compiled loop add the same noise."""
    gyro = rng.normal(0.0, r.gyro_noise, 3) if (r.gyro_noise or r.gyro_bias) else np.zeros(3)
    acc = rng.normal(0.0, r.accel_noise, 3) if r.accel_noise else np.zeros(3)
    turn = tilt_turn(rng, r.tilt_noise) if r.tilt_noise else np.array([1.0, 0.0, 0.0, 0.0])
    return gyro, acc, turn
