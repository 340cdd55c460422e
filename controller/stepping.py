"""The stepping strategy: when the ankle, hip and arms cannot stop the robot, take a step.

The paper names stepping as its future work; this is ours, in the same spirit
(the capture point decides, the joints are position controlled, the robot has
encoders and an IMU):

* **When**: the estimated CP, ``lookahead_s`` ahead on its rate, leaves the
  0-step capture region (the support polygon grown by what the hip and arm
  flywheels can add in that plane, :func:`controller.limits.capture_limits`),
  two ticks in a row; only in the directions the robot's ``[stepping]`` table
  allows (``max_backward_m`` 0: never back; ``lateral_steps``).
* **Where**: the LIPM says the CP runs away from the CoP as
  ``xi(t) = p + (xi0 - p) exp(omega t)``; with the CoP ``p`` on the stance
  foot's edge nearest the CP, the swing foot's sole centre goes where the CP
  will be at touch-down, clamped to the leg's reach. Re-planned every tick
  during the first half of the swing, while the push may still act.
* **How**: the swing foot follows a path laid out in the world from where it
  is at lift-off (up first, then across, then down, the sole as it was); every
  tick its leg's six angles come from a damped least-squares IK on the robot
  model's own kinematics (mujoco as a kinematics library), seen from where the
  estimator puts the pelvis, and run ``lead_s`` ahead of their rate (a
  position servo lags). The stance leg keeps its foot where it is and holds the
  pelvis upright (``lean_rad``) at a planned height (``crouch_m`` below where it
  stood, or up to ``sink_m`` lower where the push has carried it down) and heading
  (``yaw_hold``): targets taken from the pose as it is would let a loaded leg sag
  without bound and the swing's twist turn the pelvis, tick by tick.
* **After**: both feet stay where they came down; the legs bring the upright pelvis
  (pitched by ``landing_lean_rad``) between them (``landing_mix`` of the way toward
  over the CP seen at touch-down, as high as both legs reach) and, with ``landing_kp`` /
  ``landing_kd``, keep balancing: the CP error moves the pelvis against it,
  the ankle strategy in Cartesian form, which holds for feet apart as for feet
  together. The new polygon and a CP reference over it become the balance
  controller's; the arms keep their laws throughout. With ``max_steps`` above 1
  the other foot steps too when the CP still leaves the new capture region.

A profile with ``keyframes`` (both of the OP3's) plays a searched motion instead of planning
one: every ``keyframe_s`` a pelvis pose and a swing foot pose relative to the stance foot,
turned into leg angles by the same IK (once per process), interpolated from the angles at
the trigger, and blended toward a softer set of rows (or the nominal pose) when the CP,
looked ahead on its rate, needs less than the full motion. On straight knees a planned
swing cannot get a foot off the floor in time; a motion that moves the pelvis and both feet
together can. After the swing the foot that stood may shuffle (it is then the foot the
estimator does not hold the frame by) until the last row, whose pose becomes the nominal.

The estimator holds its frame by the stance foot during the swing and re-anchors
the landed foot once its sole is down flat (:attr:`Stepper.unanchored_foot`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from controller.config import RobotConfig, SteppingConfig
from controller.errors import ConfigError
from controller.estimator import Estimate
from controller.model import RobotModel, convex_hull_xy, signed_distance_to_polygon


@dataclass(frozen=True)
class StepPlan:
    """What the stepper is doing, for plots and the dashboard (world frame, metres).

    Attributes:
        phase: ``"swing"`` or ``"landing"``.
        swing_foot: Index into the configuration's feet.
        start_xy: Where the swing foot's sole centre lifted off, (2,).
        target_xy: Where it is going (or went), (2,).
        foot_polygon: Outline of the swing foot's sole at the target, (4, 2).
        progress: 0..1 through the phase.
        steps: Steps taken since the last reset, this one included.
    """

    phase: str
    swing_foot: int
    start_xy: np.ndarray
    target_xy: np.ndarray
    foot_polygon: np.ndarray
    progress: float
    steps: int


class LegIK:
    """Damped least-squares IK of one leg's six joints for a foot pose in the pelvis frame.

    Runs on its own ``MjData`` with the floating base at the origin, unrotated.
    """

    def __init__(self, rm: RobotModel, legs: tuple[tuple[str, ...], ...], damping: float = 0.01) -> None:
        self.rm = rm
        m = rm.model
        self.m = m
        self.d = mujoco.MjData(m)
        qpos = rm.standing_pose().qpos.copy()
        a = rm.root_qpos_adr
        qpos[a:a + 3] = 0.0
        qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
        self.d.qpos[:] = qpos
        joints = list(rm.config.joints)
        self.joint_index = [np.array([joints.index(j) for j in leg]) for leg in legs]
        self._qpos_adr = [rm.qpos_adr[idx] for idx in self.joint_index]
        self._dof = [rm.dof_adr[idx] for idx in self.joint_index]
        self._lo = [rm.q_min[idx].copy() for idx in self.joint_index]
        self._hi = [rm.q_max[idx].copy() for idx in self.joint_index]
        self.foot_body = [int(b) for b in rm.foot_body_ids]
        self._knee_sign: list[float] = []
        # The knee (4th joint, hip to ankle) bends only the human way, which is the sign that
        # moves the ankle backwards: no solution through the straight knee into hyperextension.
        for f, idx in enumerate(self.joint_index):
            q0 = rm.q_nominal[idx]
            bent = q0.copy()
            bent[3] += 0.1
            backwards = self.foot_pose(f, bent)[0][0] < self.foot_pose(f, q0)[0][0]
            if backwards:
                self._lo[f][3] = max(self._lo[f][3], 0.0)
            else:
                self._hi[f][3] = min(self._hi[f][3], 0.0)
            self._knee_sign.append(1.0 if backwards else -1.0)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._damping2 = damping * damping

    def foot_pose(self, foot: int, q_leg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Foot body position (3,) and rotation (3, 3) in the pelvis frame for these angles."""
        self.d.qpos[self._qpos_adr[foot]] = q_leg
        mujoco.mj_kinematics(self.m, self.d)
        b = self.foot_body[foot]
        return self.d.xpos[b].copy(), self.d.xmat[b].reshape(3, 3).copy()

    def solve(self, foot: int, q_leg: np.ndarray, p_target: np.ndarray, r_target: np.ndarray, *,
              iterations: int = 6, tolerance: float = 2e-4) -> tuple[np.ndarray, float]:
        """Joint angles (6,) bringing the foot to ``p_target``/``r_target`` (pelvis frame), from
        ``q_leg``; and the remaining error norm (position [m] + orientation [rad])."""
        m, d, b = self.m, self.d, self.foot_body[foot]
        q = np.minimum(np.maximum(np.asarray(q_leg, dtype=float), self._lo[foot]), self._hi[foot])
        # A straight knee is a singularity: there the knee moves the foot only along the leg's
        # normal, the way it may not bend, so the solver would keep it straight. Start from a
        # knee bent a little its own way (the OP3 stands on straight knees).
        if abs(q[3]) < _KNEE_START_RAD:
            q[3] = self._knee_sign[foot] * _KNEE_START_RAD
        dof = self._dof[foot]
        err = np.inf
        for _ in range(iterations):
            d.qpos[self._qpos_adr[foot]] = q
            mujoco.mj_kinematics(m, d)
            r = d.xmat[b].reshape(3, 3)
            e = np.empty(6)
            e[:3] = p_target - d.xpos[b]
            e[3:] = 0.5 * (np.cross(r[:, 0], r_target[:, 0]) + np.cross(r[:, 1], r_target[:, 1])
                           + np.cross(r[:, 2], r_target[:, 2]))
            err = float(np.linalg.norm(e))
            if err < tolerance:
                break
            mujoco.mj_comPos(m, d)  # the Jacobians need cdof
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, b)
            jac = np.vstack([self._jacp[:, dof], self._jacr[:, dof]])
            dq = np.linalg.solve(jac.T @ jac + self._damping2 * np.eye(6), jac.T @ e)
            biggest = float(np.abs(dq).max())
            if biggest > _MAX_IK_STEP_RAD:  # far from reach: creep, do not jump
                dq *= _MAX_IK_STEP_RAD / biggest
            q = np.minimum(np.maximum(q + dq, self._lo[foot]), self._hi[foot])
        return q, err


_MAX_IK_STEP_RAD = 0.2
_KNEE_START_RAD = 0.05
_REACH_SHARE = 0.97  # of the leg's full stretch, for swing goals and the landed pelvis
_FLAT_RAD = 0.05  # a landed sole tilted less than this is down flat
_MAX_BALANCE_SHIFT_M = 0.04  # how far the landed pelvis moves off its path against the CP error
_KNOT_CACHE: dict[tuple, np.ndarray] = {}  # keyframes' leg angles, by model, rows and foot
_KNOT_CACHE_SIZE = 512  # a search makes new rows for every candidate


def min_jerk(s: float) -> float:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s clamped to [0, 1]."""
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def ramp(a: float, b: float, s: float) -> float:
    """0 until ``s`` reaches ``a``, then minimum-jerk to 1 at ``b``."""
    if b <= a:
        return 1.0 if s >= a else 0.0
    return min_jerk((s - a) / (b - a))


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _runs_back(cp: np.ndarray, center: np.ndarray) -> bool:
    """Whether a CP is behind this centre: a step for it takes the backward profile."""
    return float(cp[0] - center[0]) < 0.0


def _yaw_of(r: np.ndarray) -> float:
    return math.atan2(r[1, 0], r[0, 0])


def _yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """The rotation with this yaw, no roll, and this pitch (about the yawed y axis)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    return np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])


class Stepper:
    """Decides on, plans and executes recovery steps; one per :class:`BalanceController`.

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
        self.p: SteppingConfig = self.sc  # the profile of the step under way (forward or backward)
        self.rm = rm
        self.ik = LegIK(rm, self.sc.legs)
        self.margins = np.asarray(margins_xy, dtype=float)
        stand = rm.standing_pose()
        m = rm.model
        d = mujoco.MjData(m)
        d.qpos[:] = stand.qpos
        mujoco.mj_kinematics(m, d)
        corners = rm.sole_corners_world_flat(d)
        corner_foot = np.repeat(rm.sole_foot, 8)
        self._sole_center0 = np.array([corners[corner_foot == f, :2].mean(axis=0) for f in range(2)])
        # Per foot: sole corner xy relative to its sole centre (flat, unrotated), and the foot
        # body's pose relative to the sole centre on the ground.
        self._foot_outline = [convex_hull_xy(corners[corner_foot == f, :2]) - self._sole_center0[f]
                              for f in range(2)]
        root = rm.root_body
        self._pelvis0 = d.xpos[root].copy()  # standing pelvis, feet centred on the origin
        self._body_offset = [d.xpos[b] - np.array([*self._sole_center0[f], 0.0])
                             for f, b in enumerate(self.ik.foot_body)]
        self._body_rot = [d.xmat[b].reshape(3, 3).copy() for b in self.ik.foot_body]
        # Per foot: the rotation from its body frame to its sole's (flat when standing).
        self._flat_from_body = [r.T for r in self._body_rot]
        self._stance_width = float(abs(self._sole_center0[0, 1] - self._sole_center0[1, 1]))
        self._left_is_positive_y = self._sole_center0[0, 1] > self._sole_center0[1, 1]
        # Leg length, hip pitch to ankle pitch at full stretch; per leg the hip pitch axis'
        # anchor in the upright pelvis frame and the ankle pitch anchor from the foot body.
        self._leg_reach = self._max_leg_length(d)
        self._reach = _REACH_SHARE * self._leg_reach  # with the knee still bent a little
        self._hip_in_pelvis, self._ankle_from_foot = [], []
        for f, idx in enumerate(self.ik.joint_index):
            jids = self.rm.joint_ids[idx]
            self._hip_in_pelvis.append(d.xanchor[jids[2]] - self._pelvis0)
            self._ankle_from_foot.append(d.xanchor[jids[4]] - d.xpos[self.ik.foot_body[f]])
        # Where the CoM stands relative to the pelvis, horizontally, in the nominal pose.
        self._com_from_pelvis = stand.com[:2] - self._pelvis0[:2]
        # How high the pelvis stands above each foot body, upright at the nominal pose.
        self._stand_height = [float(self._pelvis0[2] - d.xpos[b][2]) for b in self.ik.foot_body]
        for profile in {id(p): p for p in (self.sc, self.sc.toward(back=True))}.values():
            for foot in (0, 1) if profile.keyframes else ():  # solved now, not in the tick that steps
                self.keyframe_knots(profile, foot)
                if profile.keyframes_soft:
                    self.keyframe_knots(profile, foot, soft=True)
        self.reset()

    def _max_leg_length(self, d: mujoco.MjData) -> float:
        lengths = []
        for idx in self.ik.joint_index:
            jids = self.rm.joint_ids[idx]
            anchors = d.xanchor[jids]
            # Hip (first three joints share a point or nearly), knee (4th), ankle (5th).
            hip, knee, ankle = anchors[2], anchors[3], anchors[4]
            lengths.append(float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)))
        return min(lengths)

    @property
    def swing_foot(self) -> int | None:
        """The foot in the air (or on its way), while a step is under way."""
        return self._swing_foot if self.phase != "idle" else None

    @property
    def unanchored_foot(self) -> int | None:
        """The foot the estimator must not hold the frame by: the swing foot in the air, and
        after touch-down until its sole is flat (a foot set down heel first, or still
        sliding, is not yet where it will stand)."""
        if self.phase == "swing" or (self.phase == "landing" and not self._flat):
            # After a keyframed step's swing, the foot that stood is the one that may shuffle.
            return self._stance_foot if self._knots is not None and self.phase == "landing" else self._swing_foot
        return None

    def reset(self) -> None:
        self._swing_foot = 0
        self._stance_foot = 1
        self._knots: np.ndarray | None = None
        self._flat = True
        self.phase = "idle"
        self.plan: StepPlan | None = None
        self.steps = 0
        self.p = self.sc
        self._outside_ticks = 0
        self._t = 0.0
        self._dt = 0.01
        self.rest_xy: np.ndarray | None = None

    # -- the capture region --------------------------------------------------------------------

    def support_polygon(self, anchors: np.ndarray) -> np.ndarray:
        """The double-support polygon with both feet flat at these sole centres, (k, 2)."""
        return convex_hull_xy(np.vstack([self._foot_outline[f] + anchors[f] for f in range(2)]))

    def capture_region(self, polygon: np.ndarray) -> np.ndarray:
        """The 0-step capture region: the polygon grown by the flywheel margins (per axis), (k, 2)."""
        rel = polygon - polygon.mean(axis=0)
        return polygon + np.sign(rel) * self.margins  # each vertex out by the margin of each axis

    def outside_region(self, cp: np.ndarray, polygon: np.ndarray) -> float:
        """How far [m] the CP is beyond the 0-step capture region (negative: inside, or gone
        a way this robot does not step)."""
        d = signed_distance_to_polygon(cp, polygon)
        if d <= 0.0:
            return d
        if not self._steps_toward(cp, polygon):
            return -d
        direction = cp - polygon.mean(axis=0)
        n = float(np.linalg.norm(direction))
        u = direction / n if n > 1e-9 else np.array([1.0, 0.0])
        margin = abs(u[0]) * self.margins[0] + abs(u[1]) * self.margins[1]
        return d - margin

    def _steps_toward(self, cp: np.ndarray, polygon: np.ndarray) -> bool:
        """Whether this robot steps for a CP gone that way: not back with ``max_backward_m`` 0,
        not sideways (more across than along) without ``lateral_steps``."""
        center = polygon.mean(axis=0)
        away = cp - center
        if abs(away[1]) > abs(away[0]):
            return self.sc.lateral_steps
        return not _runs_back(cp, center) or self.sc.toward(back=True).max_backward_m > 0.0

    # -- the step ------------------------------------------------------------------------------

    def update(self, est: Estimate, anchors: np.ndarray, polygon: np.ndarray, q_base: np.ndarray,
               dt: float, q_measured: np.ndarray | None = None) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
        """One tick. ``q_base`` is the nominal pose, ``q_measured`` the joint angles read this
        tick (``q_base`` when not given). Returns the leg joint targets to impose
        {foot: (6,)} (empty when idle) and, when a step has just finished, the new nominal
        pose (else None)."""
        if q_measured is None:
            q_measured = q_base
        if self.phase == "idle":
            if self.steps >= self.sc.max_steps or not self._triggered(est, polygon):
                return {}, None
            self._begin(est, anchors, q_measured)
        elif (self.phase in ("landing", "balance") and self.steps < self.sc.max_steps
              and self._triggered(est, self.support_polygon(anchors))):
            # Landed with the CP still running out of the new polygon: the other foot steps
            # at once, from where the landing has got to.
            self._begin(est, anchors, q_measured, follow_up=True)
        self._t += dt
        self._dt = dt
        if self._knots is not None:
            return self._play(est, q_measured)
        if self.phase == "swing":
            return self._swing(est, anchors, q_measured), None
        if not self._flat:
            at, r = self._foot_now(self._swing_foot, est, q_measured)
            self._flat = float((r @ self._flat_from_body[self._swing_foot])[2, 2]) > math.cos(_FLAT_RAD)
            if self._flat:  # down: the legs hold it where it came to rest, not where it touched
                self._feet_at[self._swing_foot] = np.array([at[0], at[1], self._stance_z])
        return self._land(est)

    def _triggered(self, est: Estimate, polygon: np.ndarray) -> bool:
        """The CP, ``lookahead_s`` ahead on its rate, out of the 0-step capture region of this
        polygon two ticks in a row, and (``trigger_pitch_rad``) the pelvis not leaning far toward
        the step already."""
        back = _runs_back(est.cp, polygon.mean(axis=0))
        profile = self.sc.toward(back)
        predicted = est.cp + est.cp_rate * profile.lookahead_s
        beyond = self.outside_region(predicted, polygon) > profile.trigger_margin_m
        self._outside_ticks = self._outside_ticks + 1 if beyond else 0
        if profile.trigger_pitch_rad > 0.0:
            r = est.base_rotation
            lean = (-1.0 if back else 1.0) * math.atan2(-r[2, 0], r[2, 2])  # toward the step
            if lean > profile.trigger_pitch_rad:
                return False
        return self._outside_ticks >= 2

    def _begin(self, est: Estimate, anchors: np.ndarray, q_measured: np.ndarray, follow_up: bool = False) -> None:
        center = anchors.mean(axis=0)
        lateral = float(est.cp[1] - center[1])
        # Step with the foot on the side the CP went (or the left for a straight push); a
        # follow-up step with the foot that stood: it is the one behind.
        left, right = (0, 1) if self._left_is_positive_y else (1, 0)
        if follow_up:
            self._swing_foot = 1 - self._swing_foot
        else:
            self._swing_foot = left if lateral >= -1e-3 else right
        self._stance_foot = 1 - self._swing_foot
        # The profile: a step back is another motion than a step forward ([stepping.backward]).
        self.p = self.sc.toward(back=_runs_back(est.cp, center))
        self._start = anchors[self._swing_foot].copy()
        self._target = self._start.copy()
        self._q_leg = [q_measured[idx].copy() for idx in self.ik.joint_index]
        # The heading the legs hold the pelvis to, from the first step on (``yaw_hold``): a
        # target taken from the pelvis as it is lets the swing's twist turn it, tick by tick.
        if not follow_up:
            self._yaw = _yaw_of(est.base_rotation)
        self._lift_from = None  # the swing foot's pose as the swing starts
        self._q_plan = None
        self._knots = None
        if self.p.keyframes:
            # As far as the CP needs: between the soft rows' leg angles and the hard ones' by
            # how far the CP will be (keyframe_horizon_s on, on its rate) toward the step.
            self._q_from = np.array(self._q_leg)
            hard = self.keyframe_knots(self.p, self._swing_foot)
            soft = (self.keyframe_knots(self.p, self._swing_foot, soft=True) if self.p.keyframes_soft
                    else np.array([self.rm.q_nominal[idx] for idx in self.ik.joint_index]))
            reach = self.p.keyframes[-1][4]
            toward = math.copysign(1.0, reach) * self._cp_ahead(est, anchors, self.p.keyframe_horizon_s)
            lo, hi = self.p.keyframe_soft_m, self.p.keyframe_hard_m
            w = 1.0 if hi <= lo else min(1.0, max(0.0, (toward - lo) / (hi - lo)))
            self._knots = soft + w * (hard - soft)
            soft_reach = self.p.keyframes_soft[-1][4] if self.p.keyframes_soft else 0.0
            heading = _yaw_pitch(_yaw_of(est.base_rotation), 0.0)[:2, :2]
            self._target = self._start + heading @ np.array([soft_reach + w * (reach - soft_reach), 0.0])
        self.phase = "swing"
        self._t = 0.0
        self.steps += 1

    def _held_yaw(self, rot: np.ndarray) -> float:
        """The pelvis heading the legs aim for: the heading at the first step, or (``yaw_hold``
        below 1) part of the way to the heading it has now."""
        turned = math.remainder(_yaw_of(rot) - self._yaw, math.tau)
        return self._yaw + (1.0 - self.p.yaw_hold) * turned

    def _step_sign(self) -> float:
        """+1 for a step forward (or across), -1 for a step back."""
        return 1.0 if self._target[0] >= self._start[0] else -1.0

    def _foot_now(self, foot: int, est: Estimate, q_measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where a foot body is (the estimate's frame) and how it is turned, from the encoders."""
        rel, r = self.ik.foot_pose(foot, q_measured[self.ik.joint_index[foot]])
        return est.base_rotation @ rel + est.base_position, est.base_rotation @ r

    def _cp_ahead(self, est: Estimate, anchors: np.ndarray, horizon_s: float) -> float:
        """How far ahead of the stance foot [m] (negative: behind) the CP will be this long from
        now on its rate (as the trigger looks ahead: early in a push the CP is still over the
        foot, and only its rate tells a hard push from a soft one), within the profile's reach."""
        ahead = float(est.cp[0] + est.cp_rate[0] * horizon_s - anchors[self._stance_foot][0])
        return min(self.p.max_forward_m, max(-self.p.max_backward_m, ahead))

    def _plan_target(self, est: Estimate, anchors: np.ndarray) -> np.ndarray:
        """Where the CP will be at touch-down, clamped to the swing leg's reach."""
        sc = self.p
        stance = anchors[self._stance_foot]
        outline = self._foot_outline[self._stance_foot] + stance
        lo, hi = outline.min(axis=0), outline.max(axis=0)
        p = np.minimum(np.maximum(est.cp, lo), hi)  # the CoP at the stance foot's edge
        remaining = max(0.0, sc.swing_time_s - self._t)
        xi = p + (est.cp - p) * math.exp(est.omega * remaining)
        # Relative to the stance foot: forward/back reach, and a stance no narrower than
        # standing and at most max_outward_m wider.
        side = 1.0 if (self._swing_foot == 0) == self._left_is_positive_y else -1.0
        dx = min(sc.max_forward_m, max(-sc.max_backward_m, float(xi[0] - stance[0])))
        width = min(self._stance_width + sc.max_outward_m,
                    max(self._stance_width + sc.min_outward_m, side * float(xi[1] - stance[1])))
        return np.array([stance[0] + dx, stance[1] + side * width])

    def _swing(self, est: Estimate, anchors: np.ndarray, q_measured: np.ndarray) -> dict[int, np.ndarray]:
        """The swing foot on a path in the world, from where it is at lift-off: up first, then
        across, then down onto the floor, the sole as it was; its leg's angles from the IK seen
        from where the estimator puts the pelvis now, ahead by ``lead_s`` of their rate. The
        stance foot stays where it is while its leg turns the pelvis upright (``lean_rad``
        toward the step), lowered by ``crouch_m``."""
        sc = self.p
        f = self._swing_foot
        stance = self._stance_foot
        if self._lift_from is None:
            self._lift_from, self._sole_rot = self._foot_now(f, est, q_measured)
            self._stance_z = float(self._foot_now(stance, est, q_measured)[0][2])
            self._height_at_liftoff = min(self._stand_height[stance],
                                          float(est.base_position[2]) - self._stance_z)
        tau = self._t / sc.swing_time_s
        if tau < 0.5:
            self._target = self._plan_target(est, anchors)
        s = min(1.0, tau)
        pelvis, rot = est.base_position, est.base_rotation
        down = ramp(1.0 - sc.lower_fraction, 1.0, s)
        height = sc.step_height_m * min(ramp(0.0, sc.lift_fraction, s), 1.0 - down) - 0.004 * s
        across = self._target + self._body_offset[f][:2] - self._lift_from[:2]
        goal = self._lift_from + np.array([across[0] * ramp(sc.travel_start, 1.0, s), across[1] * min_jerk(s),
                                           height])
        goal = self._within_reach(f, goal, pelvis, rot)
        sole = self._sole_rot
        if sc.swing_pitch_rad:
            # Toe down on the way back (heel up), toe up on the way forward, flat again at
            # touch-down: a lagging ankle leaves the trailing edge of the sole on the floor.
            a = -self._step_sign() * sc.swing_pitch_rad * min(ramp(0.0, sc.lift_fraction, s), 1.0 - down)
            sole = _axis_rotation(sole[:, 1], a) @ sole
        q_plan, _ = self.ik.solve(f, self._q_leg[f] if self._q_plan is None else self._q_plan, rot.T @ (goal - pelvis),
                                  rot.T @ sole, iterations=10)
        # The lead runs on the planned rate, no faster than a servo turns: a re-planned target
        # makes the IK jump, and a lead on the jump would be a spike past the joint limits.
        rate = self.config.rate_limit_rad_s
        lead = 0.0 if self._q_plan is None or s >= 1.0 else sc.lead_s * np.clip(
            (q_plan - self._q_plan) / self._dt, -rate, rate)
        self._q_plan = q_plan
        self._q_leg[f] = q_plan + lead
        upright = _yaw_pitch(self._held_yaw(rot), self._step_sign() * sc.lean_rad)
        # Horizontally the stance foot stays where it is under the pelvis (the body rolls over
        # it); vertically the pelvis is held at a planned height, not where the loaded leg
        # has sagged to (a target taken from the sagged pose would let it sag on, tick by tick).
        at = self._foot_now(stance, est, q_measured)[0] - pelvis
        planned = -(self._height_at_liftoff - sc.crouch_m * min_jerk(s))
        # Sunk below the plan (the push carries the pelvis forward and down): up to sink_m of
        # it is let be, not pushed back up; lower hips let the swing foot reach further.
        at[2] = planned + min(max(float(at[2]) - planned, 0.0), sc.sink_m)
        self._q_leg[stance], _ = self.ik.solve(stance, self._q_leg[stance], upright.T @ at,
                                               upright.T @ self._sole_rot, iterations=10)
        self._publish("swing", s)
        if s >= 1.0:
            self._touchdown(est, q_measured)
        return {f: self._q_leg[f], stance: self._q_leg[stance]}

    def keyframe_knots(self, profile: SteppingConfig, swing: int, soft: bool = False) -> np.ndarray:
        """The leg angles (k, 2, 6) of a profile's keyframes (``soft``: its ``keyframes_soft``) for
        this swing foot: from the leg IK on the nominal pose, the stance foot kept where it is.
        Solved once per model, rows and foot in a process (0.23 s for the OP3's two profiles,
        and a push test builds a stepper each time)."""
        rows = profile.keyframes_soft if soft else profile.keyframes
        key = (str(self.config.model_path), self.rm.q_nominal.tobytes(), self.sc.legs, rows, swing)
        cached = _KNOT_CACHE.get(key)
        if cached is not None:
            return cached
        stance = 1 - swing
        q_leg = [self.rm.q_nominal[idx].copy() for idx in self.ik.joint_index]
        feet = [self.ik.foot_pose(f, q_leg[f]) for f in (0, 1)]
        side = 1.0 if feet[stance][0][1] > feet[swing][0][1] else -1.0  # +1: the stance foot at +y
        knots = []
        for dy, dz, roll, pitch, dx, up, toe in rows:
            rot = _axis_rotation(np.array([1.0, 0.0, 0.0]), side * roll) @ _axis_rotation(np.array([0.0, 1.0, 0.0]),
                                                                                         pitch)
            pelvis = np.array([0.0, side * dy, dz])
            for f, goal, sole in ((stance, feet[stance][0], feet[stance][1]),
                                  (swing, feet[swing][0] + np.array([dx, 0.0, up]),
                                   _axis_rotation(np.array([0.0, 1.0, 0.0]), toe) @ feet[swing][1])):
                q_leg[f], _ = self.ik.solve(f, q_leg[f], rot.T @ (goal - pelvis), rot.T @ sole, iterations=30)
            knots.append(np.array([q.copy() for q in q_leg]))
        out = np.array(knots)
        out.flags.writeable = False  # shared by every stepper of the process
        if len(_KNOT_CACHE) >= _KNOT_CACHE_SIZE:
            del _KNOT_CACHE[next(iter(_KNOT_CACHE))]  # the oldest
        _KNOT_CACHE[key] = out
        return out

    def _play(self, est: Estimate, q_measured: np.ndarray) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
        """A keyframed step: the leg angles interpolated from those at the trigger through the
        keyframes; the swing for ``swing_time_s``, then the landing while the foot that stood
        may shuffle, until the last keyframe and that foot's sole flat; then that pose is the
        new nominal."""
        sc = self.p
        knots = self._knots
        u = self._t / sc.keyframe_s
        i = int(u)
        if i >= len(knots):
            q = knots[-1].copy()
        else:
            a = self._q_from if i == 0 else knots[i - 1]
            q = a + (u - i) * (knots[i] - a)
        self._q_leg = [q[0], q[1]]
        out = {0: q[0], 1: q[1]}
        end = len(knots) * sc.keyframe_s
        if self.phase == "swing":
            self._publish("swing", min(1.0, self._t / sc.swing_time_s))
            if self._t >= sc.swing_time_s:
                self.phase = "landing"
                self._flat = False
            return out, None
        self._publish("landing", min(1.0, self._t / end))
        if not self._flat:
            r = self._foot_now(self._stance_foot, est, q_measured)[1]
            self._flat = self._t >= end and float((r @ self._flat_from_body[self._stance_foot])[2, 2]) > math.cos(_FLAT_RAD)
        if self._t < end or (not self._flat and self._t < end + sc.landing_s):
            return out, None
        self.phase = "idle"
        self._knots = None
        self._flat = True
        self._outside_ticks = 0
        self.rest_xy = est.com[:2].copy()
        q_new = np.array(self.rm.q_nominal, dtype=float)
        for f, idx in enumerate(self.ik.joint_index):
            q_new[idx] = self._q_leg[f]
        return out, q_new

    def _within_reach(self, foot: int, goal: np.ndarray, pelvis: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """The swing goal (foot body, world) moved along the floor toward under the hip until
        the leg reaches it with the knee still bent a little: a pelvis carried on by the push
        leaves a foot that has not yet travelled behind, out of reach, where the IK has no
        answer and a best effort throws the leg about."""
        hip = pelvis + rot @ self._hip_in_pelvis[foot]
        ankle = goal + self._ankle_from_foot[foot]
        reach = self._reach
        dz = float(hip[2] - ankle[2])
        if abs(dz) >= reach:
            return goal
        across = ankle[:2] - hip[:2]
        n = float(np.linalg.norm(across))
        most = math.sqrt(reach * reach - dz * dz)
        if n <= most:
            return goal
        out = goal.copy()
        out[:2] -= across * (1.0 - most / n)
        return out

    def _touchdown(self, est: Estimate, q_measured: np.ndarray) -> None:
        self.phase = "landing"
        self._flat = False
        self._t = 0.0
        self._outside_ticks = 0
        self._pelvis_from = est.base_position.copy()
        self._feet_at = [self._foot_now(f, est, q_measured)[0] for f in (0, 1)]
        for at in self._feet_at:
            at[2] = self._stance_z  # both on the floor, as the stance foot stood
        self._cp_touchdown = est.cp.copy()
        self._upright = _yaw_pitch(self._held_yaw(est.base_rotation), self._step_sign() * self.p.landing_lean_rad)

    def _land(self, est: Estimate) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
        """Both feet where they came down; the pelvis, upright, to between them: over their
        middle across the step, ``landing_mix`` of the way toward over the CP seen at
        touch-down along it, ``landing_drop_m`` lower. With ``landing_kp``/``landing_kd`` the
        legs then keep balancing: the CP error moves the pelvis against it (the ankle
        strategy in Cartesian form, which holds for feet apart as well as together), from
        touch-down on and after the landing time, until the next reset or step."""
        sc = self.p
        tau = min(1.0, self._t / sc.landing_s)
        s = min_jerk(tau)
        a, b = self._feet_at
        mid = 0.5 * (a + b)
        x = min(max(mid[0] + sc.landing_mix * (self._cp_touchdown[0] - mid[0]), min(a[0], b[0])), max(a[0], b[0]))
        goal = np.array([x, mid[1], self._landing_height(np.array([x, mid[1]])) - sc.landing_drop_m])
        pelvis = self._pelvis_from + (goal - self._pelvis_from) * s
        balancing = sc.landing_kp > 0.0 or sc.landing_kd > 0.0
        cp_goal = goal[:2] + self._com_from_pelvis
        if balancing:
            push = -(sc.landing_kp * (est.cp - cp_goal) + sc.landing_kd * est.cp_rate)
            pelvis = pelvis.copy()
            pelvis[:2] += np.clip(push, -_MAX_BALANCE_SHIFT_M, _MAX_BALANCE_SHIFT_M)
        out = {}
        for f in range(2):
            target = self._upright.T @ (self._feet_at[f] - pelvis)
            self._q_leg[f], _ = self.ik.solve(f, self._q_leg[f], target, self._upright.T @ self._sole_rot, iterations=10)
            out[f] = self._q_leg[f]
        if self.phase == "balance":
            return out, None
        self._publish("landing", tau)
        if tau < 1.0:
            return out, None
        self._outside_ticks = 0
        if balancing:
            self.phase = "balance"
            self.plan = None
            self.rest_xy = cp_goal.copy()
        else:
            self.phase = "idle"
            self.rest_xy = est.com[:2].copy()  # the CP reference from here: where the CoM stands
        q_new = np.array(self.rm.q_nominal, dtype=float)
        for f, idx in enumerate(self.ik.joint_index):
            q_new[idx] = self._q_leg[f]
        return out, q_new

    def _landing_height(self, pelvis_xy: np.ndarray) -> float:
        """The pelvis height (the estimate's frame) over the landed feet: as standing, or as high as
        both legs reach from an upright pelvis at ``pelvis_xy`` with the knees still bent a little."""
        z = self._stance_z + min(self._stand_height)
        for f in range(2):
            ankle = self._feet_at[f] + self._ankle_from_foot[f]
            hip_xy = pelvis_xy + self._upright[:2, :] @ self._hip_in_pelvis[f]
            across = float(np.linalg.norm(hip_xy - ankle[:2]))
            reach = self._reach
            if across < reach:
                z = min(z, float(ankle[2]) + math.sqrt(reach * reach - across * across) - self._hip_in_pelvis[f][2])
        return z

    def _publish(self, phase: str, progress: float) -> None:
        f = self._swing_foot
        self.plan = StepPlan(phase=phase, swing_foot=f, start_xy=self._start.copy(), target_xy=self._target.copy(),
                             foot_polygon=self._foot_outline[f] + self._target, progress=float(progress),
                             steps=self.steps)
