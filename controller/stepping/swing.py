"""The planned swing: where the foot goes (the LIPM's CP at touch-down) and how it gets there."""

from __future__ import annotations

import math

import numpy as np

from controller.estimator import Estimate
from controller.stepping.geometry import StanceGeometry
from controller.stepping.motion import axis_rotation, min_jerk, ramp, yaw_pitch
from controller.stepping.step import Step

REPLAN_UNTIL = 0.5
"""The target is re-planned every tick during this first fraction of the swing, while the push may still act."""
SINK_PER_SWING_M = 0.004
"""The swing foot's path ends this far below where it lifted off: it lands, it does not hover."""


def plan_target(step: Step, geo: StanceGeometry, est: Estimate, anchors: np.ndarray) -> np.ndarray:
    """Where the swing foot's sole centre goes (2,): where the LIPM's CP will be at touch-down,
    ``xi(T) = p + (xi - p) exp(omega T)`` with the CoP ``p`` at the stance foot's edge nearest
    the CP, clamped to the reach forward and back and to a stance no narrower than standing
    and at most ``max_outward_m`` wider."""
    sc = step.profile
    stance = anchors[step.stance_foot]
    outline = geo.foot_outline[step.stance_foot] + stance
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    p = np.minimum(np.maximum(est.cp, lo), hi)  # the CoP at the stance foot's edge
    remaining = max(0.0, sc.swing_time_s - step.t)
    xi = p + (est.cp - p) * math.exp(est.omega * remaining)
    side = 1.0 if (step.swing_foot == 0) == geo.left_is_positive_y else -1.0
    dx = min(sc.max_forward_m, max(-sc.max_backward_m, float(xi[0] - stance[0])))
    width = min(geo.stance_width + sc.max_outward_m,
                max(geo.stance_width + sc.min_outward_m, side * float(xi[1] - stance[1])))
    return np.array([stance[0] + dx, stance[1] + side * width])


def swing(step: Step, geo: StanceGeometry, est: Estimate, anchors: np.ndarray, q_measured: np.ndarray,
          held_yaw: float, rate_limit_rad_s: float) -> tuple[dict[int, np.ndarray], float]:
    """One tick of the swing. Returns both legs' joint targets {foot: (6,)} and how far through
    the swing it is (1: touch-down).

    The swing foot follows a path in the world from where it was at lift-off: up first, then
    across, then down onto the floor, the sole as it was; its leg's angles come from the IK
    seen from where the estimator puts the pelvis now, ``lead_s`` ahead of their rate. The
    stance foot stays where it is while its leg holds the pelvis at heading ``held_yaw``,
    pitched ``lean_rad`` toward the step, ``crouch_m`` lower (down to ``sink_m`` further
    where the push has carried it down)."""
    sc = step.profile
    ik = geo.ik
    f, stance = step.swing_foot, step.stance_foot
    if step.lift_from is None or step.sole_rot is None:
        step.lift_from, step.sole_rot = geo.foot_now(f, est, q_measured)
        step.stance_z = float(geo.foot_now(stance, est, q_measured)[0][2])
        step.height_at_liftoff = min(geo.stand_height[stance], float(est.base_position[2]) - step.stance_z)
    lift_from, sole_rot = step.lift_from, step.sole_rot
    tau = step.t / sc.swing_time_s
    if tau < REPLAN_UNTIL:
        step.target = plan_target(step, geo, est, anchors)
    s = min(1.0, tau)
    pelvis, rot = est.base_position, est.base_rotation
    down = ramp(1.0 - sc.lower_fraction, 1.0, s)
    height = sc.step_height_m * min(ramp(0.0, sc.lift_fraction, s), 1.0 - down) - SINK_PER_SWING_M * s
    across = step.target + geo.body_offset[f][:2] - lift_from[:2]
    goal = lift_from + np.array([across[0] * ramp(sc.travel_start, 1.0, s), across[1] * min_jerk(s), height])
    goal = geo.within_reach(f, goal, pelvis, rot)
    sole = sole_rot
    if sc.swing_pitch_rad:
        # Toe down on the way back (heel up), toe up on the way forward, flat again at
        # touch-down: a lagging ankle leaves the trailing edge of the sole on the floor.
        a = -step.sign() * sc.swing_pitch_rad * min(ramp(0.0, sc.lift_fraction, s), 1.0 - down)
        sole = axis_rotation(sole[:, 1], a) @ sole
    q_plan, _ = ik.solve(f, step.q_leg[f] if step.q_plan is None else step.q_plan, rot.T @ (goal - pelvis),
                         rot.T @ sole, iterations=10)
    # The lead runs on the planned rate, no faster than a servo turns: a re-planned target
    # makes the IK jump, and a lead on the jump would be a spike past the joint limits.
    lead = 0.0 if step.q_plan is None or s >= 1.0 else sc.lead_s * np.clip(
        (q_plan - step.q_plan) / step.dt, -rate_limit_rad_s, rate_limit_rad_s)
    step.q_plan = q_plan
    step.q_leg[f] = q_plan + lead
    upright = yaw_pitch(held_yaw, step.sign() * sc.lean_rad)
    # Horizontally the stance foot stays where it is under the pelvis (the body rolls over
    # it); vertically the pelvis is held at a planned height, not where the loaded leg has
    # sagged to (a target taken from the sagged pose would let it sag on, tick by tick).
    at = geo.foot_now(stance, est, q_measured)[0] - pelvis
    planned = -(step.height_at_liftoff - sc.crouch_m * min_jerk(s))
    # Sunk below the plan (the push carries the pelvis forward and down): up to sink_m of it
    # is let be, not pushed back up; lower hips let the swing foot reach further.
    at[2] = planned + min(max(float(at[2]) - planned, 0.0), sc.sink_m)
    step.q_leg[stance], _ = ik.solve(stance, step.q_leg[stance], upright.T @ at, upright.T @ sole_rot,
                                     iterations=10)
    return {f: step.q_leg[f], stance: step.q_leg[stance]}, s
