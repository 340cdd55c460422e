"""Physical capture limits of a robot model (docs/control.md, "Physical limits").

Everything is computed from the loaded model: mass, standing CoM height, the
support polygon, the upper body's and the arms' inertia about the hip and
shoulder pitch/roll axes, and those servos' torque and speed limits (speed from
the torque-speed line: ``forcerange / damping``). The numbers say how close a
controller gets to what physics allows.

A flywheel here is a real joint, not a wheel at the CoM: the hips turn the upper
body about an axis below the CoM. The torque turns it at the rate its inertia
about that axis allows, but only the centroidal angular momentum the turn carries
moves the CMP off the CoP (docs/control.md's ``Delta`` integrates its rate), so each
flywheel's margin and ceiling use the centroidal share of the momentum.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from controller.config import RobotConfig
from controller.model import GRAVITY, RobotModel

if TYPE_CHECKING:
    from controller.stepping.reach import StepCapability


@dataclass(frozen=True)
class FlywheelLimit:
    """A hip or arm flywheel in one plane.

    inertia [kg*m^2] of what the joints turn, about the joint axis (sets how fast the torque
    turns it); centroidal_inertia [kg*m^2] the centroidal angular momentum per rad/s of that
    turn, the rest of the robot still (the momentum that moves the CMP off the CoP; less than
    ``inertia`` when what turns swings its mass about a pivot away from the CoM);
    tau_max [N*m] (all joints of the group), theta_max [rad] usable range, omega_max [rad/s]
    joint speed limit, margin_m [m] the CP margin it adds, ceiling_m [m] the bound
    I_c*theta/(m*z_c) with I_c the centroidal inertia.
    """

    inertia: float
    centroidal_inertia: float
    tau_max: float
    theta_max: float
    omega_max: float
    margin_m: float
    ceiling_m: float
    tau_source: str = ""
    omega_source: str = ""


DEFAULT_TORQUE_NM = 10.0
"""Per joint, when the model limits neither the actuator's force nor the joint's (announced)."""


def joint_torque_limits(m: mujoco.MjModel, actuator_ids: np.ndarray, joint_ids: np.ndarray) -> tuple[np.ndarray, str]:
    """Per joint the largest torque [N*m] its actuator can apply, and where the numbers came from:
    the actuator's ``forcerange`` (times its gear), else the joint's ``actuatorfrcrange``, else
    :data:`DEFAULT_TORQUE_NM`."""
    tau = np.full(len(joint_ids), DEFAULT_TORQUE_NM)
    sources = []
    for i, (a, j) in enumerate(zip(actuator_ids, joint_ids, strict=True)):
        if m.actuator_forcelimited[a]:
            tau[i] = float(np.max(np.abs(m.actuator_forcerange[a]))) * abs(float(m.actuator_gear[a, 0]))
            sources.append("actuator forcerange")
        elif m.jnt_actfrclimited[j]:
            tau[i] = float(np.max(np.abs(m.jnt_actfrcrange[j])))
            sources.append("joint actuatorfrcrange")
        else:
            sources.append(f"none in the model: {DEFAULT_TORQUE_NM:g} N*m assumed")
    return tau, ", ".join(sorted(set(sources)))


def joint_speed_limits(m: mujoco.MjModel, joint_ids: np.ndarray, tau: np.ndarray,
                       fallback: float) -> tuple[np.ndarray, str]:
    """Per joint the no-load speed [rad/s] of the torque-speed line, ``tau / damping``, where the
    joint is damped (a servo's back-EMF modelled as joint damping); else ``fallback`` (the
    configuration's command rate limit). And where the numbers came from. (A position actuator's
    own ``kv`` is inside its force limit, part of the servo's control law: it limits no speed.)"""
    damping = m.dof_damping[m.jnt_dofadr[joint_ids]]
    omega = np.where(damping > 0, tau / np.maximum(damping, 1e-9), fallback)
    source = ("torque / joint damping" if (damping > 0).all() else
              "control.rate_limit_rad_s (the model's joints are undamped)" if not (damping > 0).any() else
              "torque / joint damping, else control.rate_limit_rad_s")
    return omega, source


@dataclass(frozen=True)
class DirectionLimits:
    """Largest instantaneous impulses [N*s] one direction allows, per strategy set."""

    direction_deg: float
    edge_distance_m: float
    ankle_Ns: float
    ankle_hip_Ns: float
    ankle_hip_arm_Ns: float
    stiff_body_Ns: float
    """``ankle_hip_arm_Ns`` for a body that tips over its foot's edge as one piece, pushed where
    the configuration pushes it (:func:`stiff_body_factor`): what the LIPM's point mass at the
    CoM height does not see, a push above the CoM, and the body's own inertia."""
    one_step_Ns: float | None
    """With one step (ankle, hip and arms before it), where a step was given or computed
    (:func:`one_step_capture`); never below ``ankle_hip_arm_Ns``: a robot need not step."""
    one_step_length_m: float | None = None
    """The step that gives it: how much further along the push the swing foot comes down."""
    one_step_time_s: float | None = None


@dataclass(frozen=True)
class CaptureLimits:
    robot: str
    mass_kg: float
    com_height_m: float
    omega: float
    hip: dict[str, FlywheelLimit]
    arm: dict[str, FlywheelLimit]
    step: dict | None
    """What the one-step figures assume: the model's :class:`~controller.stepping.reach.StepCapability`
    as a dict, or the step given (``length_m``, ``swing_time_s``), or None."""
    duration_s: float
    directions: tuple[DirectionLimits, ...]
    push_height_m: float
    """Height of the configured push point above the soles in the standing pose [m]."""

    def to_dict(self) -> dict:
        return asdict(self)


def flywheel_margin(*, tau_max: float, inertia: float, theta_max: float, omega_max: float,
                    mass: float, omega: float) -> float:
    """CP margin [m] of a time-optimal swing that starts and ends at rest.

    ``Delta = omega / (m g) * integral(e^(-omega t) tau(t) dt)`` for +tau_max until
    the joint reaches its speed limit or half its range, coasting at the speed
    limit, then -tau_max to rest at ``theta_max`` (bang-bang when unlimited).
    """
    if tau_max <= 0 or inertia <= 0 or theta_max <= 0:
        return 0.0
    acc = tau_max / inertia
    t1 = math.sqrt(theta_max / acc)  # bang-bang half time
    if acc * t1 > omega_max:  # speed-limited: accelerate, coast, decelerate
        t1 = omega_max / acc
        coast = (theta_max - acc * t1 * t1) / omega_max
    else:
        coast = 0.0

    def integral(a: float, b: float) -> float:  # of e^(-omega t) over [a, b]
        return (math.exp(-omega * a) - math.exp(-omega * b)) / omega

    total = tau_max * (integral(0.0, t1) - integral(t1 + coast, 2 * t1 + coast))
    return omega / (mass * GRAVITY) * total


def turn_inertias(m: mujoco.MjModel, d: mujoco.MjData, bodies: list[int], point: np.ndarray,
                   axis: np.ndarray, com: np.ndarray) -> tuple[float, float]:
    """For ``bodies`` turning together at 1 rad/s about ``axis`` through ``point``, the rest still:
    their inertia about that axis, and the robot's angular momentum about its CoM ``com`` along it.

    A body's CoM moves at ``axis x (r - point)``, so its share of the centroidal momentum along
    the axis is ``axis.I.axis + m (r - com)_perp . (r - point)_perp`` (perp: across the axis);
    about the pivot it is ``axis.I.axis + m |(r - point)_perp|^2``.
    """
    about_pivot = centroidal = 0.0
    for b in bodies:
        rot = d.ximat[b].reshape(3, 3)
        own = float(axis @ (rot @ np.diag(m.body_inertia[b]) @ rot.T) @ axis)
        r = d.xipos[b] - point
        c = d.xipos[b] - com
        r_perp, c_perp = r - axis * (r @ axis), c - axis * (c @ axis)
        about_pivot += own + m.body_mass[b] * float(r_perp @ r_perp)
        centroidal += own + m.body_mass[b] * float(c_perp @ r_perp)
    return about_pivot, centroidal


def descendants(m: mujoco.MjModel, root: int) -> list[int]:
    out = [root]
    for b in range(root + 1, m.nbody):
        if m.body_parentid[b] in out:
            out.append(b)
    return out


def _group_flywheel(rm: RobotModel, d: mujoco.MjData, config: RobotConfig, key: str,
                    legs: bool) -> FlywheelLimit | None:
    if key not in config.group_keys:
        return None
    m = rm.model
    g = config.group(key)
    idx = rm.group_joint_index[key]
    jids = rm.joint_ids[idx]
    axis = d.xaxis[jids[0]] / np.linalg.norm(d.xaxis[jids[0]])
    if legs:
        # The hip strategy turns everything above the hips about the hip axis.
        leg_bodies = set()
        for j in jids:
            leg_bodies.update(descendants(m, int(m.jnt_bodyid[j])))
        bodies = [b for b in rm.robot_bodies if b not in leg_bodies]
        point = d.xanchor[jids].mean(axis=0)
    else:
        bodies = []
        for j in jids:
            bodies += descendants(m, int(m.jnt_bodyid[j]))
        point = d.xanchor[jids[0]]
    com = d.subtree_com[rm.root_body]
    if legs:
        inertia, centroidal = turn_inertias(m, d, bodies, point, axis, com)
    else:
        per_joint = [turn_inertias(m, d, descendants(m, int(m.jnt_bodyid[j])), d.xanchor[j],
                                    d.xaxis[j] / np.linalg.norm(d.xaxis[j]), com) for j in jids]
        inertia, centroidal = (float(sum(x)) for x in zip(*per_joint, strict=True))
    per_joint_tau, tau_source = joint_torque_limits(m, rm.actuator_ids[idx], jids)
    tau = float(np.sum(per_joint_tau))
    speeds, omega_source = joint_speed_limits(m, jids, per_joint_tau, config.rate_limit_rad_s)
    omega_max = float(np.min(speeds))
    q0 = rm.q_nominal[idx]
    signs = np.array(g.signs)
    # Usable range: from nominal to the nearer joint limit in the direction the law drives.
    room = np.minimum(np.where(signs > 0, rm.q_max[idx] - q0, q0 - rm.q_min[idx]),
                      np.where(signs > 0, q0 - rm.q_min[idx], rm.q_max[idx] - q0))
    theta_max = float(min(np.min(room), math.pi / 2))
    if legs:
        # The hip strategy tilts the trunk with it; past the fall criterion's tilt the robot
        # has fallen (docs/control.md), so a swing can use no more than what is left of it.
        z = d.xmat[rm.root_body].reshape(3, 3)[:, 2]
        theta_max = min(theta_max, max(0.0, config.fall_tilt_rad - math.acos(min(1.0, abs(float(z[2]))))))
    # The centroidal momentum can point against the turn (an arm hanging below its shoulder
    # but above the CoM); the joint turns either way within its range, so its size counts.
    return FlywheelLimit(inertia=float(inertia), centroidal_inertia=abs(float(centroidal)), tau_max=tau,
                         theta_max=theta_max, omega_max=omega_max, margin_m=0.0, ceiling_m=0.0,
                         tau_source=tau_source, omega_source=omega_source)


def duration_factor(omega: float, duration_s: float) -> float:
    """How much more impulse a push of duration T may carry than an instantaneous one.

    From ``F_max = m omega^2 d / (1 - e^(-omega T))``: ``J_max(T) = J_max(0) * omega T / (1 - e^(-omega T))``.
    """
    x = omega * duration_s
    return 1.0 if x < 1e-9 else x / (1.0 - math.exp(-x))


def stiff_body_factor(*, mass: float, com_height: float, inertia: float, push_height: float,
                      duration_s: float) -> float:
    """How much of the LIPM's impulse a stiff body takes when the CoP is at its foot's edge.

    The LIPM is a point mass pushed at its height ``z_c``. A body that tips over the edge as one
    piece turns about it with ``I_p = I_c + m z_c^2`` (``inertia`` = I_c, the whole robot's about
    its CoM in the push's plane), pushed at height ``h``: ``I_p theta'' = m g z_c theta + F h``,
    so with ``w = sqrt(m g z_c / I_p)`` it takes ``J(T) = (m g e / h) T / (1 - e^(-w T))`` where
    the LIPM takes ``(m g e / z_c) T / (1 - e^(-omega T))``. Their ratio, for an instantaneous
    push ``k z_c / h`` with ``k = sqrt(I_p / (m z_c^2))``: below 1 when the push lands higher
    than ``k z_c``, above when lower (the body's inertia makes it tip more slowly).
    """
    omega = math.sqrt(GRAVITY / com_height)
    w = math.sqrt(mass * GRAVITY * com_height / (inertia + mass * com_height * com_height))
    if duration_s <= 0.0:
        return (com_height / push_height) * omega / w
    return (com_height / push_height) * (1.0 - math.exp(-omega * duration_s)) / (1.0 - math.exp(-w * duration_s))


def _push_height(rm: RobotModel, d: mujoco.MjData, config: RobotConfig) -> float:
    """Height [m] of the configured push point above the lowest sole corner, at the pose in ``d``."""
    m, b = rm.model, rm.push_body
    point = (m.site_pos[rm.push_site] if rm.push_site is not None
             else np.asarray(config.push_point) if config.push_point is not None else np.zeros(3))
    floor = float(rm.sole_corners_world_flat(d)[:, 2].min())
    return float((d.xpos[b] + d.xmat[b].reshape(3, 3) @ point)[2]) - floor


def capture_limits(config: RobotConfig, robot_model: RobotModel | None = None, *,
                   directions_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
                   step: StepCapability | None = None, step_length_m: float | None = None,
                   step_time_s: float | None = None, duration_s: float = 0.0) -> CaptureLimits:
    """The capture limits of the configured robot, per push direction.

    Impulses are for pushes of ``duration_s`` (0 = instantaneous, the figures of docs/control.md).
    The one-step limits need a step: the model's (``step``, from
    :func:`controller.stepping.reach.step_capability`) or one given by its length and swing time
    (both); without, they are None.
    """
    if (step_length_m is None) != (step_time_s is None):
        raise ValueError("give both step_length_m and step_time_s, or neither")
    rm = robot_model if robot_model is not None else RobotModel(config)
    stand = rm.standing_pose()
    m = rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = stand.qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mass, z_c = rm.total_mass, stand.com_height
    omega = math.sqrt(GRAVITY / z_c)
    polygon = stand.support_polygon
    ref = stand.feet_center_xy + np.asarray(config.cp_ref_offset_xy)

    hip: dict[str, FlywheelLimit] = {}
    arm: dict[str, FlywheelLimit] = {}
    for plane in ("sagittal", "lateral"):
        for table, names, legs in ((hip, ("hip",), True), (arm, ("shoulder", "elbow"), False)):
            for name in names:
                fw = _group_flywheel(rm, d, config, f"{plane}.{name}", legs)
                if fw is None:
                    continue
                # The torque turns the flywheel at the rate its inertia about the joints allows;
                # of the momentum that turn carries, the centroidal share moves the CMP.
                share = fw.centroidal_inertia / fw.inertia if fw.inertia > 0 else 0.0
                margin = share * flywheel_margin(tau_max=fw.tau_max, inertia=fw.inertia, theta_max=fw.theta_max,
                                                 omega_max=fw.omega_max, mass=mass, omega=omega)
                ceiling = fw.centroidal_inertia * fw.theta_max / (mass * z_c)
                table[f"{plane}.{name}"] = FlywheelLimit(**{**asdict(fw), "margin_m": float(min(margin, ceiling)),
                                                            "ceiling_m": float(ceiling)})

    push_h = _push_height(rm, d, config)
    com = d.subtree_com[rm.root_body].copy()
    bodies = [int(b) for b in rm.robot_bodies]
    # The whole robot turning about its CoM: pitch about y, roll about x.
    stiff = {plane: stiff_body_factor(mass=mass, com_height=z_c, push_height=push_h, duration_s=duration_s,
                                      inertia=turn_inertias(m, d, bodies, com, np.asarray(axis, dtype=float), com)[0])
             for plane, axis in (("sagittal", (0.0, 1.0, 0.0)), ("lateral", (1.0, 0.0, 0.0)))}

    feet = _feet_corners(rm)
    if len(feet) != 2:  # a step is from one foot onto the other
        step, step_length_m = None, None
    left = 0 if len(feet) == 2 and feet[0][:, 1].mean() > feet[1][:, 1].mean() else 1
    out = []
    for deg in directions_deg:
        a = math.radians(deg)
        u = np.array([math.cos(a), math.sin(a)])
        edge = _distance_to_edge(ref, u, polygon)
        plane = "sagittal" if abs(u[0]) >= abs(u[1]) else "lateral"
        d_hip = sum(v.margin_m for k, v in hip.items() if k.startswith(plane))
        d_arm = sum(v.margin_m for k, v in arm.items() if k.startswith(plane))
        mo = mass * omega * duration_factor(omega, duration_s)
        name = (("forward" if u[0] > 0 else "backward") if plane == "sagittal"
                else ("left" if u[1] > 0 else "right"))
        if step is not None:
            moves = [(mv.length_m, mv.swing_time_s, mv.swing_foot) for mv in step.moves[name]]
        elif step_length_m is not None and step_time_s is not None:
            side = left if name == "left" else 1 - left
            moves = [(step_length_m, step_time_s, side if plane == "lateral" else 0)]
        else:
            moves = []
        no_step = edge + d_hip + d_arm
        best: tuple[float, float | None, float | None] = (no_step, None, None)
        axis = np.array([1.0, 0.0]) if plane == "sagittal" else np.array([0.0, 1.0])
        for length, time_s, swing in moves:
            xi = one_step_capture(u, ref, feet[1 - swing], feet[swing] + length * np.sign(axis @ u) * axis,
                                  d_hip + d_arm, omega, time_s)
            if xi > best[0]:
                best = (xi, length, time_s)
        given = {"length_m": step_length_m, "swing_time_s": step_time_s} if step_length_m is not None else None
        out.append(DirectionLimits(direction_deg=deg, edge_distance_m=edge, ankle_Ns=mo * edge,
                                   ankle_hip_Ns=mo * (edge + d_hip), ankle_hip_arm_Ns=mo * no_step,
                                   stiff_body_Ns=mo * no_step * stiff[plane],
                                   one_step_Ns=mo * best[0] if moves else None,
                                   one_step_length_m=best[1], one_step_time_s=best[2]))
    return CaptureLimits(robot=config.name, mass_kg=mass, com_height_m=z_c, omega=omega, hip=hip, arm=arm,
                         step=step.to_dict() if step is not None else given, duration_s=duration_s,
                         directions=tuple(out), push_height_m=push_h)


def one_step_capture(u: np.ndarray, ref: np.ndarray, stance: np.ndarray, landed: np.ndarray, margin_m: float,
                     omega: float, swing_time_s: float) -> float:
    """How far [m] along ``u`` from ``ref`` the CP may start and one step still capture it (LIPM).

    While the swing foot is in the air the CoP is at the stance foot's edge (``stance``, its
    sole corners (k, 2)) along ``u``, ``margin_m`` further with the hip and arm flywheels, and
    the CP runs away from there: ``xi(T) = e + (xi0 - e) e^(omega T)``. The step captures it if
    at touch-down the CP is within the landed foot's edge (``landed``, its corners where it comes
    down) and the same margin: ``xi0 <= e + (h - e) e^(-omega T)``. Forward or back, with both
    feet's edges at ``d`` and a step of ``l``, that is docs/control.md's
    ``d1 = d + Delta + l e^(-omega dt)``; sideways the stance foot is the one away from the
    push, whose edge is the other side's, and a short step captures less than none."""
    e = float(np.max((stance - ref) @ u)) + margin_m
    h = float(np.max((landed - ref) @ u)) + margin_m
    return e + (h - e) * math.exp(-omega * swing_time_s)


def _feet_corners(rm: RobotModel) -> list[np.ndarray]:
    """Per foot, its soles' corners (xy) in the standing pose."""
    m = rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_kinematics(m, d)
    corners = rm.sole_corners_world(d)[:, :, :2]
    return [corners[rm.sole_foot == f].reshape(-1, 2) for f in range(len(rm.foot_body_ids))]


def _distance_to_edge(point: np.ndarray, u: np.ndarray, polygon: np.ndarray) -> float:
    """Distance [m] from ``point`` along ``u`` to the polygon's boundary."""
    best = math.inf
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        e = b - a
        den = u[0] * (-e[1]) - u[1] * (-e[0])
        if abs(den) < 1e-12:
            continue
        rhs = a - point
        t = (rhs[0] * (-e[1]) - rhs[1] * (-e[0])) / den
        s = (u[0] * rhs[1] - u[1] * rhs[0]) / den
        if t >= 0 and -1e-9 <= s <= 1 + 1e-9:
            best = min(best, t)
    return float(best)
