"""After touch-down: both feet where they came down, the pelvis brought over them, balancing."""

from __future__ import annotations

import numpy as np

from controller.estimator import Estimate
from controller.stepping.geometry import StanceGeometry
from controller.stepping.motion import min_jerk, yaw_pitch
from controller.stepping.step import Step

MAX_BALANCE_SHIFT_M = 0.04
"""How far the landed pelvis moves off its path against the CP error."""


def touch_down(step: Step, geo: StanceGeometry, est: Estimate, q_measured: np.ndarray, held_yaw: float) -> None:
    """The swing foot is down: note where both feet are (on the floor, as the stance foot stood)
    and the pose the landing starts from."""
    step.flat = False
    step.t = 0.0
    step.pelvis_from = est.base_position.copy()
    step.feet_at = [geo.foot_now(f, est, q_measured)[0] for f in (0, 1)]
    for at in step.feet_at:
        at[2] = step.stance_z
    step.cp_touchdown = est.cp.copy()
    step.upright = yaw_pitch(held_yaw, step.sign() * step.profile.landing_lean_rad)


def land(step: Step, geo: StanceGeometry, est: Estimate) -> tuple[dict[int, np.ndarray], float, np.ndarray]:
    """One tick of the landing. Returns both legs' joint targets {foot: (6,)}, how far through
    the landing it is (1: done), and where the CP is to rest over the new stance (2,).

    The pelvis, upright (``landing_lean_rad`` toward the step), goes to between the feet:
    over their middle across the step, ``landing_mix`` of the way toward over the CP seen at
    touch-down along it, ``landing_drop_m`` lower. With ``landing_kp``/``landing_kd`` the legs
    keep balancing: the CP error moves the pelvis against it (the ankle strategy in Cartesian
    form, which holds for feet apart as well as together)."""
    sc = step.profile
    ik = geo.ik
    pelvis_from, cp_touchdown, upright, sole_rot = step.pelvis_from, step.cp_touchdown, step.upright, step.sole_rot
    assert pelvis_from is not None and cp_touchdown is not None and upright is not None and sole_rot is not None, \
        "a landing starts at a touch-down"
    tau = min(1.0, step.t / sc.landing_s)
    s = min_jerk(tau)
    a, b = step.feet_at
    mid = 0.5 * (a + b)
    x = min(max(mid[0] + sc.landing_mix * (cp_touchdown[0] - mid[0]), min(a[0], b[0])), max(a[0], b[0]))
    goal = np.array([x, mid[1], geo.pelvis_height_over(step.feet_at, step.stance_z, np.array([x, mid[1]]),
                                                       upright) - sc.landing_drop_m])
    pelvis = pelvis_from + (goal - pelvis_from) * s
    cp_goal = goal[:2] + geo.com_from_pelvis
    if balancing(step):
        push = -(sc.landing_kp * (est.cp - cp_goal) + sc.landing_kd * est.cp_rate)
        pelvis = pelvis.copy()
        pelvis[:2] += np.clip(push, -MAX_BALANCE_SHIFT_M, MAX_BALANCE_SHIFT_M)
    out = {}
    for f in range(2):
        target = upright.T @ (step.feet_at[f] - pelvis)
        step.q_leg[f], _ = ik.solve(f, step.q_leg[f], target, upright.T @ sole_rot, iterations=10)
        out[f] = step.q_leg[f]
    return out, tau, cp_goal


def balancing(step: Step) -> bool:
    """Whether the legs keep balancing after the landing (``landing_kp`` or ``landing_kd``)."""
    return step.profile.landing_kp > 0.0 or step.profile.landing_kd > 0.0
