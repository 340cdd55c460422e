"""The scene around a robot model: a floor under a robot file that brings none."""

from __future__ import annotations

import warnings

import mujoco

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
