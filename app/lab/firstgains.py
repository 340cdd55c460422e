"""First gains for a robot nobody has tuned, from its model alone (docs/first-gains.md).

Each group's kp says how far its joints turn per metre of CP error. Sized from the model:

- **ankle** (CoP control): ``kp = A / z_c``. Turning the ankles by ``theta`` leans the body so
  that the CoM moves by about ``z_c * theta``; ``A`` is the CoM shift asked per metre of CP
  error, the same number for every robot.
- **hip, shoulder, elbow** (CMP control): ``kp = min(theta_max, THETA) / (F * edge)``. The
  group reaches its usable swing (``theta_max`` from the nominal pose to the nearer joint
  limit, as ``pushlab limits`` computes it, capped at ``THETA``) when the CP error is the
  share ``F`` of the distance from the reference to the support polygon's edge in that plane:
  a flywheel helps most when it turns fully before the CP reaches the edge.
  An arm on a position servo also moves the CoM by where its mass goes; a heavy arm would
  shift it more than the ankles do, so its kp is also held to ``B / |dc/dtheta|`` (``dc/dtheta``
  the CoM's shift per rad of the group, from the kinematics): at most ``B`` metres of CoM shift
  per metre of CP error.
- **kd** = ``ZETA * kp / omega`` for every group: the CP error's rate is scaled by the time
  constant ``1 / omega`` of the LIPM.

The bounds that the dashboard's sliders and the tuner use are ``BOUND`` times these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from controller.config import JointGroup, RobotConfig
from controller.limits import capture_limits
from controller.model import RobotModel

A = 1.5
"""CoM shift [m] per metre of CP error that the ankles are asked for."""
THETA = {"hip": 0.6, "shoulder": 1.5, "elbow": 1.0}
"""Cap of each CMP group's usable swing [rad]."""
F = {"hip": 1.0, "shoulder": 0.6, "elbow": 0.6}
"""Share of the distance to the edge at which a CMP group reaches its swing."""
LATERAL = 0.5
"""Sideways every kp is this share of the rule's: two feet apart stand wide, and rolling the hips
and ankles in double support shifts the pelvis more than it tilts it."""
B = 0.5
"""Most CoM shift [m] per metre of CP error that an arm group may make."""
ZETA = 0.5
BOUND = 4.0


@dataclass(frozen=True)
class FirstGain:
    key: str
    kp: float
    kd: float
    kp_max: float
    kd_max: float
    why: str


def _round(x: float) -> float:
    return float(f"{x:.3g}")


def first_gains(config: RobotConfig, rm: RobotModel | None = None) -> dict[str, FirstGain]:
    """The model-based gains of every group of ``config`` (its own kp/kd are not read)."""
    rm = rm if rm is not None else RobotModel(config)
    lim = capture_limits(config, rm, directions_deg=(0.0, 90.0, 180.0, 270.0))
    z_c, omega = lim.com_height_m, lim.omega
    edge = {"sagittal": min(d.edge_distance_m for d in lim.directions if d.direction_deg in (0.0, 180.0)),
            "lateral": min(d.edge_distance_m for d in lim.directions if d.direction_deg in (90.0, 270.0))}
    flywheels = {**lim.hip, **lim.arm}
    out = {}
    for g in config.groups:
        share = LATERAL if g.plane == "lateral" else 1.0
        if g.name == "ankle":
            kp = share * A / z_c
            why = f"{share:g} * A {A:g} / z_c {z_c:.3f} m"
        else:
            fw = flywheels.get(g.key)
            theta = min(fw.theta_max if fw else math.pi / 2, THETA[g.name])
            kp = share * theta / (F[g.name] * edge[g.plane])
            why = f"{share:g} * swing {theta:.2f} rad / ({F[g.name]:g} * edge {edge[g.plane]:.3f} m)"
            if g.name in ("shoulder", "elbow"):
                shift = com_shift_per_rad(rm, g)
                if shift > 0 and B / shift < kp:
                    kp = B / shift
                    why = f"B {B:g} / CoM shift {shift:.4f} m/rad (below {why})"
        kd = ZETA * kp / omega
        out[g.key] = FirstGain(key=g.key, kp=_round(kp), kd=_round(kd), kp_max=_round(BOUND * kp),
                               kd_max=_round(BOUND * kd), why=f"kp = {why}; kd = {ZETA:g} * kp / omega {omega:.2f}")
    return out


def com_shift_per_rad(rm: RobotModel, group: JointGroup) -> float:
    """How far the CoM moves [m] along the group's plane per rad of the group (all its joints
    with their signs), the rest of the robot still, at the standing pose."""
    m = rm.model
    d = mujoco.MjData(m)
    axis = 0 if group.plane == "sagittal" else 1
    idx = rm.group_joint_index[group.key]
    step = 1e-3

    def com(delta: float) -> float:
        d.qpos[:] = rm.standing_pose().qpos
        d.qpos[rm.qpos_adr[idx]] += delta * np.asarray(group.signs)
        mujoco.mj_kinematics(m, d)
        return float(rm.com(d)[axis])

    return abs(com(step) - com(-step)) / (2 * step)
