"""``pushlab robot check``: does this configuration balance this robot? Said plainly.

It validates the file against the model, stands the robot unpushed (the controller on, and
passive), measures every group's sign by its response (:mod:`app.lab.signs`), and prints the
limits with where each number came from. A finding is ``ok``, ``warn`` (works, but look) or
``FAIL`` (pushlab cannot balance this robot as configured); the command fails on any FAIL.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import mujoco

from app.lab.delay_margin import delay_check
from app.lab.pushtest import PushTestSpec, run_push_test
from app.lab.signs import measure_signs
from backends.base import PushRequest
from backends.scene import has_floor
from controller.config import RobotConfig
from controller.gains import Gains
from controller.limits import capture_limits, joint_torque_limits
from controller.model import RobotModel

STAND_S = 10.0
DRIFT_M = 0.02
"""An unpushed robot whose CP strays further than this from the reference is not standing still."""


@dataclass
class CheckReport:
    robot: str
    findings: list[tuple[str, str]] = field(default_factory=list)

    def add(self, level: str, message: str) -> None:
        self.findings.append((level, message))

    @property
    def passed(self) -> bool:
        return all(level != "FAIL" for level, _ in self.findings)

    def lines(self) -> list[str]:
        return [f"{level:<4} {message}" for level, message in self.findings]


def check_robot(config: RobotConfig, *, stand_s: float = STAND_S) -> CheckReport:
    report = CheckReport(config.name)
    rm = RobotModel(config)  # names, actuators, limits: raises a ConfigError naming the key
    report.add("ok", f"{config.config_path or config.name}: valid against {config.model_path.name} "
                     f"({rm.n_joints} joints, {len(config.groups)} groups, {rm.total_mass:.2f} kg)")
    if has_floor(mujoco.MjSpec.from_file(str(config.model_path))):
        report.add("ok", "the model has a floor")
    else:
        report.add("warn", f"{config.model_path.name} has no floor: pushlab adds a plane at z = 0 (give the "
                           "scene file that includes the robot, as MuJoCo Menagerie's scene.xml does)")
    _torques(report, config, rm)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        still = PushRequest(impulse=0.0, duration=0.1)
        on = run_push_test(config, PushTestSpec(push=still, seconds=stand_s))
        off = run_push_test(config, PushTestSpec(push=still, seconds=stand_s, controller=False))
    if on.fell_at_s is not None:
        report.add("FAIL", f"with the controller on and no push it falls at {on.fell_at_s:.2f} s: check the "
                           "nominal pose and the signs below")
    elif (on.max_cp_error_m or 0.0) > DRIFT_M:
        report.add("FAIL", f"unpushed, the CP strays {1000 * (on.max_cp_error_m or 0.0):.0f} mm from the reference "
                           f"(over {1000 * DRIFT_M:.0f} mm): the gains or the nominal pose make it sway")
    else:
        report.add("ok", f"stands {stand_s:g} s with the controller on (CP within "
                         f"{1000 * (on.max_cp_error_m or 0.0):.1f} mm of the reference, tilt "
                         f"{math.degrees(on.max_tilt_rad or 0.0):.1f} deg)")
    if off.fell_at_s is not None:
        report.add("warn", f"passive (controller off) it falls at {off.fell_at_s:.2f} s unpushed: envelopes "
                           "with the controller off read 0, and the nominal pose may not be balanced")
    else:
        report.add("ok", f"stands {stand_s:g} s passive")

    bus = delay_check(config)
    report.add("ok" if bus.still else "warn", f"the default gains, {bus.message()}")

    defaults = Gains.defaults(config)
    for r in measure_signs(config):
        g = defaults[r.group]
        text = (f"groups.{r.group}: " + ("alone" if r.group.endswith(".ankle") else "beside the ankles")
                + f", {r.push_Ns:.3g} N*s pushes both ways leave a CP error of {r.error_configured:.4g} m*s with "
                f"its signs, {r.error_flipped:.4g} flipped")
        if g.kp == 0.0 and g.kd == 0.0:
            report.add("ok", f"groups.{r.group}: gains 0, its signs are not used")
        elif math.isinf(r.error_configured) and math.isinf(r.error_flipped):
            report.add("warn", f"{text}: it falls at this push either way, the sign cannot be told")
        elif r.agrees:
            report.add("ok" if r.clear else "warn", f"{text}: the signs are right" if r.clear
                       else f"{text}: the sign makes little difference")
        elif math.isinf(r.error_configured) and r.group.endswith(".ankle"):
            report.add("FAIL", f"{text}: the signs are BACKWARDS: it falls with them and not flipped "
                               "(flip every sign of the group)")
        else:
            # A hip or an arm on a position servo acts through its mass as well as through angular
            # momentum; which one wins at small pushes depends on the gains (docs/robot-config.md).
            report.add("warn", f"{text}: the flipped signs do better at this push (see docs/robot-config.md, Signs)")

    lim = capture_limits(config, rm, duration_s=0.1)
    report.add("ok", f"m {lim.mass_kg:.2f} kg, z_c {lim.com_height_m:.3f} m, omega {lim.omega:.2f} 1/s; "
                     "0.1 s push limits [N*s] (ankle / +hip / +arms): " + ", ".join(
                         f"{d.direction_deg:g} deg {d.ankle_Ns:.2f} / {d.ankle_hip_Ns:.2f} / {d.ankle_hip_arm_Ns:.2f}"
                         for d in lim.directions))
    shares = ", ".join(f"{d.direction_deg:g} deg {d.stiff_body_Ns / d.ankle_hip_arm_Ns:.2f}" for d in lim.directions)
    report.add("ok", f"pushed {lim.push_height_m:.3f} m up ({lim.push_height_m / lim.com_height_m:.2f} z_c): a stiff "
                     f"body takes this share of those limits: {shares} (docs/results/push-height.md)")
    for key, fw in {**lim.hip, **lim.arm}.items():
        report.add("ok", f"{key}: torque {fw.tau_max:.1f} N*m from {fw.tau_source}, speed {fw.omega_max:.2f} rad/s "
                         f"from {fw.omega_source}, swing {fw.theta_max:.2f} rad")
    return report


def _torques(report: CheckReport, config: RobotConfig, rm: RobotModel) -> None:
    tau, source = joint_torque_limits(rm.model, rm.actuator_ids, rm.joint_ids)
    if "assumed" in source:
        missing = [j for j, a, jid in zip(config.joints, rm.actuator_ids, rm.joint_ids, strict=True)
                   if not rm.model.actuator_forcelimited[a] and not rm.model.jnt_actfrclimited[jid]]
        report.add("warn", f"no torque limit in the model for {', '.join(missing)}: the limits assume "
                           f"{float(tau.min()):g} N*m (set forcerange on the actuator or actuatorfrcrange on the joint)")
    else:
        report.add("ok", f"torque limits {float(tau.min()):g}-{float(tau.max()):g} N*m, from {source}")
