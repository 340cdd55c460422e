"""Small pieces of motion the stepping parts share: minimum-jerk ramps and rotations."""

from __future__ import annotations

import math

import numpy as np


def min_jerk(s: float) -> float:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s clamped to [0, 1]."""
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def ramp(a: float, b: float, s: float) -> float:
    """0 until ``s`` reaches ``a``, then minimum-jerk to 1 at ``b``."""
    if b <= a:
        return 1.0 if s >= a else 0.0
    return min_jerk((s - a) / (b - a))


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation (3, 3) by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def yaw_of(r: np.ndarray) -> float:
    """The heading [rad] of a rotation (3, 3)."""
    return math.atan2(r[1, 0], r[0, 0])


def yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """The rotation (3, 3) with this yaw, no roll, and this pitch (about the yawed y axis) [rad]."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    return np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])


def runs_back(cp: np.ndarray, center: np.ndarray) -> bool:
    """Whether a CP is behind this centre (world xy): a step for it takes the backward profile."""
    return float(cp[0] - center[0]) < 0.0
