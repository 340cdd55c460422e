"""The paper's push-recovery controller: CP error through PD laws into joint targets.

Per joint group ``g`` and plane (eq. 17-18)::

    theta_g = theta_g_nominal + s_g * (kp_g * e + kd_g * e_dot)

with ``e = xi_ref - xi`` (x for the sagittal pitch groups, y for the lateral
roll groups) and ``e_dot`` its filtered rate. The ankle groups are the ankle
strategy (CoP control); hip, shoulder and elbow are the hip and arm strategies
(CMP control through angular momentum). Outputs are clamped to the joint
limits and rate-limited before they leave the controller.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType

import numpy as np

from controller import kernels
from controller.config import ALL_STRATEGIES, STEP, STRATEGIES, RobotConfig
from controller.errors import ConfigError, SafetyError
from controller.estimator import Estimate, Estimator
from controller.gains import Gains
from controller.kernels import as_f64
from controller.limits import capture_limits
from controller.model import RobotModel, signed_distance_to_polygon
from controller.sensors import SensorCheck
from controller.stepping import Stepper, StepPlan
from controller.types import Command, Observation


@dataclass(frozen=True)
class Priority:
    """Strategy priority (the paper's future work): the ankle strategy alone while the CP is
    well inside the support polygon; the hip and arm strategies blended in as it nears the edge.

    The blend weight of hip and arm is 0 while the CP is at least ``start_m`` inside the
    standing support polygon, 1 once it is ``full_m`` or less inside (or outside), linear between.
    """

    enabled: bool = False
    start_m: float = 0.04
    full_m: float = 0.01

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_m) and math.isfinite(self.full_m)
                and 0.0 <= self.full_m < self.start_m <= 0.2):
            raise ConfigError(f"priority: need 0 <= full_m < start_m <= 0.2 m, got full_m={self.full_m}, "
                              f"start_m={self.start_m}")

    def weight(self, inside_m: float) -> float:
        if not self.enabled:
            return 1.0
        return float(min(1.0, max(0.0, (self.start_m - inside_m) / (self.start_m - self.full_m))))


def parse_strategies(strategies: Iterable[str] | str) -> frozenset[str]:
    """``"ankle,hip"`` or an iterable of names -> a validated set."""
    if isinstance(strategies, str):
        strategies = [s.strip() for s in strategies.split(",") if s.strip()]
    out = frozenset(strategies)
    unknown = out - set(ALL_STRATEGIES)
    if unknown:
        raise ConfigError(f"unknown strategy {', '.join(sorted(unknown))}; valid: {', '.join(ALL_STRATEGIES)}")
    return out


class CommandLimiter:
    """Clamps joint targets to the joint limits and to a per-tick rate limit.

    Every command that reaches a backend goes through one of these.

    Args:
        q_min, q_max: Joint limits [rad], (n,).
        max_step: Largest change of a target per tick [rad], scalar or (n,).
    """

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, max_step: float | np.ndarray) -> None:
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.max_step = np.broadcast_to(np.asarray(max_step, dtype=float), self.q_min.shape).copy()
        self._zeros = np.zeros_like(self.q_min)
        self._last: np.ndarray | None = None

    def reset(self, q: np.ndarray) -> None:
        """Start rate limiting from ``q`` (the measured or nominal pose)."""
        self._last = np.clip(np.asarray(q, dtype=float), self.q_min, self.q_max)

    def __call__(self, q_target: np.ndarray) -> np.ndarray:
        last = self._last
        finite, q = kernels.limit(as_f64(q_target), self.q_min, self.q_max, self._zeros if last is None else last,
                                  self.max_step, last is not None)
        if not finite:
            raise SafetyError("refusing a joint target that is not finite")
        self._last = q
        return q


@dataclass(frozen=True)
class ControlStep:
    """One tick of the controller: the command and what is worth plotting.

    Attributes:
        command: Joint targets after limits.
        estimate: The estimator's output (the last good one while ``fault`` is set; None when
            no reading was good yet).
        cp_ref: CP reference xi_ref [m], (2,).
        error: e = xi_ref - xi [m], (2,).
        error_rate: Filtered e_dot [m/s], (2,).
        group_u: The laws' outputs kp*e + kd*e_dot [rad] (0 when off), one per group in the
            configuration's order, (n_groups,).
        group_keys: The groups' keys, in that order.
        fault: What was wrong with the observation (the command then holds), else None.
        blend: Weight of the hip and arm strategies under strategy priority (1 without it).
        step: The step under way (stepping strategy), else None.
        support_polygon: The support polygon the laws balance on: standing, or the new
            one after a step [m], (k, 2).
    """

    command: Command
    estimate: Estimate | None
    cp_ref: np.ndarray
    error: np.ndarray
    error_rate: np.ndarray
    group_u: np.ndarray
    group_keys: tuple[str, ...]
    fault: str | None = None
    blend: float = 1.0
    step: StepPlan | None = None
    support_polygon: np.ndarray | None = None

    @cached_property
    def group_output(self) -> MappingProxyType:
        """Per group key, the law's output [rad] (made when first asked)."""
        return MappingProxyType(dict(zip(self.group_keys, self.group_u.tolist(), strict=True)))


class BalanceController:
    """Observation in, joint targets out.

    Args:
        config: The robot configuration.
        gains: Initial gains (the configuration's defaults when omitted).
        strategies: Enabled strategies, a subset of ``ankle, hip, arm``.
        enabled: With the controller off, the nominal pose is held.
        robot_model: A bound model to share; built from ``config`` when omitted.
    """

    def __init__(self, config: RobotConfig, gains: Gains | None = None,
                 strategies: Iterable[str] | str = STRATEGIES, enabled: bool = True,
                 robot_model: RobotModel | None = None) -> None:
        self.config = config
        self.rm = robot_model if robot_model is not None else RobotModel(config)
        self.estimator = Estimator(config, self.rm)
        self.gains = gains if gains is not None else Gains.defaults(config)
        self.strategies = parse_strategies(strategies)
        self.enabled = enabled
        self.priority = Priority(enabled=False, start_m=config.priority_start_m, full_m=config.priority_full_m)
        standing = self.rm.standing_pose()
        self.cp_ref = standing.feet_center_xy + np.asarray(config.cp_ref_offset_xy)
        self._stand_polygon = standing.support_polygon
        self._cp_ref_stand = self.cp_ref.copy()
        self._stepper: Stepper | None = None  # built when stepping is first enabled
        self._region_cache: tuple[np.ndarray, np.ndarray] | None = None
        self.limiter = CommandLimiter(self.rm.q_min, self.rm.q_max,
                                      config.rate_limit_rad_s * config.control_period_s)
        self._plane_axis = {"sagittal": 0, "lateral": 1}
        self._groups = [(g.key, self._plane_axis[g.plane], g.strategy, self.rm.group_joint_index[g.key],
                         np.array(g.signs)) for g in config.groups]
        # The laws of all groups at once: outputs u (n_groups,) = kp * e[axis] + kd * e_dot[axis],
        # joint offsets = S @ u with S the groups' joints and signs, (n_joints, n_groups).
        self._group_keys = tuple(g.key for g in config.groups)
        self._group_axis = np.array([self._plane_axis[g.plane] for g in config.groups])
        self._group_is_ankle = np.array([g.strategy == "ankle" for g in config.groups])
        self._group_is_arm = np.array([g.strategy == "arm" for g in config.groups], dtype=float)
        self._group_strategy = [g.strategy for g in config.groups]
        self._sign_matrix = np.zeros((self.rm.n_joints, len(config.groups)))
        for col, (_key, _axis, _strategy, idx, signs) in enumerate(self._groups):
            self._sign_matrix[idx, col] = signs
        self._law_cache: tuple | None = None
        # A joint cannot move more than its speed limit allows in a tick; three times that,
        # plus encoder noise, is a jump no real joint makes.
        self.sensors = SensorCheck(self.rm.n_joints, 3 * config.rate_limit_rad_s * config.control_period_s + 0.05)
        self.reset()

    def reset(self, q_measured: np.ndarray | None = None) -> None:
        """Forget filter state; rate limiting restarts from ``q_measured`` (or nominal)."""
        self.estimator.reset()
        self.sensors.reset()
        self._last: ControlStep | None = None
        self._fault_ticks = 0
        self.limiter.reset(self.rm.q_nominal if q_measured is None else q_measured)
        # After steps the feet stand elsewhere: back to the standing pose and polygon.
        self._q_base = self.rm.q_nominal.copy()
        self.cp_ref = self._cp_ref_stand.copy()
        self._polygon = self._stand_polygon
        if self._stepper is not None:
            self._stepper.reset()

    def capture_region(self) -> np.ndarray | None:
        """The 0-step capture region around the polygon the laws balance on: where the CP may
        go before only a step can stop the robot (None on a robot without ``[stepping]``)."""
        stepper = self.stepper
        if stepper is None:
            return None
        cached = self._region_cache
        if cached is None or cached[0] is not self._polygon:
            cached = self._region_cache = (self._polygon, stepper.capture_region(self._polygon))
        return cached[1]

    @property
    def steps_taken(self) -> int:
        """Steps the stepping strategy took since the last reset (0 if it never ran; the
        planner is not built to say so)."""
        return self._stepper.steps if self._stepper is not None else 0

    @property
    def stepper(self) -> Stepper | None:
        """The stepping strategy's planner (None on a robot without ``[stepping]``)."""
        if self._stepper is None and self.config.stepping is not None:
            lim = capture_limits(self.config, self.rm)
            margin = {plane: sum(v.margin_m for k, v in {**lim.hip, **lim.arm}.items() if k.startswith(plane))
                      for plane in ("sagittal", "lateral")}
            self._stepper = Stepper(self.config, self.rm, (margin["sagittal"], margin["lateral"]))
        return self._stepper

    def step(self, obs: Observation) -> ControlStep:
        fault = self.sensors(obs)
        if fault is not None:
            return self._hold(fault)
        est = self.estimator.update(obs)
        cp, rate = est.cp, est.cp_rate
        if not math.isfinite(cp[0] + cp[1] + rate[0] + rate[1]):  # finite exactly when all four are
            return self._hold("the estimate is not finite")
        self._fault_ticks = 0
        priority = self.priority
        blend = 1.0
        if priority.enabled:
            blend = priority.weight(-signed_distance_to_polygon(est.cp, self._polygon))
        kp, kd, on = self._law_vectors()
        scale = on if blend == 1.0 else np.where(self._group_is_ankle, on, on * blend)
        error, error_rate, u, target = kernels.laws(kp, kd, scale, self._group_axis, self.cp_ref, cp, rate,
                                                    self._q_base, self._sign_matrix)
        legs: dict[int, np.ndarray] = {}
        plan = None
        stepper = self.stepper if self.enabled and STEP in self.strategies else None
        if stepper is not None:
            legs, new_base = stepper.update(est, self.estimator.foot_anchors, self._polygon, self._q_base,
                                            self.config.control_period_s, obs.q)
            # The estimator trusts the planner's contact schedule: the swinging foot is no anchor.
            self.estimator.swing_foot = stepper.unanchored_foot
            plan = stepper.plan if legs else None
            if legs:  # the legs are the step's; the arms keep balancing
                u = u * self._group_is_arm
            if new_base is not None:
                self._q_base = new_base
                anchors = self.estimator.foot_anchors
                self._polygon = stepper.support_polygon(anchors)
                rest = stepper.rest_xy if stepper.rest_xy is not None else anchors.mean(axis=0)
                self.cp_ref = rest + np.asarray(self.config.cp_ref_offset_xy)
            if legs or new_base is not None:
                target = self._q_base + self._sign_matrix @ u
            for foot, q_leg in legs.items():
                target[stepper.ik.joint_index[foot]] = q_leg
        q = self.limiter(target)
        self._last = ControlStep(
            command=Command(q_target=q),
            estimate=est,
            cp_ref=self.cp_ref,
            error=error,
            error_rate=error_rate,
            group_u=u,
            group_keys=self._group_keys,
            blend=blend,
            step=plan,
            support_polygon=self._polygon,
        )
        return self._last

    def _law_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """kp, kd and on/off (1/0) per group, rebuilt only when the gains, the strategies or
        the enable flag change (each is replaced whole, never edited: identity tells)."""
        gains, strategies, enabled = self.gains, self.strategies, self.enabled  # one read each
        cache = self._law_cache
        if cache is None or cache[0] is not gains or cache[1] is not strategies or cache[2] != enabled:
            kp = np.array([gains[k].kp for k in self._group_keys])
            kd = np.array([gains[k].kd for k in self._group_keys])
            on = np.array([1.0 if enabled and s in strategies else 0.0 for s in self._group_strategy])
            cache = self._law_cache = (gains, strategies, enabled, kp, kd, on)
        return cache[3], cache[4], cache[5]

    def _hold(self, fault: str) -> ControlStep:
        """Bad sensor data: hold the last safe command; after half a second, go to the nominal
        pose (rate-limited). Never a target computed from bad numbers."""
        self._fault_ticks += 1
        last = self._last
        if last is None or self._fault_ticks * self.config.control_period_s > 0.5:
            q = self.limiter(self._q_base)
        else:
            q = self.limiter(last.command.q_target)
        zero = np.zeros(len(self._group_keys))
        if last is None:
            return ControlStep(command=Command(q), estimate=None, cp_ref=self.cp_ref.copy(), error=np.zeros(2),
                               error_rate=np.zeros(2), group_u=zero, group_keys=self._group_keys, fault=fault)
        return ControlStep(command=Command(q), estimate=last.estimate, cp_ref=last.cp_ref, error=last.error,
                           error_rate=last.error_rate, group_u=zero, group_keys=self._group_keys,
                           fault=fault)
