"""``pushlab robot init``: a complete, commented robot configuration from a MuJoCo model alone.

The anatomy (feet, legs, arms, roles, planes, the signs' left/right pattern) comes from
:mod:`app.lab.anatomy`; each group's overall sign is then measured in the simulation
(:mod:`app.lab.signs`), its first gains computed from the model (:mod:`app.lab.firstgains`), and
the limits read from the model (:mod:`controller.limits`). What cannot be decided is written
with a comment saying so and returned as a warning.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
import warnings as warnings_module
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from app.lab.anatomy import Anatomy, read_anatomy
from app.lab.firstcheck import PlaneChoice, choose_scales
from app.lab.firstgains import first_gains
from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from controller.config import GROUPS_BY_PLANE, RobotConfig, parse_robot_config
from controller.gains import Gains
from controller.limits import joint_speed_limits, joint_torque_limits
from controller.model import RobotModel

DEFAULT_RATE_RAD_S = 6.0
STAND_S = 3.0
MAX_HALVINGS = 4
SIGN_RULE = {
    "ankle": "with the foot held, the turn that leans the CoM +x (sagittal) / +y (lateral)",
    "hip": "the turn whose centroidal angular momentum moves the CMP -x (about -y) / -y (about +x)",
    "shoulder": "the turn that moves the arm's mass, and so the CoM, +x / +y",
    "elbow": "the turn that moves the forearm's mass, and so the CoM, +x / +y",
}


@dataclass
class Draft:
    """A drafted configuration: its TOML text, and what the user should look at."""

    text: str
    name: str
    groups: dict[str, dict[str, int]]
    warnings: list[str] = field(default_factory=list)
    choices: list[PlaneChoice] = field(default_factory=list)


def _robot_name(model: Path) -> str:
    stem = model.parent.name if model.stem in ("scene", "robot", "model") else model.stem
    return re.sub(r"[^A-Za-z0-9_]+", "_", stem).strip("_").lower() or "robot"


def _model_path(model: Path, out: Path) -> str:
    """The model as the file names it: relative to the file when near it, else absolute."""
    rel = os.path.relpath(model, out.parent)
    return rel if rel.count("..") <= 2 else str(model)


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(round(float(v), 6))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_fmt(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _fmt(k)


def _imu_site(an: Anatomy, warnings: list[str]) -> str | None:
    m = an.model
    sites = [(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, s) or "", int(m.site_bodyid[s])) for s in range(m.nsite)]
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, an.torso)
    for wanted in (lambda n, b: "imu" in n.lower() and b == an.root_body,
                   lambda n, b: "imu" in n.lower() and b == torso,
                   lambda n, b: "imu" in n.lower(),
                   lambda n, b: bool(n) and b == an.root_body,
                   lambda n, b: bool(n) and b == torso):
        found = [n for n, b in sites if wanted(n, b)]
        if found:
            return found[0]
    warnings.append("no site for the IMU: add <site name=\"imu\"/> to the body that carries it, then set imu.site")
    return None


def draft_config(model_path: str | Path, out_path: str | Path, *, name: str | None = None, try_gains: bool = True,
                 workers: int = 1, progress: Callable[[str], None] | None = None) -> Draft:
    """Draft the configuration of the robot in ``model_path``, to be written at ``out_path``.

    The signs follow the kinematic rules of :mod:`app.lab.anatomy`; ``pushlab robot check`` then
    tries each group both ways in closed loop."""
    model = Path(model_path).expanduser().resolve()
    out = Path(out_path).expanduser().resolve()
    an = read_anatomy(str(model))
    warnings = list(an.warnings)
    m = an.model
    name = name or _robot_name(model)
    imu = _imu_site(an, warnings)
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, an.torso)
    push_point = [round(float(x), 4) for x in m.body_ipos[torso]]
    joints = [j.name for j in an.joints]
    jid = {j.name: j.id for j in an.joints}
    act_of = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
    grouped = sorted({j for g in an.groups.values() for j in g})
    ids = np.array([jid[j] for j in grouped])
    tau, tau_source = joint_torque_limits(m, np.array([act_of[i] for i in ids]), ids)
    speeds, speed_source = joint_speed_limits(m, ids, tau, math.nan)
    if np.isfinite(speeds).any():
        rate, rate_note = float(np.nanmin(speeds)), f"the slowest balance joint's no-load speed ({speed_source})"
    else:
        rate, rate_note = DEFAULT_RATE_RAD_S, "the model gives no speed (undamped joints): ASSUMED, set your servos'"
        warnings.append(f"control.rate_limit_rad_s: the model gives no joint speed; {DEFAULT_RATE_RAD_S} rad/s assumed")
    if "assumed" in tau_source:
        warnings.append(f"torque limits: {tau_source} (set forcerange or actuatorfrcrange in the model)")

    data: dict = {
        "name": name, "model": _model_path(model, out), "joints": joints,
        "control": {"period_s": 0.01, "physics_dt_s": next((dt for dt in (0.002, 0.001) if dt <= m.opt.timestep + 1e-12), 0.0005),
                    "rate_limit_rad_s": round(rate, 3)},
        "imu": {"site": imu or "imu"},
        "push": {"body": an.torso, "point": push_point},
        "feet": {"bodies": an.feet},
        "nominal": {k: round(v, 4) for k, v in an.nominal.items() if abs(v) > 1e-9},
        "groups": {},
    }
    for key, signs in an.groups.items():
        plane, gname = key.split(".")
        data["groups"].setdefault(plane, {})[gname] = {"joints": dict(signs), "kp": 0.0, "kd": 0.0,
                                                       "kp_max": 1.0, "kd_max": 1.0}

    def parse() -> RobotConfig:
        return parse_robot_config(data, base_dir=out.parent, config_path=out)

    # The model binding (names, indices, the standing pose) does not change below: made once.
    rm = RobotModel(parse())
    # Standing still, the CP rests over the CoM, which need not be over the middle of the feet.
    stand = rm.standing_pose()
    offset = stand.com[:2] - stand.feet_center_xy
    data["control"]["cp_ref_offset_xy"] = [round(float(v), 3) for v in offset]
    half_length = float(np.min(np.abs(stand.support_polygon[:, 0] - stand.com[0])))
    data["recovery"] = {"settle_radius_m": round(max(0.01, 0.25 * half_length), 3)}
    gains = first_gains(parse(), rm)
    for key, fg in gains.items():
        plane, gname = key.split(".")
        data["groups"][plane][gname].update(kp=fg.kp, kd=fg.kd, kp_max=fg.kp_max, kd_max=fg.kd_max)
    choices: list[PlaneChoice] = []
    if imu is not None:
        if progress:
            progress("standing it unpushed")
        _stabilise(data, out, warnings)
        if try_gains:
            choices = choose_scales(parse(), workers=workers, progress=progress)
            for choice in choices:
                kp_scale, kd_scale = choice.scale
                for table in data["groups"].get(choice.plane, {}).values():
                    table["kp"] = float(f"{table['kp'] * kp_scale:.3g}")
                    table["kd"] = float(f"{table['kd'] * kd_scale:.3g}")
                if choice.scale == (0.0, 0.0):
                    warnings.append(f"{choice.plane}: at no scale did the first gains beat the passive robot; "
                                    "its gains are 0 (pushlab tune may find better)")
    text = _render(data, an, name, model, rate_note, tau_source, gains, warnings, imu, choices)
    parse()  # what we write must validate
    tomllib.loads(text)  # and read back
    return Draft(text=text, name=name, groups={k: dict(v) for k, v in _groups(data).items()}, warnings=warnings,
                 choices=choices)


def _stands(config: RobotConfig, keys: set[str] | None = None) -> bool:
    """Whether the robot stands STAND_S unpushed with the groups ``keys`` (all: None) at their
    defaults and the others off: no fall, the CP within twice the settle radius."""
    defaults = Gains.defaults(config).to_dict()
    gains = Gains(config, {k: (v if keys is None or k in keys else {"kp": 0.0, "kd": 0.0}) for k, v in defaults.items()})
    with warnings_module.catch_warnings():
        warnings_module.simplefilter("ignore")
        r = run_push_test(config, PushTestSpec(push=PushRequest(impulse=0.0, duration=0.1), gains=gains,
                                               seconds=STAND_S))
    return r.fell_at_s is None and (r.max_cp_error_m or 0.0) <= 2 * config.settle_radius_m


def _stabilise(data: dict, out: Path, warnings: list[str]) -> None:
    """Halve the first gains of any group that, beside the ankles, will not let the robot stand
    still unpushed (a heavy arm on a stiff servo can rock the robot off its feet), down to zero."""
    def config() -> RobotConfig:
        return parse_robot_config(data, base_dir=out.parent, config_path=out)

    if _stands(config()):
        return
    for key in config().group_keys:
        plane, gname = key.split(".")
        table = data["groups"][plane][gname]
        ankles = {f"{plane}.ankle", key}
        halvings = 0
        while not _stands(config(), ankles) and halvings < MAX_HALVINGS:
            table["kp"], table["kd"] = float(f"{table['kp'] / 2:.3g}"), float(f"{table['kd'] / 2:.3g}")
            halvings += 1
        if halvings == MAX_HALVINGS and not _stands(config(), ankles):
            table["kp"] = table["kd"] = 0.0
            warnings.append(f"groups.{key}: the robot does not stand still with this group on, even at 1/"
                            f"{2 ** MAX_HALVINGS} of its first gains: kp and kd set to 0 (try it with pushlab tune)")
        elif halvings:
            warnings.append(f"groups.{key}: first gains halved {halvings} time(s): at the model's first gains the "
                            "robot did not stand still unpushed with this group on")
    if not _stands(config()):
        warnings.append("the robot does not stand still unpushed with all groups on: see pushlab robot check")


def _groups(data: dict) -> dict[str, dict[str, int]]:
    return {f"{p}.{g}": t["joints"] for p, tables in data["groups"].items() for g, t in tables.items()}


def _render(data: dict, an: Anatomy, name: str, model: Path, rate_note: str, tau_source: str,
            gains: dict, warnings: list[str], imu: str | None, choices: list[PlaneChoice]) -> str:
    roles = {j.name: " ".join(dict.fromkeys(f"{j.limb} {j.role} {j.plane}".replace(" other", "").split()))
             for j in an.joints}
    lines = [
        f"# pushlab robot configuration for {model.name}, written by `pushlab robot init` from the model alone.",
        "# Check it with `pushlab robot check --robot-config THIS_FILE`; docs/robot-config.md has every key.",
    ]
    if warnings:
        lines.append("# To look at (also printed when this was written):")
        lines += [f"#   - {w}" for w in warnings]
    lines += [f"name = {_fmt(name)}", f"description = {_fmt(f'{name}: drafted from {model.name}')}",
              f"model = {_fmt(data['model'])}   # a relative path is relative to this file", "",
              "# Every actuated hinge, in the model's order (the order of every joint vector):", "joints = ["]
    lines += [f"  {_fmt(j)},   # {roles[j]}" for j in data["joints"]]
    c = data["control"]
    lines += ["]", "", "[control]", f"period_s = {_fmt(c['period_s'])}   # 100 Hz",
              f"physics_dt_s = {_fmt(c['physics_dt_s'])}",
              f"rate_limit_rad_s = {_fmt(c['rate_limit_rad_s'])}   # {rate_note}",
              f"cp_ref_offset_xy = {_fmt(c['cp_ref_offset_xy'])}   # [m] the CoM over the feet in the nominal pose",
              "", "[recovery]   # recovered: the CP back within this radius (a quarter of the CoM's distance to the "
              "nearer foot edge)", f"settle_radius_m = {_fmt(data['recovery']['settle_radius_m'])}", "",
              "[imu]", f"site = {_fmt(data['imu']['site'])}" + ("" if imu else "   # NOT IN THE MODEL: add it"), "",
              "[push]   # pushes land at the torso's centre of mass",
              f"body = {_fmt(data['push']['body'])}", f"point = {_fmt(data['push']['point'])}   # in the body's frame [m]",
              "", "[feet]   # the lowest bodies in the standing pose, one per leg; their collision geoms are the soles",
              f"bodies = {_fmt(data['feet']['bodies'])}", "",
              f"[nominal]   # from the model's {an.nominal_source} pose; joints not named stand at 0"]
    lines += [f"{_key(k)} = {_fmt(v)}" for k, v in data["nominal"].items()]
    lines += ["", "# Groups: which joints each PD law drives, each joint's sign, and first gains from the model",
              "# (docs/first-gains.md). kp [rad per m of CP error], kd [rad*s/m]. Torque limits from "
              f"{tau_source}."]
    chosen = {c.plane: c for c in choices}
    for plane in ("sagittal", "lateral"):
        if plane in chosen:
            c = chosen[plane]
            dirs = sorted(c.passive_Ns)
            beside = ", ".join(f"the {p} gains x{kp:g} (kd x{kd:g})" for p, (kp, kd) in c.beside.items())
            lines += ["", f"# {plane}: the model's gains tried at a few scales beside {beside} (largest recovered "
                          "0.1 s push [N*s], " + " / ".join(f"{d:g} deg" for d in dirs) + "):",
                      "#   passive (controller off): " + " / ".join(f"{c.passive_Ns[d]:.2f}" for d in dirs)]
            for (kp_s, kd_s), row in c.measured_Ns.items():
                mark = "   <- written below" if (kp_s, kd_s) == c.scale else ""
                lines.append(f"#   kp x{kp_s:g}, kd x{kd_s:g}: " + " / ".join(f"{row[d]:.2f}" for d in dirs) + mark)
        for gname in GROUPS_BY_PLANE[plane]:
            table = data["groups"].get(plane, {}).get(gname)
            if table is None:
                lines += ["", f"# [groups.{plane}.{gname}]: no such joints found on this robot"]
                continue
            key = f"{plane}.{gname}"
            lines += ["", f"[groups.{plane}.{gname}]"]
            lines.append(f"# signs: {SIGN_RULE[gname]}")
            lines.append(f"# model: {gains[key].why}")
            lines += [f"joints = {_fmt(table['joints'])}", f"kp = {_fmt(table['kp'])}", f"kd = {_fmt(table['kd'])}",
                      f"kp_max = {_fmt(table['kp_max'])}", f"kd_max = {_fmt(table['kd_max'])}"]
    others = [j.name for j in an.joints if j.name not in {x for t in _groups(data).values() for x in t}]
    if others:
        lines += ["", f"# Held at the nominal pose (no balance group): {', '.join(others)}"]
    lines += ["", "# For the hardware path add a [dynamixel] table (docs/hardware.md): servo ids, models, directions."]
    return "\n".join(lines) + "\n"
