"""The one narrow interface the controller's runtime talks to.

:class:`Backend` is all a real robot offers: an observation (encoders, IMU), a
command (joint position targets), reset/step/stop/close. Simulation-only extras
(pushes, ground truth) are behind :class:`SimulationExtras`, so code that needs
them says so in its types.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from controller.errors import PushlabError, RequestError
from controller.model import convex_hull_xy
from controller.types import Command, Observation


class BackendError(PushlabError):
    """The backend cannot go on (lost bus, blown-up simulation...)."""


@dataclass(frozen=True)
class PushRequest:
    """A horizontal push (docs/control.md, "Pushes").

    Give either ``impulse`` [N*s] or ``force`` [N]; the other follows from
    ``duration`` [s]. ``direction_deg`` 0 pushes the robot forward (+x), 90 to
    its left (+y). ``point`` is in the push body's frame [m] (its origin when omitted).
    """

    impulse: float | None = None
    force: float | None = None
    duration: float = 0.1
    direction_deg: float = 0.0
    body: str | None = None
    point: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if (self.impulse is None) == (self.force is None):
            raise RequestError("give exactly one of impulse [N*s] or force [N]")
        for name in ("impulse", "force"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(v) or v < 0 or v > 1000):
                raise RequestError(f"{name} = {v} is outside [0, 1000]")
        if not (math.isfinite(self.duration) and 0.001 <= self.duration <= 5.0):
            raise RequestError(f"duration = {self.duration} s is outside [0.001, 5]")
        if not math.isfinite(self.direction_deg):
            raise RequestError("direction_deg must be finite")

    @property
    def force_n(self) -> float:
        if self.force is not None:
            return self.force
        assert self.impulse is not None  # exactly one of them, checked at construction
        return self.impulse / self.duration

    @property
    def impulse_ns(self) -> float:
        if self.impulse is not None:
            return self.impulse
        assert self.force is not None  # exactly one of them, checked at construction
        return self.force * self.duration

    @property
    def direction(self) -> np.ndarray:
        """Unit horizontal direction, (3,)."""
        a = math.radians(self.direction_deg)
        return np.array([math.cos(a), math.sin(a), 0.0])


@dataclass(frozen=True)
class BallPush:
    """The paper's push: a ball on a rope released from an angle, hitting the push body.

    mass [kg], length (rope) [m], angle_deg (release angle from vertical),
    direction_deg as for :class:`PushRequest` (the ball swings in that direction).
    """

    mass: float
    length: float
    angle_deg: float
    direction_deg: float = 0.0
    radius: float = 0.03

    def __post_init__(self) -> None:
        if not (0.01 <= self.mass <= 10 and 0.1 <= self.length <= 3 and 0 < self.angle_deg <= 120):
            raise RequestError("ball: mass in [0.01, 10] kg, length in [0.1, 3] m, angle in (0, 120] deg")


@dataclass(frozen=True)
class GroundTruth:
    """What only a simulation knows (world frame, SI).

    cop is NaN when no foot touches the ground; cmp from the total ground
    reaction force F: c_xy - z_c * F_xy / F_z.
    """

    time: float
    com: np.ndarray
    com_vel: np.ndarray
    cp: np.ndarray
    cop: np.ndarray
    cmp: np.ndarray
    grf: np.ndarray
    contact_points: np.ndarray
    fallen: bool
    tilt: float
    push_force: np.ndarray
    feet_displacement: float

    @cached_property
    def support_polygon(self) -> np.ndarray:
        """CCW hull of the floor contact points [m], (k, 2) (computed when first asked)."""
        return convex_hull_xy(self.contact_points) if len(self.contact_points) else np.zeros((0, 2))


class Backend(ABC):
    """A robot, real or simulated, as the controller's runtime sees it.

    Exactly one thread may call a backend.
    """

    joint_names: tuple[str, ...]
    control_period_s: float
    busy_waits: bool = False
    """Whether its calls spin on the CPU while they wait (a serial bus's timeouts): the thread that
    calls it must then not run in a real-time scheduling class, which would hold its core."""

    @abstractmethod
    def reset(self) -> Observation:
        """Bring the robot to its nominal pose and return the first observation."""

    @abstractmethod
    def step(self, command: Command) -> Observation:
        """Send joint targets, advance one control period, return the new observation."""

    def sense(self) -> Observation | None:
        """Read the robot now, at the start of a tick, before the controller computes.

        A real robot moves on while the controller computes and the loop sleeps, so a reading
        taken at the end of the last tick is a tick old by the time its command goes out: a
        hardware backend reads here and its next :meth:`step` only writes, so that a reading
        reaches the servos within the tick (read, compute, write) instead of one period later.
        A simulation returns ``None``: its time stands still between steps, so the observation
        its ``step`` returned is the current state.
        """
        return None

    @abstractmethod
    def stop(self) -> None:
        """Stop driving: hold position (simulation) or torque off (hardware)."""

    @abstractmethod
    def close(self) -> None:
        """Release everything (idempotent)."""

    @abstractmethod
    def resume(self) -> None:
        """Leave the stopped state (after an e-stop release); hardware re-arms explicitly."""

    @property
    def is_simulation(self) -> bool:
        return isinstance(self, SimulationExtras)

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimulationExtras(ABC):
    """What a simulation adds to :class:`Backend`."""

    @abstractmethod
    def push(self, request: PushRequest) -> None:
        """Start a push now; it acts for its duration."""

    @abstractmethod
    def ground_truth(self) -> GroundTruth:
        """The true state at the current time."""
