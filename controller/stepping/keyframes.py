"""A keyframed step: a searched motion of pelvis and feet, played as leg angles.

Every ``keyframe_s`` a row gives the pelvis pose and the swing foot pose relative to the stance
foot (:data:`controller.config.KEYFRAME_COLUMNS`); the leg IK turns the rows into leg angles
once per process, and the step plays them interpolated from the angles at the trigger.
"""

from __future__ import annotations

import numpy as np

from controller.config import SteppingConfig
from controller.stepping.ik import LegIK
from controller.stepping.motion import axis_rotation
from controller.stepping.step import Step

CACHE_SIZE = 512
"""Leg angles kept per process, by model, rows and foot (a search makes new rows for every candidate)."""
_KNOTS: dict[tuple, np.ndarray] = {}


def keyframe_knots(ik: LegIK, q_nominal: np.ndarray, model_key: str, legs: tuple[tuple[str, ...], ...],
                   rows: tuple[tuple[float, ...], ...], swing: int) -> np.ndarray:
    """The leg angles (k, 2, 6) of these keyframe rows for this swing foot: from the leg IK on
    the nominal pose, the stance foot kept where it is. Solved once per model, rows and foot
    in a process (0.23 s for the OP3's two profiles; a push test builds a stepper each time)."""
    key = (model_key, q_nominal.tobytes(), legs, rows, swing)
    cached = _KNOTS.get(key)
    if cached is not None:
        return cached
    stance = 1 - swing
    q_leg = [q_nominal[idx].copy() for idx in ik.joint_index]
    feet = [ik.foot_pose(f, q_leg[f]) for f in (0, 1)]
    side = 1.0 if feet[stance][0][1] > feet[swing][0][1] else -1.0  # +1: the stance foot at +y
    x_axis, y_axis = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    knots = []
    for dy, dz, roll, pitch, dx, up, toe in rows:
        rot = axis_rotation(x_axis, side * roll) @ axis_rotation(y_axis, pitch)
        pelvis = np.array([0.0, side * dy, dz])
        for f, goal, sole in ((stance, feet[stance][0], feet[stance][1]),
                              (swing, feet[swing][0] + np.array([dx, 0.0, up]),
                               axis_rotation(y_axis, toe) @ feet[swing][1])):
            q_leg[f], _ = ik.solve(f, q_leg[f], rot.T @ (goal - pelvis), rot.T @ sole, iterations=30)
        knots.append(np.array([q.copy() for q in q_leg]))
    out = np.array(knots)
    out.flags.writeable = False  # shared by every stepper of the process
    if len(_KNOTS) >= CACHE_SIZE:
        del _KNOTS[next(iter(_KNOTS))]  # the oldest
    _KNOTS[key] = out
    return out


def blend_weight(profile: SteppingConfig, toward_m: float) -> float:
    """How far from the soft rows (0) to the hard ones (1) a step goes for a CP that will be
    ``toward_m`` toward the step from the stance foot."""
    lo, hi = profile.keyframe_soft_m, profile.keyframe_hard_m
    return 1.0 if hi <= lo else min(1.0, max(0.0, (toward_m - lo) / (hi - lo)))


def play(step: Step) -> tuple[dict[int, np.ndarray], float]:
    """The leg angles {foot: (6,)} for this tick of a keyframed step, interpolated from those at
    the trigger through the keyframes; and when the last keyframe is reached [s]."""
    knots, q_from = step.knots, step.q_from
    assert knots is not None and q_from is not None, "a keyframed step has its knots from the trigger on"
    u = step.t / step.profile.keyframe_s
    i = int(u)
    if i >= len(knots):
        q = knots[-1].copy()
    else:
        a = q_from if i == 0 else knots[i - 1]
        q = a + (u - i) * (knots[i] - a)
    step.q_leg = [q[0], q[1]]
    return {0: q[0], 1: q[1]}, len(knots) * step.profile.keyframe_s
