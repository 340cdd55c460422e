"""Turning the MuJoCo model's geoms and the support polygons into viser scene nodes."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import viser


def capsule_mesh(radius: float, half_length: float, n: int = 16, rings: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z: vertices (k, 3), faces (m, 3)."""
    rows = []
    for i in range(rings + 1):  # top hemisphere, pole to equator
        phi = (math.pi / 2) * (1 - i / rings)
        rows.append((radius * math.cos(phi), half_length + radius * math.sin(phi)))
    for i in range(rings + 1):  # bottom hemisphere, equator to pole
        phi = -(math.pi / 2) * (i / rings)
        rows.append((radius * math.cos(phi), -half_length + radius * math.sin(phi)))
    theta = np.linspace(0, 2 * math.pi, n, endpoint=False)
    verts = np.array([[r * math.cos(t), r * math.sin(t), z] for r, z in rows for t in theta])
    faces = []
    for i in range(len(rows) - 1):
        for j in range(n):
            a, b = i * n + j, i * n + (j + 1) % n
            c, d = (i + 1) * n + j, (i + 1) * n + (j + 1) % n
            faces += [(a, c, b), (b, c, d)]
    return verts, np.array(faces, dtype=np.int32)


def polygon_segments(poly: np.ndarray, z: float) -> np.ndarray:
    """Closed polygon as line segments (k, 2, 3) at height ``z``."""
    if len(poly) < 2:
        return np.zeros((0, 2, 3))
    p = np.column_stack([poly, np.full(len(poly), z)])
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def add_geom(s: viser.SceneApi, m: mujoco.MjModel, name: str, g: int) -> None:
    """The model's geom ``g`` as a scene node ``name`` (boxes, spheres, capsules, cylinders, ellipsoids, meshes)."""
    kind = int(m.geom_type[g])
    size = m.geom_size[g]
    rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
    r, gr, b = (int(255 * min(1.0, c * 1.0 + 0.15)) for c in rgba[:3])
    color = (r, gr, b)
    pose: dict[str, Any] = {"position": tuple(m.geom_pos[g]), "wxyz": tuple(m.geom_quat[g])}
    T = mujoco.mjtGeom
    if kind == T.mjGEOM_BOX:
        s.add_box(name, color=color, dimensions=tuple(2 * size), **pose)
    elif kind == T.mjGEOM_SPHERE:
        s.add_icosphere(name, radius=float(size[0]), color=color, **pose)
    elif kind in (T.mjGEOM_CAPSULE, T.mjGEOM_CYLINDER):
        radius, half = float(size[0]), float(size[1])
        if kind == T.mjGEOM_CAPSULE:
            verts, faces = capsule_mesh(radius, half)
        else:
            verts, faces = capsule_mesh(radius, half, rings=1)
            verts[:, 2] = np.clip(verts[:, 2], -half, half)
        s.add_mesh_simple(name, verts, faces, color=color, flat_shading=False, **pose)
    elif kind == T.mjGEOM_ELLIPSOID:
        s.add_icosphere(name, radius=1.0, color=color, scale=tuple(size), **pose)
    elif kind == T.mjGEOM_MESH:
        mid = int(m.geom_dataid[g])
        va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
        s.add_mesh_simple(name, m.mesh_vert[va:va + vn].copy(), m.mesh_face[fa:fa + fn].copy(), color=color,
                          flat_shading=True, **pose)
