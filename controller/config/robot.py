"""Robot configuration: the TOML file that tells pushlab how to balance a robot.

A configuration names the MuJoCo model, the joint groups the controller drives
in each plane (with the sign of every joint), the nominal pose, the feet, the
IMU site, where pushes land, and the gain bounds and defaults. It is validated
on load; every error names the key and what would be valid.

The model path in the file is relative to the file. It can be overridden at
run time (``--model``), which is how a model from MuJoCo Menagerie is used without
copying it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config.fields import check_keys, need, number, read_toml
from controller.config.stepping import SteppingConfig, overlay_stepping, parse_stepping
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

    def with_signs_flipped(self, key: str, flip: int = -1) -> RobotConfig:
        """The same configuration with every sign of group ``key`` times ``flip`` (+1: unchanged)."""
        self.group(key)
        return dataclasses.replace(self, groups=tuple(
            dataclasses.replace(g, signs=tuple(flip * s for s in g.signs)) if g.key == key else g for g in self.groups))

    def with_model(self, model_path: str | Path) -> RobotConfig:
        """The same configuration on another model file (``--model``)."""
        path = Path(model_path).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"model file not found: {path}")
        return dataclasses.replace(self, model_path=path)


_TOP_KEYS = {
    "name", "description", "model", "joints", "control", "estimator", "imu", "push",
    "feet", "fall", "recovery", "nominal", "groups", "dynamixel", "priority", "stepping",
}


def parse_robot_config(data: Mapping[str, Any], *, base_dir: Path, config_path: Path | None = None,
                       model_override: str | Path | None = None, stepping_where: str | None = None) -> RobotConfig:
    """Validate a parsed TOML table into a :class:`RobotConfig` (``stepping_where``: what errors
    in its ``[stepping]`` table name, when they came from another file)."""
    where = str(config_path) if config_path else "robot config"
    check_keys(data, _TOP_KEYS, where)
    name = need(data, "name", str, where)

    if model_override is not None:
        model_path = Path(model_override).expanduser().resolve()
    elif "model" not in data:
        raise ConfigError(
            f"{where}: robot {name!r} ships no model; give one with --model PATH "
            "(for the OP3: --model ../shared/robots/robotis_op3/scene.xml)"
        )
    else:
        model_path = (base_dir / need(data, "model", str, where)).resolve()
    if not model_path.is_file():
        raise ConfigError(f"{where}: model file not found: {model_path}")

    joints = tuple(need(data, "joints", list, where))
    if not joints or not all(isinstance(j, str) for j in joints):
        raise ConfigError(f"{where}.joints: expected a non-empty list of joint names")
    if len(set(joints)) != len(joints):
        raise ConfigError(f"{where}.joints: duplicate joint names")

    control = data.get("control", {})
    check_keys(control, {"period_s", "physics_dt_s", "rate_limit_rad_s", "cp_rate_filter_hz",
                          "cp_ref_offset_xy"}, f"{where}.control")
    period = number(control, "period_s", f"{where}.control", 0.01, lo=0.0, hi=0.1, lo_open=True)
    physics_dt = number(control, "physics_dt_s", f"{where}.control", 0.002, lo=0.0005, hi=0.002)
    ratio = period / physics_dt
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"{where}.control: period_s {period} must be a whole multiple of physics_dt_s {physics_dt}"
        )
    offset = control.get("cp_ref_offset_xy", [0.0, 0.0])
    if not (isinstance(offset, list) and len(offset) == 2):
        raise ConfigError(f"{where}.control.cp_ref_offset_xy: expected [x, y] in metres")

    estimator = data.get("estimator", {})
    check_keys(estimator, {"com_vel_filter_hz"}, f"{where}.estimator")

    imu = need(data, "imu", dict, where)
    check_keys(imu, {"site"}, f"{where}.imu")
    push = need(data, "push", dict, where)
    check_keys(push, {"body", "site", "point"}, f"{where}.push")
    point = push.get("point")
    if point is not None and not (isinstance(point, list) and len(point) == 3
                                  and all(isinstance(v, (int, float)) and math.isfinite(v) for v in point)):
        raise ConfigError(f"{where}.push.point: expected [x, y, z] in the push body's frame [m]")
    if point is not None and "site" in push:
        raise ConfigError(f"{where}.push: give a site or a point, not both")
    feet = need(data, "feet", dict, where)
    check_keys(feet, {"bodies", "soles"}, f"{where}.feet")
    foot_bodies = tuple(need(feet, "bodies", list, f"{where}.feet"))
    if not foot_bodies:
        raise ConfigError(f"{where}.feet.bodies: name the foot bodies")
    # Sole geoms may be named; where a model leaves them unnamed, the box geoms of the
    # foot bodies are the soles (resolved against the model by controller.model).
    soles = tuple(feet.get("soles", []))

    fall = data.get("fall", {})
    check_keys(fall, {"tilt_deg", "on_hardware"}, f"{where}.fall")
    on_hardware = fall.get("on_hardware", "torque_off")
    if on_hardware not in ("torque_off", "safe_pose"):
        raise ConfigError(f"{where}.fall.on_hardware: 'torque_off' or 'safe_pose', got {on_hardware!r}")
    recovery = data.get("recovery", {})
    check_keys(recovery, {"settle_radius_m", "feet_tolerance_m"}, f"{where}.recovery")

    priority = data.get("priority", {})
    check_keys(priority, {"start_m", "full_m"}, f"{where}.priority")

    nominal = dict(data.get("nominal", {}))
    for j, v in nominal.items():
        if j not in joints:
            raise ConfigError(f"{where}.nominal: {j!r} is not in joints")
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.nominal.{j}: expected a finite angle in rad")

    groups: list[JointGroup] = []
    raw_groups = need(data, "groups", dict, where)
    check_keys(raw_groups, set(PLANES), f"{where}.groups")
    for plane, table in raw_groups.items():
        check_keys(table, set(GROUPS_BY_PLANE[plane]), f"{where}.groups.{plane}")
        for gname in GROUPS_BY_PLANE[plane]:  # fixed order: ankle, hip, shoulder, elbow
            if gname not in table:
                continue
            g = table[gname]
            gw = f"{where}.groups.{plane}.{gname}"
            check_keys(g, {"joints", "kp", "kd", "kp_max", "kd_max"}, gw)
            gj = need(g, "joints", dict, gw)
            if not gj:
                raise ConfigError(f"{gw}.joints: name at least one joint")
            for j, s in gj.items():
                if j not in joints:
                    raise ConfigError(f"{gw}.joints: {j!r} is not in joints")
                if s not in (1, -1):
                    raise ConfigError(f"{gw}.joints.{j}: sign must be 1 or -1, got {s!r}")
            kp_max = number(g, "kp_max", gw, lo=0.0, lo_open=True)
            kd_max = number(g, "kd_max", gw, lo=0.0, lo_open=True)
            groups.append(JointGroup(
                plane=plane, name=gname, joints=tuple(gj), signs=tuple(float(s) for s in gj.values()),
                kp_default=number(g, "kp", gw, lo=0.0, hi=kp_max),
                kd_default=number(g, "kd", gw, lo=0.0, hi=kd_max),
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
        imu_site=need(imu, "site", str, f"{where}.imu"),
        push_body=need(push, "body", str, f"{where}.push"),
        push_site=push.get("site"),
        push_point=(float(point[0]), float(point[1]), float(point[2])) if point is not None else None,
        control_period_s=period,
        physics_dt_s=physics_dt,
        rate_limit_rad_s=number(control, "rate_limit_rad_s", f"{where}.control", 6.0, lo=0.0, lo_open=True),
        cp_rate_filter_hz=number(control, "cp_rate_filter_hz", f"{where}.control", 10.0, lo=0.0,
                               lo_open=True),
        com_vel_filter_hz=number(estimator, "com_vel_filter_hz", f"{where}.estimator", 25.0, lo=0.0,
                               lo_open=True),
        cp_ref_offset_xy=(float(offset[0]), float(offset[1])),
        fall_tilt_rad=math.radians(number(fall, "tilt_deg", f"{where}.fall", 45.0, lo=1.0, hi=90.0)),
        fall_on_hardware=on_hardware,
        priority_start_m=number(priority, "start_m", f"{where}.priority", 0.04, lo=0.0, hi=0.2),
        priority_full_m=number(priority, "full_m", f"{where}.priority", 0.01, lo=0.0, hi=0.2),
        settle_radius_m=number(recovery, "settle_radius_m", f"{where}.recovery", 0.02, lo=0.0,
                             lo_open=True),
        feet_tolerance_m=number(recovery, "feet_tolerance_m", f"{where}.recovery", 0.01, lo=0.0,
                              lo_open=True),
        stepping=parse_stepping(data.get("stepping"), joints, foot_bodies, stepping_where or f"{where}.stepping"),
        extra={k: data[k] for k in ("dynamixel",) if k in data},
    )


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
    data = read_toml(path, "robot config")
    stepping_where = None
    if stepping is not None:
        stepping = Path(stepping).expanduser().resolve()
        data = {**data, "stepping": overlay_stepping(data.get("stepping"), read_toml(stepping, "stepping file"),
                                                     str(stepping), str(path))}
        stepping_where = f"{stepping}: stepping"
    config = parse_robot_config(data, base_dir=path.parent, config_path=path, model_override=model,
                                stepping_where=stepping_where)
    return config if stepping is None else dataclasses.replace(config, stepping_path=stepping)


