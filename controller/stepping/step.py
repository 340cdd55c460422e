"""The state of a step: its phase, what it publishes, and the step under way."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from controller.config import SteppingConfig


class Phase(StrEnum):
    """Where the stepper is (equal to its value as a string, for JSON and plots)."""

    IDLE = "idle"
    """No step: the balance laws drive every joint."""
    SWING = "swing"
    """A foot in the air on its way to the target."""
    LANDING = "landing"
    """Both feet down; the pelvis goes over the new support polygon."""
    BALANCE = "balance"
    """Landed, the legs balancing on the new stance (``landing_kp``/``landing_kd``)."""


@dataclass(frozen=True)
class StepPlan:
    """What the stepper is doing, for plots and the dashboard (world frame, metres).

    Attributes:
        phase: :attr:`Phase.SWING` or :attr:`Phase.LANDING`.
        swing_foot: Index into the configuration's feet.
        start_xy: Where the swing foot's sole centre lifted off, (2,).
        target_xy: Where it is going (or went), (2,).
        foot_polygon: Outline of the swing foot's sole at the target, (4, 2).
        progress: 0..1 through the phase.
        steps: Steps taken since the last reset, this one included.
    """

    phase: Phase
    swing_foot: int
    start_xy: np.ndarray
    target_xy: np.ndarray
    foot_polygon: np.ndarray
    progress: float
    steps: int


@dataclass
class Step:
    """The step under way, as the swing, the keyframes and the landing move it along.

    Positions are in the estimate's frame [m], angles [rad], joint arrays per leg (6,).
    """

    profile: SteppingConfig
    """Its profile: the robot's ``[stepping]``, or ``[stepping.backward]`` for a step back."""
    swing_foot: int
    stance_foot: int
    start: np.ndarray
    """The swing foot's sole centre at the trigger, (2,)."""
    target: np.ndarray
    """Where the swing foot's sole centre goes, (2,)."""
    q_leg: list[np.ndarray]
    """Both legs' joint targets, the latest."""
    yaw: float
    """The pelvis heading the legs hold (``yaw_hold``)."""
    t: float = 0.0
    """Time in the phase [s]."""
    dt: float = 0.01
    flat: bool = True
    """Whether the foot that must come down flat (the swing foot; after a keyframed swing the
    foot that stood) is down flat."""
    # The planned swing.
    lift_from: np.ndarray | None = None
    """The swing foot body's position as the swing started, (3,)."""
    sole_rot: np.ndarray | None = None
    """The swing foot body's rotation as the swing started, (3, 3)."""
    stance_z: float = 0.0
    """The floor's height under the stance foot body."""
    height_at_liftoff: float = 0.0
    q_plan: np.ndarray | None = None
    """The swing leg's angles from the IK last tick (before the lead)."""
    # A keyframed step.
    knots: np.ndarray | None = None
    """The leg angles at each keyframe, (k, 2, 6)."""
    q_from: np.ndarray | None = None
    """The leg angles at the trigger, (2, 6)."""
    # The landing.
    pelvis_from: np.ndarray | None = None
    feet_at: list[np.ndarray] = field(default_factory=list)
    """Both foot bodies where they came down, (3,) each."""
    cp_touchdown: np.ndarray | None = None
    upright: np.ndarray | None = None
    """The pelvis rotation the legs hold after touch-down, (3, 3)."""

    def sign(self) -> float:
        """+1 for a step forward (or across), -1 for a step back."""
        return 1.0 if self.target[0] >= self.start[0] else -1.0
