"""What an identification or calibration run records: each experiment's trace, and the run's."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from app.lab.identify import Excitation


@dataclass
class Trace:
    """One experiment as the host saw it: at each tick, the reading and the goals sent after it."""

    name: str
    group: str | None
    t: np.ndarray
    """When each reading was taken, from the experiment's start [s]."""
    goal: np.ndarray
    """(n, joints): the goals sent after each reading [rad]."""
    q: np.ndarray
    """(n, joints): the joints' readings [rad]."""
    torque: np.ndarray
    """(n, joints): present current times the servo's torque constant [N*m] (NaN: not read)."""
    gyro: np.ndarray
    quat: np.ndarray
    marks: list[tuple[float, float]] = field(default_factory=list)
    """(start, end) [s] on the host's clock of the windows an experiment averages over (the lean's levels)."""
    t_host: np.ndarray | None = None
    """When each reading was taken on the host's clock, the clock the plan runs on [s]."""
    held: np.ndarray | None = None
    """(n, joints): the goal each servo held at the reading, read back [rad] (NaN: not read)."""
    amplitude: float = 0.0
    """A step experiment's step [rad]; the robot stands still for its first ``hold_s``."""
    accel: np.ndarray | None = None
    """(n, 3): the accelerometer [m/s^2] (recorded for what the fits do not use yet: a lever
    arm's direction in a leg's step says how the leg's pitch offsets split)."""
    stopped: str | None = None
    """Why the experiment's watch stopped it before its end (its last row: the tick it did), or None."""


@dataclass
class Recording:
    """Every experiment of one identification run, and what the bus timing gave."""

    robot: str
    traces: dict[str, Trace]
    round_trip_s: list[float]
    control_period_s: float
    excitation: Excitation
    command_latency_s: list[float] = field(default_factory=list)
    """Each tick's time from its reading's start to its goals sent (the backend's own count)."""
