"""The stepper: triggers a step, sequences its swing (planned or keyframed) and its landing."""

from __future__ import annotations

import math

import numpy as np

from controller.config import RobotConfig, SteppingConfig
from controller.errors import ConfigError
from controller.estimator import Estimate
from controller.model import RobotModel
from controller.stepping.geometry import StanceGeometry
from controller.stepping.ik import LegIK
from controller.stepping.keyframes import blend_weight, keyframe_knots, play
from controller.stepping.landing import balancing, land, touch_down
from controller.stepping.motion import runs_back, yaw_of, yaw_pitch
from controller.stepping.step import Phase, Step, StepPlan
from controller.stepping.swing import swing
from controller.stepping.trigger import CaptureTrigger

FLAT_RAD = 0.05
"""A landed sole tilted less than this is down flat [rad]."""


class Stepper:
    """Decides on, plans and executes recovery steps; one per :class:`~controller.balance.BalanceController`.

    Args:
        config: The robot configuration (its ``stepping`` section is required).
        rm: The bound robot model.
        margins_xy: The 0-step capture region's margins beyond the support polygon,
            sagittal and lateral [m] (the hip + arm flywheel margins of ``pushlab limits``).
    """

    def __init__(self, config: RobotConfig, rm: RobotModel, margins_xy: tuple[float, float]) -> None:
        if config.stepping is None:
            raise ConfigError(f"{config.name} has no [stepping] section")
        self.config = config
        self.sc: SteppingConfig = config.stepping
        self.rm = rm
        self.ik = LegIK(rm, self.sc.legs)
        self.geometry = StanceGeometry(rm, self.ik)
        self.trigger = CaptureTrigger(self.sc, margins_xy)
        for profile in {id(p): p for p in (self.sc, self.sc.toward(back=True))}.values():
            for foot in (0, 1) if profile.keyframes else ():  # solved now, not in the tick that steps
                self.keyframe_knots(profile, foot)
                if profile.keyframes_soft:
                    self.keyframe_knots(profile, foot, soft=True)
        self.reset()

    def reset(self) -> None:
        self.phase = Phase.IDLE
        self.step: Step | None = None
        """The step under way (or the last one, once idle)."""
        self.plan: StepPlan | None = None
        self.steps = 0
        self.trigger.clear()
        self.rest_xy: np.ndarray | None = None
        """Where the CP is to rest after the last step (world xy), or None."""

    @property
    def margins(self) -> np.ndarray:
        return self.trigger.margins

    @property
    def swing_foot(self) -> int | None:
        """The foot in the air (or on its way), while a step is under way."""
        return self.step.swing_foot if self.phase != Phase.IDLE and self.step is not None else None

    @property
    def unanchored_foot(self) -> int | None:
        """The foot the estimator must not hold the frame by: the swing foot in the air, and
        after touch-down until its sole is flat (a foot set down heel first, or still sliding,
        is not yet where it will stand). After a keyframed swing it is the foot that stood,
        which may shuffle."""
        step = self.step
        if step is None:
            return None
        if self.phase == Phase.SWING or (self.phase == Phase.LANDING and not step.flat):
            return step.stance_foot if step.knots is not None and self.phase == Phase.LANDING else step.swing_foot
        return None

    # -- the capture region (the trigger's) ------------------------------------------------------

    def support_polygon(self, anchors: np.ndarray) -> np.ndarray:
        """The double-support polygon with both feet flat at these sole centres, (k, 2)."""
        return self.geometry.support_polygon(anchors)

    def capture_region(self, polygon: np.ndarray) -> np.ndarray:
        """The 0-step capture region: the polygon grown by the flywheel margins (per axis), (k, 2)."""
        return self.trigger.capture_region(polygon)

    def outside_region(self, cp: np.ndarray, polygon: np.ndarray) -> float:
        """How far [m] the CP is beyond the 0-step capture region (negative: inside)."""
        return self.trigger.outside_region(cp, polygon)

    # -- the step ----------------------------------------------------------------------------------

    def update(self, est: Estimate, anchors: np.ndarray, polygon: np.ndarray, q_base: np.ndarray,
               dt: float, q_measured: np.ndarray | None = None) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
        """One tick. ``q_base`` is the nominal pose, ``q_measured`` the joint angles read this
        tick (``q_base`` when not given). Returns the leg joint targets to impose
        {foot: (6,)} (empty when idle) and, when a step has just finished, the new nominal
        pose (else None)."""
        if q_measured is None:
            q_measured = q_base
        if self.phase == Phase.IDLE:
            if self.steps >= self.sc.max_steps or not self.trigger.fired(est, polygon):
                return {}, None
            self._begin(est, anchors, q_measured)
        elif (self.phase in (Phase.LANDING, Phase.BALANCE) and self.steps < self.sc.max_steps
              and self.trigger.fired(est, self.support_polygon(anchors))):
            # Landed with the CP still running out of the new polygon: the other foot steps
            # at once, from where the landing has got to.
            self._begin(est, anchors, q_measured, follow_up=True)
        step = self.step
        assert step is not None, "a step is under way in every phase but idle"
        step.t += dt
        step.dt = dt
        if step.knots is not None:
            return self._play(step, est, q_measured)
        if self.phase == Phase.SWING:
            legs, s = swing(step, self.geometry, est, anchors, q_measured, self._held_yaw(step, est.base_rotation),
                            self.config.rate_limit_rad_s)
            self._publish(step, Phase.SWING, s)
            if s >= 1.0:
                self.phase = Phase.LANDING
                self.trigger.clear()
                touch_down(step, self.geometry, est, q_measured, self._held_yaw(step, est.base_rotation))
            return legs, None
        if not step.flat:
            at, r = self.geometry.foot_now(step.swing_foot, est, q_measured)
            step.flat = self.geometry.is_flat(step.swing_foot, r, FLAT_RAD)
            if step.flat:  # down: the legs hold it where it came to rest, not where it touched
                step.feet_at[step.swing_foot] = np.array([at[0], at[1], step.stance_z])
        return self._land(step, est)

    def _begin(self, est: Estimate, anchors: np.ndarray, q_measured: np.ndarray, follow_up: bool = False) -> None:
        geo = self.geometry
        center = anchors.mean(axis=0)
        lateral = float(est.cp[1] - center[1])
        # Step with the foot on the side the CP went (or the left for a straight push); a
        # follow-up step with the foot that stood: it is the one behind.
        left, right = (0, 1) if geo.left_is_positive_y else (1, 0)
        if follow_up and self.step is not None:
            swing_foot = 1 - self.step.swing_foot
        else:
            swing_foot = left if lateral >= -1e-3 else right
        # The heading the legs hold the pelvis to, from the first step on (``yaw_hold``): a
        # target taken from the pelvis as it is lets the swing's twist turn it, tick by tick.
        yaw = self.step.yaw if follow_up and self.step is not None else yaw_of(est.base_rotation)
        # The profile: a step back is another motion than a step forward ([stepping.backward]).
        profile = self.sc.toward(back=runs_back(est.cp, center))
        start = anchors[swing_foot].copy()
        step = Step(profile=profile, swing_foot=swing_foot, stance_foot=1 - swing_foot, start=start,
                    target=start.copy(), q_leg=[q_measured[idx].copy() for idx in self.ik.joint_index], yaw=yaw)
        if profile.keyframes:
            # As far as the CP needs: between the soft rows' leg angles and the hard ones' by how
            # far the CP will be (keyframe_horizon_s on, on its rate) toward the step.
            step.q_from = np.array(step.q_leg)
            hard = self.keyframe_knots(profile, swing_foot)
            soft = (self.keyframe_knots(profile, swing_foot, soft=True) if profile.keyframes_soft
                    else np.array([self.rm.q_nominal[idx] for idx in self.ik.joint_index]))
            reach = profile.keyframes[-1][4]
            toward = math.copysign(1.0, reach) * self._cp_ahead(step, est, anchors, profile.keyframe_horizon_s)
            w = blend_weight(profile, toward)
            step.knots = soft + w * (hard - soft)
            soft_reach = profile.keyframes_soft[-1][4] if profile.keyframes_soft else 0.0
            heading = yaw_pitch(yaw_of(est.base_rotation), 0.0)[:2, :2]
            step.target = start + heading @ np.array([soft_reach + w * (reach - soft_reach), 0.0])
        self.step = step
        self.phase = Phase.SWING
        self.steps += 1

    def _held_yaw(self, step: Step, rot: np.ndarray) -> float:
        """The pelvis heading the legs aim for: the heading at the first step, or (``yaw_hold``
        below 1) part of the way to the heading it has now."""
        turned = math.remainder(yaw_of(rot) - step.yaw, math.tau)
        return step.yaw + (1.0 - step.profile.yaw_hold) * turned

    def _cp_ahead(self, step: Step, est: Estimate, anchors: np.ndarray, horizon_s: float) -> float:
        """How far ahead of the stance foot [m] (negative: behind) the CP will be this long from
        now on its rate (early in a push the CP is still over the foot, and only its rate tells
        a hard push from a soft one), within the profile's reach."""
        ahead = float(est.cp[0] + est.cp_rate[0] * horizon_s - anchors[step.stance_foot][0])
        return min(step.profile.max_forward_m, max(-step.profile.max_backward_m, ahead))

    def keyframe_knots(self, profile: SteppingConfig, swing: int, soft: bool = False) -> np.ndarray:
        """The leg angles (k, 2, 6) of a profile's keyframes (``soft``: its ``keyframes_soft``) for
        this swing foot (:func:`controller.stepping.keyframes.keyframe_knots`)."""
        rows = profile.keyframes_soft if soft else profile.keyframes
        return keyframe_knots(self.ik, self.rm.q_nominal, str(self.config.model_path), self.sc.legs, rows, swing)

    def _play(self, step: Step, est: Estimate, q_measured: np.ndarray) -> tuple[dict[int, np.ndarray],
                                                                             np.ndarray | None]:
        """A keyframed step: the swing for ``swing_time_s``, then the landing while the foot that
        stood may shuffle, until the last keyframe and that foot's sole flat; then that pose is
        the new nominal."""
        out, end = play(step)
        sc = step.profile
        if self.phase == Phase.SWING:
            self._publish(step, Phase.SWING, min(1.0, step.t / sc.swing_time_s))
            if step.t >= sc.swing_time_s:
                self.phase = Phase.LANDING
                step.flat = False
            return out, None
        self._publish(step, Phase.LANDING, min(1.0, step.t / end))
        if not step.flat:
            r = self.geometry.foot_now(step.stance_foot, est, q_measured)[1]
            step.flat = step.t >= end and self.geometry.is_flat(step.stance_foot, r, FLAT_RAD)
        if step.t < end or (not step.flat and step.t < end + sc.landing_s):
            return out, None
        self.phase = Phase.IDLE
        step.knots = None
        step.flat = True
        self.trigger.clear()
        self.rest_xy = est.com[:2].copy()
        return out, self._nominal_with_legs(step)

    def _land(self, step: Step, est: Estimate) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
        """Both feet where they came down and the pelvis brought over them; with ``landing_kp`` /
        ``landing_kd`` the legs keep balancing from touch-down on, until the next reset or step."""
        out, tau, cp_goal = land(step, self.geometry, est)
        if self.phase == Phase.BALANCE:
            return out, None
        self._publish(step, Phase.LANDING, tau)
        if tau < 1.0:
            return out, None
        self.trigger.clear()
        if balancing(step):
            self.phase = Phase.BALANCE
            self.plan = None
            self.rest_xy = cp_goal.copy()
        else:
            self.phase = Phase.IDLE
            self.rest_xy = est.com[:2].copy()  # the CP reference from here: where the CoM stands
        return out, self._nominal_with_legs(step)

    def _nominal_with_legs(self, step: Step) -> np.ndarray:
        """The nominal pose with both legs where the step left them: the new nominal."""
        q_new = np.array(self.rm.q_nominal, dtype=float)
        for f, idx in enumerate(self.ik.joint_index):
            q_new[idx] = step.q_leg[f]
        return q_new

    def _publish(self, step: Step, phase: Phase, progress: float) -> None:
        f = step.swing_foot
        self.plan = StepPlan(phase=phase, swing_foot=f, start_xy=step.start.copy(), target_xy=step.target.copy(),
                             foot_polygon=self.geometry.foot_outline[f] + step.target, progress=float(progress),
                             steps=self.steps)
