"""The scene around a robot model: a floor under a robot file that brings none, and the paper's
swinging push ball."""

from __future__ import annotations

import math
import warnings

import mujoco
import numpy as np

from backends.base import BallPush
from controller.config import RobotConfig
from controller.model import RobotModel

ADDED_FLOOR = "pushlab_floor"
"""The plane added under a model that has no floor."""


def has_floor(spec: mujoco.MjSpec) -> bool:
    """Whether anything on the world body can collide: the floor a robot stands on."""
    return any(g.contype or g.conaffinity for g in spec.worldbody.geoms)


def add_floor_if_missing(spec: mujoco.MjSpec, model_name: str) -> bool:
    """Give a robot file alone (no scene around it) the plane a MuJoCo Menagerie ``scene.xml``
    would, and say so (``pushlab robot check`` reports it too). Returns whether it added one."""
    if has_floor(spec):
        return False
    warnings.warn(f"{model_name} has no floor (no geom on the world body): pushlab adds a plane at z = 0; "
                  "pass the scene file that includes the robot to silence this", stacklevel=3)
    # It collides with every geom that collides with anything, whatever bits the model uses.
    contype = conaffinity = 0
    for g in spec.geoms:
        contype, conaffinity = contype | g.conaffinity, conaffinity | g.contype
    spec.worldbody.add_geom(name=ADDED_FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05],
                            contype=contype, conaffinity=conaffinity)
    return True


def add_push_ball(spec: mujoco.MjSpec, config: RobotConfig, ball: BallPush) -> None:
    """A pendulum whose ball, hanging at rest, just touches the push body from behind."""
    rm = RobotModel(config)
    stand = rm.standing_pose()
    d = mujoco.MjData(rm.model)
    d.qpos[:] = stand.qpos
    mujoco.mj_kinematics(rm.model, d)
    a = math.radians(ball.direction_deg)
    u = np.array([math.cos(a), math.sin(a), 0.0])
    if rm.push_site is not None:
        p0 = d.site_xpos[rm.push_site]
    else:
        local = np.array(config.push_point) if config.push_point is not None else np.zeros(3)
        p0 = d.xpos[rm.push_body] + d.xmat[rm.push_body].reshape(3, 3) @ local
    # The rear surface of the push body's geoms along -u (their bounding boxes).
    m = rm.model
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == rm.push_body and m.geom_contype[g]]
    rear = min(
        float((d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ (m.geom_aabb[g, :3] + s * m.geom_aabb[g, 3:]))
               @ u)
        for g in geoms for s in np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
    ) if geoms else float(p0 @ u) - 0.05
    hang = p0 + u * (rear - float(p0 @ u) - ball.radius - 0.002)
    pivot = hang + np.array([0.0, 0.0, ball.length])
    body = spec.worldbody.add_body(name="push_ball_pivot", pos=pivot.tolist())
    body.add_joint(name="push_ball_hinge", type=mujoco.mjtJoint.mjJNT_HINGE,
                   axis=np.cross([0.0, 0.0, 1.0], u).tolist(), damping=0.0)
    body.add_geom(name="push_ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ball.radius, 0, 0],
                  pos=[0, 0, -ball.length], mass=ball.mass, contype=1, conaffinity=1,
                  rgba=[0.85, 0.1, 0.1, 1.0], solref=[0.004, 1.0])
    body.add_geom(name="push_ball_rope", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.002, 0, 0],
                  fromto=[0, 0, 0, 0, 0, -ball.length], mass=1e-6, contype=0, conaffinity=0,
                  rgba=[0.8, 0.8, 0.8, 1.0])
