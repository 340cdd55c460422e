"""A plant: what a real robot is that its model is not. The hidden plant of ``pushlab
virtual-robot``, what ``pushlab identify`` writes, and what the simulation takes as ``--plant``
(:func:`apply_to_model`: the servo and torso values; :func:`unsimulated` names the rest).

A plant is what the virtual robot applies behind its bus and the host side never reads: per
joint group the servo's stiffness, damping, backlash, friction, deadband and torque limit; the
bus's response delay; the IMU's bias, noise and latency; joint zero offsets and joints mounted
reversed; a torso mass and centre-of-mass error. ``--plant FILE`` reads one (TOML, the keys of
:meth:`Plant.to_dict`), ``--plant random:SEED`` draws one from :data:`RANGES`, and
``--print-plant`` prints it as JSON with the same keys and units that identification reports,
so that a test can compare the two key by key.

Groups are the robot's gain groups (``sagittal.ankle``, ...), and each joint in none (knees,
yaw joints, the head) is a group of its own. A servo value is the group's for each of its joints.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from controller.config import RobotConfig
from controller.errors import ConfigError

RANGES: dict[str, tuple[float, float, str]] = {
    # key: (low, high, where the range comes from). Servo values are factors on the model's own.
    "stiffness": (0.65, 1.35, "factor on the model's position kp: a Dynamixel's Position P gain (X series: "
                  "KPP = P/128 on the PWM, default 800) gives its stiffness with the supply voltage and the "
                  "motor's torque constant, neither of which the model knows to better than a third"),
    "damping": (0.7, 1.4, "factor on the joint damping: the motor's back-EMF (stall torque / no-load speed of "
                "the e-manual's performance graph) plus the gearbox's viscous loss, which varies with wear"),
    "friction_Nm": (0.01, 0.06, "Coulomb friction of a 150-270:1 metal gearbox of a 2.5-4 N*m servo, 0.5-2 % of "
                    "stall torque, as identified for MX-64/106 (Rhoban's Dynamixel model, Passault et al.)"),
    "backlash_deg": (0.1, 0.5, "e-manual: X and MX series 15 arcmin (0.25 deg) new; worn gears more"),
    "deadband_deg": (0.0, 0.18, "one to two encoder ticks (0.088 deg, 4096 ticks/rev) before the servo acts"),
    "torque_limit": (0.85, 1.0, "factor on the model's force range: the stall torque sags with the supply "
                     "(e-manual XM430-W350: 4.1 N*m at 12 V, 3.8 at 11.1 V) and the battery's state"),
    "response_delay_us": (0.0, 500.0, "Return Delay Time register: 0-254 x 2 us, factory 250 (500 us)"),
    "gyro_bias_deg_s": (-0.5, 0.5, "per axis, a MEMS gyro's zero-rate offset left after a start-up calibration"),
    "tilt_bias_deg": (-2.0, 2.0, "roll and pitch: the IMU board mounted off level in the torso"),
    "imu_noise_scale": (0.5, 2.0, "factor on the virtual IMU's white noise (backends.dynamixel.virtual.IMU_NOISE)"),
    "imu_latency_ms": (0.0, 10.0, "an IMU's output filter and the bus bridge's polling, 0-10 ms"),
    "zero_offset_deg": (-1.5, 1.5, "per joint: a horn assembled within a degree or two of its mark"),
    "torso_mass": (0.9, 1.1, "factor on the torso's mass: batteries, cables and brackets the CAD left out"),
    "torso_com_m": (-0.01, 0.01, "x and y of the torso's centre of mass, the same parts placed unevenly"),
}


@dataclass(frozen=True)
class ServoPlant:
    """One group's servos, in SI units."""

    stiffness_Nm_per_rad: float
    damping_Nms_per_rad: float
    friction_Nm: float
    backlash_rad: float
    deadband_rad: float
    torque_limit_Nm: float


@dataclass(frozen=True)
class Plant:
    """The robot as it is (see the module's docstring)."""

    servo: dict[str, ServoPlant]
    response_delay_s: float = 0.0
    command_latency_s: float = 0.0
    """From a reading to the goals computed from it acting in the servos [s]: the bus's read,
    the host's computation and the write, as measured on the wire (``identify``, ``transfer``);
    the simulation applies it. The virtual robot's own is whatever its bus takes."""
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_bias_rad: tuple[float, float] = (0.0, 0.0)
    imu_noise_scale: float = 1.0
    imu_latency_s: float = 0.0
    zero_offset_rad: dict[str, float] = field(default_factory=dict)
    reversed_joints: tuple[str, ...] = ()
    torso_mass_kg: float | None = None
    torso_com_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = "nominal"

    def to_dict(self) -> dict[str, Any]:
        """The plant as JSON-ready data: the keys and units of a plant file and of identification."""
        return {
            "source": self.source,
            # An unlimited torque (a model without force ranges) is null: JSON has no infinity.
            "servo": {g: {k: round(v, 6) if math.isfinite(v) else None for k, v in vars(s).items()}
                      for g, s in self.servo.items()},
            "bus": {"response_delay_s": round(self.response_delay_s, 6),
                    "command_latency_s": round(self.command_latency_s, 6)},
            "imu": {"gyro_bias_rad_s": [round(v, 6) for v in self.gyro_bias_rad_s],
                    "tilt_bias_rad": [round(v, 6) for v in self.tilt_bias_rad],
                    "noise_scale": round(self.imu_noise_scale, 4), "latency_s": round(self.imu_latency_s, 6)},
            "joints": {"zero_offset_rad": {j: round(v, 6) for j, v in self.zero_offset_rad.items()},
                       "reversed": list(self.reversed_joints)},
            "torso": {"mass_kg": None if self.torso_mass_kg is None else round(self.torso_mass_kg, 5),
                      "com_offset_m": [round(v, 5) for v in self.torso_com_offset_m]},
        }


def torque_limits(model: mujoco.MjModel, acts: Any) -> np.ndarray:
    """Each actuator's torque limit [N*m]: its force range's larger side, infinite where unlimited."""
    acts = np.asarray(acts, dtype=int)
    limited = model.actuator_forcelimited[acts].astype(bool)
    rng = np.max(np.abs(model.actuator_forcerange[acts]), axis=1)
    return np.where(limited & (rng > 0), rng, np.inf)


def group_of_joint(config: RobotConfig) -> dict[str, str]:
    """Each joint's plant group: the first gain group that drives it, else the joint itself
    (a knee, a yaw joint, the head: servos of different sizes that no group shares)."""
    out = {j: j for j in config.joints}
    for g in config.groups:
        for j in g.joints:
            if out[j] == j:
                out[j] = g.key
    return out


def _joint_ids(config: RobotConfig, model: mujoco.MjModel) -> dict[str, tuple[int, int]]:
    """Joint name -> (its dof address, its position actuator)."""
    out = {}
    for name in config.joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        acts = [a for a in range(model.nu) if model.actuator_trnid[a, 0] == jid]
        if jid < 0 or not acts:
            raise ConfigError(f"plant: joint {name!r} has no position actuator in the model")
        out[name] = (int(model.jnt_dofadr[jid]), acts[0])
    return out


def nominal_plant(config: RobotConfig, model: mujoco.MjModel) -> Plant:
    """The model as it is: each group's values averaged over its joints (what a plant file
    or a random draw changes)."""
    ids = _joint_ids(config, model)
    groups = group_of_joint(config)
    servo = {}
    for g in dict.fromkeys(groups.values()):
        joints = [j for j in config.joints if groups[j] == g]
        dofs = [ids[j][0] for j in joints]
        acts = [ids[j][1] for j in joints]
        limit = torque_limits(model, acts)
        servo[g] = ServoPlant(
            stiffness_Nm_per_rad=float(np.mean(model.actuator_gainprm[acts, 0])),
            damping_Nms_per_rad=float(np.mean(model.dof_damping[dofs])),
            friction_Nm=float(np.mean(model.dof_frictionloss[dofs])),
            backlash_rad=0.0, deadband_rad=0.0, torque_limit_Nm=float(np.mean(limit)))
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, config.push_body)
    return Plant(servo=servo, torso_mass_kg=float(model.body_mass[torso]) if torso >= 0 else None)


def random_plant(config: RobotConfig, model: mujoco.MjModel, seed: int) -> Plant:
    """A plant drawn from :data:`RANGES` around the model's own values (uniform in each range;
    no joint reversed: a reversed joint is a mounting fault a plant file names)."""
    rng = np.random.default_rng(seed)
    nominal = nominal_plant(config, model)

    def u(key: str, n: int | None = None) -> Any:
        lo, hi, _ = RANGES[key]
        return rng.uniform(lo, hi) if n is None else rng.uniform(lo, hi, n)

    servo = {}
    for g, s in nominal.servo.items():
        servo[g] = ServoPlant(
            stiffness_Nm_per_rad=s.stiffness_Nm_per_rad * u("stiffness"),
            damping_Nms_per_rad=s.damping_Nms_per_rad * u("damping"),
            friction_Nm=u("friction_Nm") * min(1.0, s.torque_limit_Nm / 2.5),  # sized by the servo
            backlash_rad=math.radians(u("backlash_deg")), deadband_rad=math.radians(u("deadband_deg")),
            torque_limit_Nm=s.torque_limit_Nm * u("torque_limit"))
    gyro = u("gyro_bias_deg_s", 3)
    tilt = u("tilt_bias_deg", 2)
    offsets = u("zero_offset_deg", len(config.joints))
    com = u("torso_com_m", 2)
    return Plant(
        servo=servo, response_delay_s=u("response_delay_us") * 1e-6,
        gyro_bias_rad_s=tuple(float(math.radians(v)) for v in gyro),  # type: ignore[arg-type]
        tilt_bias_rad=(math.radians(tilt[0]), math.radians(tilt[1])),
        imu_noise_scale=float(u("imu_noise_scale")), imu_latency_s=float(u("imu_latency_ms")) * 1e-3,
        zero_offset_rad={j: math.radians(float(v)) for j, v in zip(config.joints, offsets, strict=True)},
        torso_mass_kg=None if nominal.torso_mass_kg is None else nominal.torso_mass_kg * float(u("torso_mass")),
        torso_com_offset_m=(float(com[0]), float(com[1]), 0.0), source=f"random:{seed}")


def _section(data: dict, key: str, allowed: set[str], where: str) -> dict:
    t = data.get(key, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{where}.{key}: expected a table")
    unknown = set(t) - allowed
    if unknown:
        raise ConfigError(f"{where}.{key}: unknown key(s) {', '.join(sorted(unknown))}; "
                          f"valid: {', '.join(sorted(allowed))}")
    return t


def _number(t: dict, key: str, where: str, lo: float, hi: float, default: float) -> float:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise ConfigError(f"{where}.{key}: expected a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _vector(t: dict, key: str, where: str, n: int, bound: float) -> tuple[float, ...]:
    v = t.get(key, [0.0] * n)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and abs(x) <= bound for x in v):
        raise ConfigError(f"{where}.{key}: expected {n} numbers within +-{bound}, got {v!r}")
    return tuple(float(x) for x in v)


def plant_from_dict(data: dict, config: RobotConfig, model: mujoco.MjModel, where: str = "plant") -> Plant:
    """A plant from the data of a plant file (:meth:`Plant.to_dict`'s keys); what it leaves out
    is the model's own value (:func:`nominal_plant`)."""
    unknown = set(data) - {"source", "servo", "bus", "imu", "joints", "torso", *REPORT_KEYS}
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; "
                          "valid: bus, fit, identified, imu, joints, not_identified, servo, source, torso")
    fit_report(data, where)  # the report is not simulated, but a broken one is not passed over either
    nominal = nominal_plant(config, model)
    servo_keys = set(vars(next(iter(nominal.servo.values()))))
    groups = _section(data, "servo", set(nominal.servo), where)
    servo = dict(nominal.servo)
    for g, t in groups.items():
        w = f"{where}.servo.{g}"
        if not isinstance(t, dict) or set(t) - servo_keys:
            raise ConfigError(f"{w}: expected a table of {', '.join(sorted(servo_keys))}")
        base = vars(nominal.servo[g])
        unlimited = t.get("torque_limit_Nm", base["torque_limit_Nm"]) in (None, math.inf)  # null: no limit
        servo[g] = ServoPlant(**{k: math.inf if k == "torque_limit_Nm" and unlimited
                                 else _number(t, k, w, 0.0, 1e4, base[k]) for k in servo_keys})
    bus = _section(data, "bus", {"response_delay_s", "command_latency_s"}, where)
    imu = _section(data, "imu", {"gyro_bias_rad_s", "tilt_bias_rad", "noise_scale", "latency_s"}, where)
    joints = _section(data, "joints", {"zero_offset_rad", "reversed"}, where)
    torso = _section(data, "torso", {"mass_kg", "com_offset_m"}, where)
    offsets = joints.get("zero_offset_rad", {})
    reversed_joints = joints.get("reversed", [])
    if not isinstance(offsets, dict):
        raise ConfigError(f"{where}.joints.zero_offset_rad: expected a table of joint = offset [rad]")
    if not isinstance(reversed_joints, list) or not all(isinstance(j, str) for j in reversed_joints):
        raise ConfigError(f"{where}.joints.reversed: expected a list of joint names")
    for name in [*offsets, *reversed_joints]:
        if name not in config.joints:
            raise ConfigError(f"{where}.joints: {name!r} is not a joint of {config.name}")
    mass = torso.get("mass_kg", nominal.torso_mass_kg)
    return Plant(
        # The register reaches 508 us; a measured response (identify's) carries the bus's own time
        # on top, so a plant file may say more, up to what a 100 Hz bus could not live with.
        servo=servo, response_delay_s=_number(bus, "response_delay_s", f"{where}.bus", 0.0, 0.005, 0.0),
        command_latency_s=_number(bus, "command_latency_s", f"{where}.bus", 0.0, 0.1, 0.0),
        gyro_bias_rad_s=_vector(imu, "gyro_bias_rad_s", f"{where}.imu", 3, 0.5),  # type: ignore[arg-type]
        tilt_bias_rad=_vector(imu, "tilt_bias_rad", f"{where}.imu", 2, 0.3),  # type: ignore[arg-type]
        imu_noise_scale=_number(imu, "noise_scale", f"{where}.imu", 0.0, 100.0, 1.0),
        imu_latency_s=_number(imu, "latency_s", f"{where}.imu", 0.0, 0.1, 0.0),
        zero_offset_rad={j: _number(offsets, j, f"{where}.joints.zero_offset_rad", -0.5, 0.5, 0.0) for j in offsets},
        reversed_joints=tuple(reversed_joints),
        torso_mass_kg=None if mass is None else _number({"mass_kg": mass}, "mass_kg", f"{where}.torso", 1e-6, 1e4, 1.0),
        torso_com_offset_m=_vector(torso, "com_offset_m", f"{where}.torso", 3, 0.2),  # type: ignore[arg-type]
        source=str(data.get("source", where)))


REPORT_KEYS = ("identified", "not_identified", "fit")
"""A plant file's report of how it was found (``pushlab identify -o`` writes it): which values
were identified, which were not, and each experiment's fitted values and replay error. The
simulation does not read it; the dashboard shows it."""


def found_for(report: dict[str, Any], group: str, key: str) -> bool:
    """Whether a plant's report (:func:`fit_report`) says ``key`` of ``group``'s servos was
    identified: found for the groups (``servo.*.KEY``) and not named as left (``servo.GROUP.KEY``)."""
    return f"servo.*.{key}" in report["identified"] and f"servo.{group}.{key}" not in report["not_identified"]


def fit_report(data: dict, where: str = "plant") -> dict[str, Any]:
    """The report part of a plant file's data (:data:`REPORT_KEYS`), checked: lists of names,
    and per experiment a table of numbers. Empty for a plant without one (a drawn one)."""
    out: dict[str, Any] = {"identified": [], "not_identified": [], "fit": {}}
    for key in ("identified", "not_identified"):
        names = data.get(key, [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ConfigError(f"{where}.{key}: expected a list of names, got {names!r}")
        out[key] = list(names)
    fit = data.get("fit", {})
    if not isinstance(fit, dict):
        raise ConfigError(f"{where}.fit: expected a table per experiment, got {fit!r}")
    for name, values in fit.items():
        if not isinstance(values, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values.values()):
            raise ConfigError(f"{where}.fit.{name}: expected a table of numbers, got {values!r}")
        out["fit"][name] = {k: float(v) for k, v in values.items()}
    return out


def _plant_data(spec: str) -> dict:
    path = Path(spec)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"--plant: no file {spec!r} (a plant file, or random:SEED)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{spec}: not valid TOML: {exc}") from None


def load_plant(spec: str, config: RobotConfig, model: mujoco.MjModel) -> Plant:
    """``random:SEED`` or a plant file's path."""
    return load_plant_with_report(spec, config, model)[0]


def load_plant_with_report(spec: str, config: RobotConfig, model: mujoco.MjModel) -> tuple[Plant, dict[str, Any]]:
    """:func:`load_plant`, and the file's report of how it was found (:func:`fit_report`)."""
    if spec.startswith("random:"):
        try:
            seed = int(spec.split(":", 1)[1])
        except ValueError:
            raise ConfigError(f"--plant random:SEED takes an integer seed, got {spec!r}") from None
        return random_plant(config, model, seed), fit_report({})
    data = _plant_data(spec)
    return plant_from_dict(data, config, model, where=spec), fit_report(data, spec)


def apply_to_model(plant: Plant, config: RobotConfig, model: mujoco.MjModel) -> np.ndarray:
    """Write the plant's servo and torso values into ``model`` (then recompute its constants);
    returns each joint's position-actuator stiffness in the configuration's joint order."""
    ids = _joint_ids(config, model)
    groups = group_of_joint(config)
    kp = np.empty(len(config.joints))
    for k, name in enumerate(config.joints):
        dof, act = ids[name]
        s = plant.servo[groups[name]]
        kp[k] = s.stiffness_Nm_per_rad
        model.actuator_gainprm[act, 0] = s.stiffness_Nm_per_rad
        model.actuator_biasprm[act, 1] = -s.stiffness_Nm_per_rad
        model.dof_damping[dof] = s.damping_Nms_per_rad
        model.dof_frictionloss[dof] = s.friction_Nm
        if math.isfinite(s.torque_limit_Nm):
            model.actuator_forcelimited[act] = 1
            model.actuator_forcerange[act] = (-s.torque_limit_Nm, s.torque_limit_Nm)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, config.push_body)
    if torso >= 0:
        if plant.torso_mass_kg is not None:
            ratio = plant.torso_mass_kg / float(model.body_mass[torso])
            model.body_mass[torso] = plant.torso_mass_kg
            model.body_inertia[torso] *= ratio
        model.body_ipos[torso] += np.asarray(plant.torso_com_offset_m)
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)
    return kp


def mount_quat(roll: float, pitch: float) -> np.ndarray:
    """The rotation (wxyz) of a board mounted ``roll`` about x, then ``pitch`` about y [rad]."""
    qx = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    qy = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    out = np.empty(4)
    mujoco.mju_mulQuat(out, qx, qy)
    return out


def rotated(quat: np.ndarray, mount: np.ndarray) -> np.ndarray:
    """The orientation (wxyz) of a frame turned by ``mount`` (wxyz) from ``quat``'s."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, quat, mount)
    return out


def plant_to_toml(plant: Plant, report: dict[str, Any] | None = None) -> str:
    """A plant file (:func:`load_plant` reads it back); a value JSON writes as null (an
    unlimited torque, an unknown torso mass) is left out: the model's own value stands.
    ``report``: how it was found (:func:`fit_report`'s keys), written after the plant."""

    def value(v: Any) -> str:
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    def table(name: str, t: dict) -> list[str]:
        out = [f"[{name}]"]
        out += [f"{k} = {value(v)}" for k, v in t.items() if v is not None and not isinstance(v, dict)]
        for k, v in t.items():
            if isinstance(v, dict):
                out += ["", *table(f"{name}.{k if BARE_KEY.fullmatch(k) else json.dumps(k)}", v)]
        return out

    data = plant.to_dict()
    lines = [f"# pushlab plant: {plant.source}", f"source = {value(data.pop('source'))}"]
    report = fit_report(report or {})
    for key in ("identified", "not_identified"):
        if report[key]:
            lines.append(f"{key} = {value(report[key])}")
    for section, t in data.items():
        lines += ["", *table(section, t)]
    if report["fit"]:
        lines += ["", "# how each experiment's replay matched the robot (not simulated)", *table("fit", report["fit"])]
    return "\n".join(lines) + "\n"


BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
"""A TOML key that needs no quotes."""


def unsimulated(plant: Plant) -> list[str]:
    """The plant's values that the simulation given it does not apply and that differ from a
    perfect robot's. It applies the servo and torso values (:func:`apply_to_model`) and the
    gears, the IMU's board and the command latency (:mod:`backends.plant_effects`); the IMU's
    noise is ``--realism``'s, and a bus's response delay acts only through the command latency
    measured on the wire."""
    out = []
    if plant.response_delay_s > 0 and plant.command_latency_s == 0:
        out.append("the bus's timing (no command latency measured: bus.command_latency_s)")
    return out
