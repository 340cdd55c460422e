"""When to step: the CP, looked ahead on its rate, leaving the 0-step capture region."""

from __future__ import annotations

import math

import numpy as np

from controller.config import SteppingConfig
from controller.estimator import Estimate
from controller.model import signed_distance_to_polygon
from controller.stepping.motion import runs_back

TICKS_OUTSIDE = 2
"""The looked-ahead CP must be out of the region this many ticks in a row (one noisy tick is not a push)."""


class CaptureTrigger:
    """Decides that a step is needed.

    The 0-step capture region is the support polygon grown by what the hip and arm flywheels
    can add in each plane (:func:`controller.limits.capture_limits`). A step is needed when the
    estimated CP, ``lookahead_s`` ahead on its rate, is ``trigger_margin_m`` beyond it
    :data:`TICKS_OUTSIDE` ticks in a row, in a direction this robot steps, with the CP itself
    no more than ``trigger_cp_edge_m`` inside the polygon (0: beyond it; the look-ahead guesses
    at the rest of a push, the CP is the state), and (with ``trigger_pitch_rad``) the pelvis
    does not already lean far toward the step.

    Args:
        sc: The robot's stepping profile (its backward one for CPs running back).
        margins_xy: The region's margins beyond the polygon, sagittal and lateral [m].
    """

    def __init__(self, sc: SteppingConfig, margins_xy: tuple[float, float]) -> None:
        self.sc = sc
        self.margins = np.asarray(margins_xy, dtype=float)
        self.outside_ticks = 0

    def clear(self) -> None:
        """Start counting afresh (after a reset, a touch-down, a landing)."""
        self.outside_ticks = 0

    def capture_region(self, polygon: np.ndarray) -> np.ndarray:
        """The 0-step capture region: the polygon (k, 2) grown by the margins per axis, (k, 2)."""
        rel = polygon - polygon.mean(axis=0)
        return polygon + np.sign(rel) * self.margins  # each vertex out by the margin of each axis

    def outside_region(self, cp: np.ndarray, polygon: np.ndarray) -> float:
        """How far [m] the CP is beyond the 0-step capture region (negative: inside, or gone a
        way this robot does not step)."""
        d = signed_distance_to_polygon(cp, polygon)
        if d <= 0.0:
            return d
        if not self.steps_toward(cp, polygon):
            return -d
        direction = cp - polygon.mean(axis=0)
        n = float(np.linalg.norm(direction))
        u = direction / n if n > 1e-9 else np.array([1.0, 0.0])
        margin = abs(u[0]) * self.margins[0] + abs(u[1]) * self.margins[1]
        return d - margin

    def steps_toward(self, cp: np.ndarray, polygon: np.ndarray) -> bool:
        """Whether this robot steps for a CP gone that way: not back with ``max_backward_m`` 0,
        not sideways (more across than along) without ``lateral_steps``."""
        center = polygon.mean(axis=0)
        away = cp - center
        if abs(away[1]) > abs(away[0]):
            return self.sc.lateral_steps
        return not runs_back(cp, center) or self.sc.toward(back=True).max_backward_m > 0.0

    def fired(self, est: Estimate, polygon: np.ndarray) -> bool:
        """One tick: whether a step is needed now, for the support polygon (k, 2) in force."""
        back = runs_back(est.cp, polygon.mean(axis=0))
        profile = self.sc.toward(back)
        predicted = est.cp + est.cp_rate * profile.lookahead_s
        beyond = (self.outside_region(predicted, polygon) > profile.trigger_margin_m
                  and signed_distance_to_polygon(est.cp, polygon) >= -profile.trigger_cp_edge_m)
        self.outside_ticks = self.outside_ticks + 1 if beyond else 0
        if profile.trigger_pitch_rad > 0.0:
            r = est.base_rotation
            lean = (-1.0 if back else 1.0) * math.atan2(-r[2, 0], r[2, 2])  # toward the step
            if lean > profile.trigger_pitch_rad:
                return False
        return self.outside_ticks >= TICKS_OUTSIDE
