"""Robot configuration: the TOML file that tells pushlab how to balance a robot.

A configuration names the MuJoCo model, the joint groups the controller drives
in each plane (with the sign of every joint), the nominal pose, the feet, the
IMU site, where pushes land, and the gain bounds and defaults. It is validated
on load; every error names the key and what would be valid.

The model path in the file is relative to the file. It can be overridden at
run time (``--model``), which is how the ROBOTIS OP3 model in ``shared/`` is
used without copying it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.errors import ConfigError

PLANES = ("sagittal", "lateral")
"""Sagittal = x error drives pitch joints; lateral = y error drives roll joints."""

GROUPS_BY_PLANE = {
    "sagittal": ("ankle", "hip", "shoulder", "elbow"),
    "lateral": ("ankle", "hip", "shoulder"),
}

STRATEGIES = ("ankle", "hip", "arm")
"""Ankle = CoP control; hip and arm = CMP control through angular momentum (the paper's)."""

STEP = "step"
ALL_STRATEGIES = (*STRATEGIES, STEP)
"""The paper's strategies and ours: a step when the others cannot stop the robot."""

STRATEGY_OF_GROUP = {"ankle": "ankle", "hip": "hip", "shoulder": "arm", "elbow": "arm"}


@dataclass(frozen=True)
class JointGroup:
    """Joints driven together by one PD law (eq. 17-18).

    Attributes:
        plane: ``"sagittal"`` or ``"lateral"``.
        name: ``"ankle"``, ``"hip"``, ``"shoulder"`` or ``"elbow"``.
        joints: Joint names.
        signs: Per joint, +1 or -1: the direction in which a positive law
            output moves that joint so the CoP/CMP reduce the CP error.
        kp_default: Default proportional gain [rad/m].
        kd_default: Default derivative gain [rad*s/m].
        kp_max: Upper bound of kp [rad/m] (lower bound 0).
        kd_max: Upper bound of kd [rad*s/m] (lower bound 0).
    """

    plane: str
    name: str
    joints: tuple[str, ...]
    signs: tuple[float, ...]
    kp_default: float
    kd_default: float
    kp_max: float
    kd_max: float

    @property
    def key(self) -> str:
        """``"plane.name"``, e.g. ``"sagittal.hip"``: how the API names it."""
        return f"{self.plane}.{self.name}"

    @property
    def strategy(self) -> str:
        return STRATEGY_OF_GROUP[self.name]


@dataclass(frozen=True)
class SteppingConfig:
    """The stepping strategy's limits for one robot (``[stepping]`` in the robot TOML).

    Attributes:
        legs: Per foot (in ``feet.bodies`` order), the leg's joints from hip to ankle.
        swing_time_s: Lift-off to touch-down [s].
        step_height_m: Apex of the swing foot above the ground [m].
        max_forward_m, max_backward_m: Reach of the swing foot ahead of / behind the
            stance foot [m] (sole centre to sole centre).
        max_outward_m: How much wider than the standing stance a step may be [m].
        min_outward_m: How much wider it is at least [m].
        landing_s: After touch-down, the time to bring the pelvis over the new support
            polygon before the balance laws take over again [s].
        crouch_m: How far the stance leg lowers the pelvis during the swing [m] (0: the
            stance leg holds its angles).
        sink_m: How far the stance leg lets the pelvis sink below that planned height
            during the swing, without pushing it back up [m] (0: it holds the planned
            height). A pelvis carried forward and down by the push lowers the hips, and
            lower hips let the swing foot reach further ahead.
        lookahead_s: The step is triggered by the CP this far ahead on its current rate
            (a push still acting keeps the CP moving; waiting for it costs the step).
        lift_fraction: The swing foot reaches its apex this fraction into the swing.
        lower_fraction: It comes down over this last fraction of the swing.
        travel_start: Its travel along the floor starts this fraction into the swing (lift
            first: a foot still loaded drags on the floor).
        lead_s: The swing leg's joint targets run ahead of the planned angles by this many
            seconds of their rate (a position servo lags its target).
        lean_rad: During the swing the stance leg holds the pelvis pitched this far toward
            the step (negative: away from it).
        landing_mix: After touch-down the pelvis goes from over the middle of the feet (0)
            toward over the CP seen at touch-down (1), between the feet.
        landing_drop_m: And this much lower than at touch-down [m].
        max_steps: Steps it takes at most until the next reset.
        lateral_steps: Whether it steps for a CP that leaves the capture region sideways
            (``max_backward_m`` 0: it never steps back).
        landing_kp, landing_kd: From touch-down on, the legs move the pelvis against the CP
            error [m per m] and its rate [m*s per m] (the ankle strategy, for any stance);
            both 0: the landing pose is held, then the balance laws take the legs back.
        swing_pitch_rad: During the swing the sole turns this far about its own lateral axis,
            toe down on a step back (heel up), toe up on a step forward, and flat again at
            touch-down (0: the sole keeps its lift-off pitch). A lagging ankle otherwise
            leaves the trailing edge of the sole loaded on the floor.
        landing_lean_rad: From touch-down on, the legs hold the pelvis pitched this far toward
            the step (negative: away from it, over the foot that stood); 0: upright. After
            a step back the rear hip holds the torso against its own weight, and a
            2.5 N*m servo cannot hold it upright.
        trigger_pitch_rad: A step starts only while the pelvis leans less than this toward
            it (0: however far it leans). The hip extends 0.6 rad on surena_mini: a pelvis
            already pitched back with the push leaves the swing leg no reach behind, and a
            push that slow to trigger is one the ankle, hip and arms may still stand.
        trigger_margin_m: A step starts only once the looked-ahead CP is this far beyond the
            0-step capture region (0: as soon as it leaves it). A profile that looks far ahead
            to start early for hard pushes would otherwise step for soft ones that ankle, hip
            and arms stand.
        keyframes: A step played from keyframes instead of planned (empty: planned), one row
            of :data:`KEYFRAME_COLUMNS` each ``keyframe_s`` apart from the trigger on, all
            relative to the nominal pose with the stance foot where it stands: the pelvis moved
            toward the stance foot (``pelvis_in_m``) and up, rolled (positive: the stance-side
            hip up) and pitched (positive: forward), the swing foot moved forward and up and
            its sole pitched (positive: toe down). The leg angles come from the leg IK once,
            and are interpolated from the angles at the trigger; the swing foot is in the air
            for ``swing_time_s``, then the foot that stood may shuffle until the last row, and
            that pose becomes the new nominal. The OP3's steps, whose straight knees lift a
            foot too slowly for a planned swing, are such motions, found by search
            (``examples/free_step.py``, ``examples/search_keyframes.py``). A backward table
            without ``keyframes`` takes this table's, as it takes every key: ``[]`` there for a
            planned step back under a keyframed forward one.
        keyframe_s: The time between keyframes [s].
        keyframes_soft: The rows for the softest push that steps (empty: the nominal pose,
            so the motion is ``keyframes`` scaled), as many as ``keyframes``. A keyframed step
            goes as far as the CP needs: the CP ``keyframe_horizon_s`` ahead on its rate at the
            trigger, ``keyframe_soft_m`` or less toward the step from the stance foot, plays
            these; ``keyframe_hard_m`` or more plays ``keyframes``; between, a blend of the two
            sets' leg angles (``keyframe_hard_m`` not above ``keyframe_soft_m``: always
            ``keyframes``).
        keyframe_horizon_s, keyframe_soft_m, keyframe_hard_m: As above [s, m, m].
        backward: The profile for steps back (``[stepping.backward]``: these same keys over
            this table's), or None: this one profile serves both ways. A backward push
            tips the robot over its heels, where the hip extends least; its step is another
            motion than a step forward.
    """

    legs: tuple[tuple[str, ...], ...]
    swing_time_s: float = 0.2
    step_height_m: float = 0.02
    max_forward_m: float = 0.12
    max_backward_m: float = 0.10
    max_outward_m: float = 0.05
    landing_s: float = 0.3
    lookahead_s: float = 0.1
    crouch_m: float = 0.0
    sink_m: float = 0.0
    min_outward_m: float = 0.0
    lift_fraction: float = 0.5
    lower_fraction: float = 0.5
    travel_start: float = 0.0
    lead_s: float = 0.0
    lean_rad: float = 0.0
    landing_mix: float = 0.0
    landing_drop_m: float = 0.0
    landing_kp: float = 0.0
    yaw_hold: float = 1.0
    landing_kd: float = 0.0
    swing_pitch_rad: float = 0.0
    landing_lean_rad: float = 0.0
    trigger_pitch_rad: float = 0.0
    max_steps: int = 100
    lateral_steps: bool = True
    trigger_margin_m: float = 0.0
    keyframes: tuple[tuple[float, ...], ...] = ()
    keyframe_s: float = 0.08
    keyframes_soft: tuple[tuple[float, ...], ...] = ()
    keyframe_horizon_s: float = 0.3
    keyframe_soft_m: float = 0.0
    keyframe_hard_m: float = 0.0
    backward: SteppingConfig | None = None

    def toward(self, back: bool) -> SteppingConfig:
        """The profile for a step back (``back``) or forward (and sideways)."""
        return self.backward if back and self.backward is not None else self


@dataclass(frozen=True)
class RobotConfig:
    """A validated robot configuration. Build it with :func:`load_robot_config`."""

    name: str
    model_path: Path
    config_path: Path | None
    joints: tuple[str, ...]
    nominal: Mapping[str, float]
    groups: tuple[JointGroup, ...]
    foot_bodies: tuple[str, ...]
    sole_geoms: tuple[str, ...]
    imu_site: str
    push_body: str
    push_site: str | None
    push_point: tuple[float, float, float] | None = None
    control_period_s: float = 0.01
    physics_dt_s: float = 0.002
    rate_limit_rad_s: float = 6.0
    cp_rate_filter_hz: float = 10.0
    com_vel_filter_hz: float = 25.0
    cp_ref_offset_xy: tuple[float, float] = (0.0, 0.0)
    fall_tilt_rad: float = math.radians(45.0)
    fall_on_hardware: str = "torque_off"
    priority_start_m: float = 0.04
    priority_full_m: float = 0.01
    settle_radius_m: float = 0.02
    feet_tolerance_m: float = 0.01
    description: str = ""
    stepping: SteppingConfig | None = None
    stepping_path: Path | None = None  # the --stepping file over the robot's own, if any
    extra: Mapping[str, Any] = field(default_factory=dict)

    def group(self, key: str) -> JointGroup:
        for g in self.groups:
            if g.key == key:
                return g
        raise ConfigError(f"unknown joint group {key!r}; valid: {', '.join(self.group_keys)}")

    @property
    def group_keys(self) -> tuple[str, ...]:
        return tuple(g.key for g in self.groups)

    def nominal_vector(self) -> list[float]:
        """Nominal pose [rad] in joint order; joints not named are at 0."""
        return [float(self.nominal.get(j, 0.0)) for j in self.joints]

    def with_model(self, model_path: str | Path) -> RobotConfig:
        """The same configuration on another model file (``--model``)."""
        from dataclasses import replace

        path = Path(model_path).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"model file not found: {path}")
        return replace(self, model_path=path)


_TOP_KEYS = {
    "name", "description", "model", "joints", "control", "estimator", "imu", "push",
    "feet", "fall", "recovery", "nominal", "groups", "dynamixel", "priority", "stepping",
}


def _need(table: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise ConfigError(f"{where}: missing key {key!r}")
    value = table[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ConfigError(f"{where}.{key}: expected {names}, got {type(value).__name__} {value!r}")
    return value


def _num(table: Mapping[str, Any], key: str, where: str, default: float | None = None,
         lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> float:
    if key not in table and default is not None:
        return float(default)
    value = float(_need(table, key, (int, float), where))
    bad_lo = value <= lo if lo_open else value < lo
    if not math.isfinite(value) or bad_lo or value > hi:
        bracket = "(" if lo_open else "["
        raise ConfigError(f"{where}.{key} = {value} is outside {bracket}{lo}, {hi}]")
    return value


def _int(table: Mapping[str, Any], key: str, where: str, default: int, lo: int, hi: int) -> int:
    value = _num(table, key, where, default, lo=lo, hi=hi)
    if value != int(value):
        raise ConfigError(f"{where}.{key} = {value} is not a whole number")
    return int(value)


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))}; valid: {', '.join(sorted(allowed))}"
        )


def parse_robot_config(data: Mapping[str, Any], *, base_dir: Path, config_path: Path | None = None,
                       model_override: str | Path | None = None, stepping_where: str | None = None) -> RobotConfig:
    """Validate a parsed TOML table into a :class:`RobotConfig` (``stepping_where``: what errors
    in its ``[stepping]`` table name, when they came from another file)."""
    where = str(config_path) if config_path else "robot config"
    _check_keys(data, _TOP_KEYS, where)
    name = _need(data, "name", str, where)

    if model_override is not None:
        model_path = Path(model_override).expanduser().resolve()
    elif "model" not in data:
        raise ConfigError(
            f"{where}: robot {name!r} ships no model; give one with --model PATH "
            "(for the OP3: --model ../shared/robots/robotis_op3/scene.xml)"
        )
    else:
        model_path = (base_dir / _need(data, "model", str, where)).resolve()
    if not model_path.is_file():
        raise ConfigError(f"{where}: model file not found: {model_path}")

    joints = tuple(_need(data, "joints", list, where))
    if not joints or not all(isinstance(j, str) for j in joints):
        raise ConfigError(f"{where}.joints: expected a non-empty list of joint names")
    if len(set(joints)) != len(joints):
        raise ConfigError(f"{where}.joints: duplicate joint names")

    control = data.get("control", {})
    _check_keys(control, {"period_s", "physics_dt_s", "rate_limit_rad_s", "cp_rate_filter_hz",
                          "cp_ref_offset_xy"}, f"{where}.control")
    period = _num(control, "period_s", f"{where}.control", 0.01, lo=0.0, hi=0.1, lo_open=True)
    physics_dt = _num(control, "physics_dt_s", f"{where}.control", 0.002, lo=0.0005, hi=0.002)
    ratio = period / physics_dt
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"{where}.control: period_s {period} must be a whole multiple of physics_dt_s {physics_dt}"
        )
    offset = control.get("cp_ref_offset_xy", [0.0, 0.0])
    if not (isinstance(offset, list) and len(offset) == 2):
        raise ConfigError(f"{where}.control.cp_ref_offset_xy: expected [x, y] in metres")

    estimator = data.get("estimator", {})
    _check_keys(estimator, {"com_vel_filter_hz"}, f"{where}.estimator")

    imu = _need(data, "imu", dict, where)
    _check_keys(imu, {"site"}, f"{where}.imu")
    push = _need(data, "push", dict, where)
    _check_keys(push, {"body", "site", "point"}, f"{where}.push")
    point = push.get("point")
    if point is not None and not (isinstance(point, list) and len(point) == 3
                                  and all(isinstance(v, (int, float)) and math.isfinite(v) for v in point)):
        raise ConfigError(f"{where}.push.point: expected [x, y, z] in the push body's frame [m]")
    if point is not None and "site" in push:
        raise ConfigError(f"{where}.push: give a site or a point, not both")
    feet = _need(data, "feet", dict, where)
    _check_keys(feet, {"bodies", "soles"}, f"{where}.feet")
    foot_bodies = tuple(_need(feet, "bodies", list, f"{where}.feet"))
    if not foot_bodies:
        raise ConfigError(f"{where}.feet.bodies: name the foot bodies")
    # Sole geoms may be named; where a model leaves them unnamed, the box geoms of the
    # foot bodies are the soles (resolved against the model by controller.model).
    soles = tuple(feet.get("soles", []))

    fall = data.get("fall", {})
    _check_keys(fall, {"tilt_deg", "on_hardware"}, f"{where}.fall")
    on_hardware = fall.get("on_hardware", "torque_off")
    if on_hardware not in ("torque_off", "safe_pose"):
        raise ConfigError(f"{where}.fall.on_hardware: 'torque_off' or 'safe_pose', got {on_hardware!r}")
    recovery = data.get("recovery", {})
    _check_keys(recovery, {"settle_radius_m", "feet_tolerance_m"}, f"{where}.recovery")

    priority = data.get("priority", {})
    _check_keys(priority, {"start_m", "full_m"}, f"{where}.priority")

    nominal = dict(data.get("nominal", {}))
    for j, v in nominal.items():
        if j not in joints:
            raise ConfigError(f"{where}.nominal: {j!r} is not in joints")
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.nominal.{j}: expected a finite angle in rad")

    groups: list[JointGroup] = []
    raw_groups = _need(data, "groups", dict, where)
    _check_keys(raw_groups, set(PLANES), f"{where}.groups")
    for plane, table in raw_groups.items():
        _check_keys(table, set(GROUPS_BY_PLANE[plane]), f"{where}.groups.{plane}")
        for gname in GROUPS_BY_PLANE[plane]:  # fixed order: ankle, hip, shoulder, elbow
            if gname not in table:
                continue
            g = table[gname]
            gw = f"{where}.groups.{plane}.{gname}"
            _check_keys(g, {"joints", "kp", "kd", "kp_max", "kd_max"}, gw)
            gj = _need(g, "joints", dict, gw)
            if not gj:
                raise ConfigError(f"{gw}.joints: name at least one joint")
            for j, s in gj.items():
                if j not in joints:
                    raise ConfigError(f"{gw}.joints: {j!r} is not in joints")
                if s not in (1, -1):
                    raise ConfigError(f"{gw}.joints.{j}: sign must be 1 or -1, got {s!r}")
            kp_max = _num(g, "kp_max", gw, lo=0.0, lo_open=True)
            kd_max = _num(g, "kd_max", gw, lo=0.0, lo_open=True)
            groups.append(JointGroup(
                plane=plane, name=gname, joints=tuple(gj), signs=tuple(float(s) for s in gj.values()),
                kp_default=_num(g, "kp", gw, lo=0.0, hi=kp_max),
                kd_default=_num(g, "kd", gw, lo=0.0, hi=kd_max),
                kp_max=kp_max, kd_max=kd_max,
            ))
    if not groups:
        raise ConfigError(f"{where}.groups: define at least one joint group")

    return RobotConfig(
        name=name,
        description=str(data.get("description", "")),
        model_path=model_path,
        config_path=config_path,
        joints=joints,
        nominal=nominal,
        groups=tuple(groups),
        foot_bodies=foot_bodies,
        sole_geoms=soles,
        imu_site=_need(imu, "site", str, f"{where}.imu"),
        push_body=_need(push, "body", str, f"{where}.push"),
        push_site=push.get("site"),
        push_point=tuple(float(v) for v in point) if point is not None else None,
        control_period_s=period,
        physics_dt_s=physics_dt,
        rate_limit_rad_s=_num(control, "rate_limit_rad_s", f"{where}.control", 6.0, lo=0.0, lo_open=True),
        cp_rate_filter_hz=_num(control, "cp_rate_filter_hz", f"{where}.control", 10.0, lo=0.0,
                               lo_open=True),
        com_vel_filter_hz=_num(estimator, "com_vel_filter_hz", f"{where}.estimator", 25.0, lo=0.0,
                               lo_open=True),
        cp_ref_offset_xy=(float(offset[0]), float(offset[1])),
        fall_tilt_rad=math.radians(_num(fall, "tilt_deg", f"{where}.fall", 45.0, lo=1.0, hi=90.0)),
        fall_on_hardware=on_hardware,
        priority_start_m=_num(priority, "start_m", f"{where}.priority", 0.04, lo=0.0, hi=0.2),
        priority_full_m=_num(priority, "full_m", f"{where}.priority", 0.01, lo=0.0, hi=0.2),
        settle_radius_m=_num(recovery, "settle_radius_m", f"{where}.recovery", 0.02, lo=0.0,
                             lo_open=True),
        feet_tolerance_m=_num(recovery, "feet_tolerance_m", f"{where}.recovery", 0.01, lo=0.0,
                              lo_open=True),
        stepping=_stepping(data.get("stepping"), joints, foot_bodies, stepping_where or f"{where}.stepping"),
        extra={k: data[k] for k in ("dynamixel",) if k in data},
    )


KEYFRAME_COLUMNS = ("pelvis_in_m", "pelvis_up_m", "pelvis_roll_rad", "pelvis_pitch_rad",
                    "swing_forward_m", "swing_up_m", "swing_pitch_rad")
"""The columns of a ``keyframes`` row (:class:`SteppingConfig`)."""
KEYFRAME_BOUNDS = (0.15, 0.15, 1.0, 1.0, 0.4, 0.15, 1.0)
"""The largest magnitude of each column of a ``keyframes`` row."""
_MAX_KEYFRAMES = 20


def _keyframes(table: Mapping[str, Any], key: str, where: str, default: tuple[tuple[float, ...], ...]
               ) -> tuple[tuple[float, ...], ...]:
    if key not in table:
        return default
    rows = _need(table, key, list, where)
    if len(rows) > _MAX_KEYFRAMES:
        raise ConfigError(f"{where}.{key}: at most {_MAX_KEYFRAMES} rows, got {len(rows)}")
    out = []
    for i, row in enumerate(rows):
        if (not isinstance(row, list) or len(row) != len(KEYFRAME_COLUMNS)
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in row)):
            raise ConfigError(f"{where}.{key}[{i}]: {len(KEYFRAME_COLUMNS)} numbers, "
                              f"{', '.join(KEYFRAME_COLUMNS)}")
        for v, bound, name in zip(row, KEYFRAME_BOUNDS, KEYFRAME_COLUMNS, strict=True):
            if not math.isfinite(v) or abs(v) > bound:
                raise ConfigError(f"{where}.{key}[{i}]: {name} = {v} is outside [-{bound}, {bound}]")
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def _check_keyframes(sc: SteppingConfig, where: str) -> None:
    if sc.keyframes_soft and len(sc.keyframes_soft) != len(sc.keyframes):
        raise ConfigError(f"{where}.keyframes_soft: as many rows as keyframes ({len(sc.keyframes)}), "
                          f"got {len(sc.keyframes_soft)}")


# [stepping] numbers: key -> (default, low, high). A [stepping.backward] table takes these
# too, less the ones that are not a step's motion.
_STEPPING_NUMBERS = {
    "swing_time_s": (0.2, 0.08, 1.0), "step_height_m": (0.02, 0.005, 0.1),
    "max_forward_m": (0.12, 0.0, 0.5), "max_backward_m": (0.10, 0.0, 0.5),
    "max_outward_m": (0.05, 0.0, 0.3), "landing_s": (0.3, 0.05, 2.0), "lookahead_s": (0.1, 0.0, 0.5),
    "crouch_m": (0.0, 0.0, 0.15), "sink_m": (0.0, 0.0, 0.15), "min_outward_m": (0.0, 0.0, 0.3),
    "lift_fraction": (0.5, 0.05, 0.95), "lower_fraction": (0.5, 0.05, 0.95), "travel_start": (0.0, 0.0, 0.8),
    "lead_s": (0.0, 0.0, 0.1), "lean_rad": (0.0, -0.5, 0.5), "landing_mix": (0.0, 0.0, 1.0),
    "landing_drop_m": (0.0, 0.0, 0.1), "landing_kp": (0.0, 0.0, 10.0), "landing_kd": (0.0, 0.0, 2.0),
    "yaw_hold": (1.0, 0.0, 1.0), "swing_pitch_rad": (0.0, -0.6, 0.6),
    "landing_lean_rad": (0.0, -0.8, 0.8), "trigger_pitch_rad": (0.0, 0.0, 1.5),
    "keyframe_s": (0.08, 0.02, 0.3), "keyframe_horizon_s": (0.3, 0.0, 1.0), "keyframe_soft_m": (0.0, 0.0, 0.5),
    "keyframe_hard_m": (0.0, 0.0, 0.5), "trigger_margin_m": (0.0, 0.0, 0.3),
}
_BACKWARD_NUMBERS = tuple(k for k in _STEPPING_NUMBERS if k != "max_forward_m")


def _stepping(table: Mapping[str, Any] | None, joints: tuple[str, ...], feet: tuple[str, ...],
              where: str) -> SteppingConfig | None:
    if table is None:
        return None
    _check_keys(table, {"legs", "max_steps", "lateral_steps", "backward", "keyframes", "keyframes_soft",
                        *_STEPPING_NUMBERS}, where)
    legs = _need(table, "legs", list, where)
    if len(legs) != len(feet) or len(feet) != 2:
        raise ConfigError(f"{where}.legs: one joint list per foot ({len(feet)} feet), got {len(legs)}; "
                          "stepping needs two feet")
    seen: set[str] = set()
    for i, leg in enumerate(legs):
        if not isinstance(leg, list) or len(leg) != 6 or not all(isinstance(j, str) for j in leg):
            raise ConfigError(f"{where}.legs[{i}]: six joint names, hip to ankle")
        for j in leg:
            if j not in joints:
                raise ConfigError(f"{where}.legs[{i}]: {j!r} is not in joints")
            if j in seen:
                raise ConfigError(f"{where}.legs: {j!r} is in both legs")
            seen.add(j)
    out = SteppingConfig(
        legs=tuple(tuple(leg) for leg in legs),
        **{k: _num(table, k, where, d, lo=lo, hi=hi) for k, (d, lo, hi) in _STEPPING_NUMBERS.items()},
        max_steps=_int(table, "max_steps", where, 100, lo=1, hi=100),
        lateral_steps=bool(_need(table, "lateral_steps", bool, where)) if "lateral_steps" in table else True,
        keyframes=_keyframes(table, "keyframes", where, ()),
        keyframes_soft=_keyframes(table, "keyframes_soft", where, ()),
    )
    _check_outward(out, where)
    _check_keyframes(out, where)
    if "backward" not in table:
        return out
    back_where = f"{where}.backward"
    back_table = _need(table, "backward", dict, where)
    _check_keys(back_table, {"keyframes", "keyframes_soft", *_BACKWARD_NUMBERS}, back_where)
    back = dataclasses.replace(out, **{k: _num(back_table, k, back_where, getattr(out, k), lo=_STEPPING_NUMBERS[k][1],
                                                 hi=_STEPPING_NUMBERS[k][2]) for k in _BACKWARD_NUMBERS},
                               keyframes=_keyframes(back_table, "keyframes", back_where, out.keyframes),
                               keyframes_soft=_keyframes(back_table, "keyframes_soft", back_where, out.keyframes_soft))
    if back.max_backward_m <= 0.0:
        raise ConfigError(f"{back_where}.max_backward_m: a backward profile needs a reach back above 0")
    _check_outward(back, back_where)
    _check_keyframes(back, back_where)
    return dataclasses.replace(out, backward=back)


def _check_outward(sc: SteppingConfig, where: str) -> None:
    if sc.min_outward_m > sc.max_outward_m:
        raise ConfigError(f"{where}.min_outward_m ({sc.min_outward_m}) is more than max_outward_m "
                          f"({sc.max_outward_m})")


def load_robot_config(path: str | Path, *, model: str | Path | None = None,
                      stepping: str | Path | None = None) -> RobotConfig:
    """Load and validate a robot configuration TOML file.

    Args:
        path: The TOML file.
        model: Optional model file that replaces the one the file names.
        stepping: Optional TOML file of stepping values over the robot's own (see
            :func:`overlay_stepping`).
    """
    path = Path(path).expanduser().resolve()
    data = _read_toml(path, "robot config")
    stepping_where = None
    if stepping is not None:
        stepping = Path(stepping).expanduser().resolve()
        data = {**data, "stepping": overlay_stepping(data.get("stepping"), _read_toml(stepping, "stepping file"),
                                                     str(stepping), str(path))}
        stepping_where = f"{stepping}: stepping"
    config = parse_robot_config(data, base_dir=path.parent, config_path=path, model_override=model,
                                stepping_where=stepping_where)
    return config if stepping is None else dataclasses.replace(config, stepping_path=stepping)


def overlay_stepping(own: Mapping[str, Any] | None, overlay: Mapping[str, Any], where: str,
                     robot_where: str) -> dict:
    """A robot's ``[stepping]`` table with a stepping file's over it, key by key.

    The file holds a ``[stepping]`` table, a ``[stepping.backward]`` one, or both; its keys
    replace the robot's (those of ``[stepping.backward]`` the robot's backward ones), and
    the result is validated as the robot's own would be. Profiles that work in the
    simulation but are not ones to run on the real robot live in such a file
    (``robots/surena_mini/stepping-sim.toml``), and ``--stepping FILE`` loads it."""
    _check_keys(overlay, {"stepping"}, where)
    table = _need(overlay, "stepping", dict, where)
    if own is None:
        raise ConfigError(f"{where}: robot config {robot_where} has no [stepping] table to apply it to")
    merged = {**own, **{k: v for k, v in table.items() if k != "backward"}}
    if "backward" in table:
        back = _need(table, "backward", dict, f"{where}: stepping")
        own_back = own.get("backward", {})
        merged["backward"] = {**(own_back if isinstance(own_back, dict) else {}), **back}
    return merged


def _read_toml(path: Path, what: str) -> dict:
    if not path.is_file():
        raise ConfigError(f"{what} not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
