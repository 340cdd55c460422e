"""The robot model as a kinematics library: indices, feet, limits, the standing pose.

:class:`RobotModel` binds a :class:`~controller.config.RobotConfig` to a compiled
MuJoCo model and checks that they agree (every joint exists, is a hinge and is
driven by a position actuator; the feet, soles, IMU site and push body exist).
It never steps physics.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import mujoco
import numpy as np

from controller.config import RobotConfig
from controller.errors import ConfigError

GRAVITY = 9.81
"""[m/s^2]; the estimator and the limits use it, the simulation uses the model's."""

# The 8 corners of a unit box, scaled by a box geom's half sizes.
_BOX_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
)


def load_mj_model(config: RobotConfig) -> mujoco.MjModel:
    """Compile the configuration's model file."""
    try:
        return mujoco.MjModel.from_xml_path(str(config.model_path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise ConfigError(f"cannot load model {config.model_path}: {exc}") from exc


@dataclass(frozen=True)
class StandingPose:
    """The nominal pose with the feet flat on the ground, centred at the origin.

    Attributes:
        qpos: Full qpos, shape (nq,).
        com: CoM [m], shape (3,).
        feet_center_xy: Centre of all sole corners [m], shape (2,), (0, 0) by construction.
        com_height: CoM height above the ground [m].
        support_polygon: CCW hull of all sole corners, the standing support polygon [m], (k, 2).
    """

    qpos: np.ndarray
    com: np.ndarray
    feet_center_xy: np.ndarray
    com_height: float
    support_polygon: np.ndarray


class RobotModel:
    """A configuration bound to a compiled model (kinematics only).

    Args:
        config: The robot configuration.
        model: A compiled model; loaded from ``config.model_path`` when omitted.
            It may hold more bodies than the robot (a push ball); indices stay valid.
    """

    def __init__(self, config: RobotConfig, model: mujoco.MjModel | None = None) -> None:
        self.config = config
        self.model = model if model is not None else load_mj_model(config)
        m = self.model

        def _id(kind: mujoco.mjtObj, name: str, what: str, key: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ConfigError(missing_name(m, config, kind, name, what, key))
            return i

        joint_ids = [_id(mujoco.mjtObj.mjOBJ_JOINT, j, "joint", "joints") for j in config.joints]
        for j, jid in zip(config.joints, joint_ids, strict=True):
            if m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ConfigError(f"{config.name}: joint {j!r} is not a hinge")
        self.joint_ids = np.array(joint_ids)
        self.qpos_adr = m.jnt_qposadr[self.joint_ids].copy()
        self.dof_adr = m.jnt_dofadr[self.joint_ids].copy()

        # One position actuator per configured joint, in joint order.
        act_of_joint = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)
                        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
        missing = [j for j, jid in zip(config.joints, joint_ids, strict=True) if jid not in act_of_joint]
        if missing:
            raise ConfigError(f"{config.name}: no actuator drives joint(s) {', '.join(missing)}")
        self.actuator_ids = np.array([act_of_joint[jid] for jid in joint_ids])

        free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
                and m.body_rootid[m.jnt_bodyid[j]] == m.body_rootid[m.jnt_bodyid[joint_ids[0]]]]
        if not free:
            raise ConfigError(f"{config.name}: the robot has no free joint (a floating base is needed)")
        self.root_joint = free[0]
        self.root_body = int(m.jnt_bodyid[self.root_joint])
        self.root_qpos_adr = int(m.jnt_qposadr[self.root_joint])
        self.root_dof_adr = int(m.jnt_dofadr[self.root_joint])
        # Bodies of the robot (the subtree of the root body), for mass and CoM.
        self.robot_bodies = np.array([b for b in range(m.nbody) if m.body_rootid[b] == self.root_body])
        self.robot_body_names = frozenset(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) for b in self.robot_bodies)
        """The names of the robot's bodies (the floating base's subtree)."""
        self.total_mass = float(m.body_subtreemass[self.root_body])

        self.foot_body_ids = np.array([_id(mujoco.mjtObj.mjOBJ_BODY, b, "body", "feet.bodies")
                                       for b in config.foot_bodies])
        feet = set(self.foot_body_ids.tolist())
        if config.sole_geoms:
            soles = [_id(mujoco.mjtObj.mjOBJ_GEOM, g, "geom", "feet.soles") for g in config.sole_geoms]
        else:
            soles = default_soles(m, feet)
            if not soles:
                raise ConfigError(f"{config.name}: the foot bodies {', '.join(config.foot_bodies)} have no "
                                  "collision geoms to stand on (name them in feet.soles)")
        for g in soles:
            if m.geom_bodyid[g] not in feet:
                raise ConfigError(f"{config.name}: feet.soles: geom {m.geom(g).name!r} is not on a foot body")
        self.sole_geom_ids = np.array(soles)
        # Which foot each sole belongs to (index into foot_body_ids).
        self.sole_foot = np.array([list(self.foot_body_ids).index(m.geom_bodyid[g]) for g in soles])
        # Corners of every sole in its geom frame, shape (n_soles, 8, 3).
        self.sole_corners_local = np.stack([sole_corners(m, g) for g in soles])

        self.imu_site = _id(mujoco.mjtObj.mjOBJ_SITE, config.imu_site, "site", "imu.site")
        self.push_body = _id(mujoco.mjtObj.mjOBJ_BODY, config.push_body, "body", "push.body")
        self.push_site = (_id(mujoco.mjtObj.mjOBJ_SITE, config.push_site, "site", "push.site")
                          if config.push_site else None)

        # Joint limits [rad], intersected with the actuator control range.
        lo = np.full(len(joint_ids), -np.inf)
        hi = np.full(len(joint_ids), np.inf)
        limited = m.jnt_limited[self.joint_ids].astype(bool)
        lo[limited] = m.jnt_range[self.joint_ids[limited], 0]
        hi[limited] = m.jnt_range[self.joint_ids[limited], 1]
        ctrl_limited = m.actuator_ctrllimited[self.actuator_ids].astype(bool)
        lo[ctrl_limited] = np.maximum(lo[ctrl_limited], m.actuator_ctrlrange[self.actuator_ids[ctrl_limited], 0])
        hi[ctrl_limited] = np.minimum(hi[ctrl_limited], m.actuator_ctrlrange[self.actuator_ids[ctrl_limited], 1])
        self.q_min, self.q_max = lo, hi

        self.q_nominal = np.array(config.nominal_vector())
        outside = (self.q_nominal < self.q_min) | (self.q_nominal > self.q_max)
        if outside.any():
            names = [config.joints[i] for i in np.flatnonzero(outside)]
            raise ConfigError(f"{config.name}: nominal pose outside joint limits for {', '.join(names)}")
        self.group_joint_index = {
            g.key: np.array([config.joints.index(j) for j in g.joints]) for g in config.groups
        }
        self._standing: StandingPose | None = None

    @property
    def n_joints(self) -> int:
        return len(self.joint_ids)

    def sole_corners_world(self, data: mujoco.MjData) -> np.ndarray:
        """Sole corners in the world after kinematics, shape (n_soles, 8, 3)."""
        xpos = data.geom_xpos[self.sole_geom_ids]
        xmat = data.geom_xmat[self.sole_geom_ids].reshape(-1, 3, 3)
        return xpos[:, None, :] + np.einsum("gij,gkj->gki", xmat, self.sole_corners_local)

    def sole_corners_world_flat(self, data: mujoco.MjData) -> np.ndarray:
        """Sole corners in the world after kinematics, flattened to (n_soles * 8, 3)."""
        return self.sole_corners_world(data).reshape(-1, 3)

    def com(self, data: mujoco.MjData) -> np.ndarray:
        """Whole-robot CoM [m] after kinematics, shape (3,)."""
        masses = self.model.body_mass[self.robot_bodies]
        return masses @ data.xipos[self.robot_bodies] / masses.sum()

    def standing_pose(self) -> StandingPose:
        """Nominal pose, upright, soles on z = 0, feet centred on the origin (cached)."""
        if self._standing is None:
            m = self.model
            d = mujoco.MjData(m)
            qpos = m.qpos0.copy()
            qpos[self.qpos_adr] = self.q_nominal
            a = self.root_qpos_adr
            qpos[a:a + 3] = 0.0
            qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            corners = self.sole_corners_world(d).reshape(-1, 3)
            shift = np.array([-corners[:, 0].mean(), -corners[:, 1].mean(), -corners[:, 2].min()])
            qpos[a:a + 3] += shift
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            com = self.com(d)
            corners = self.sole_corners_world(d).reshape(-1, 3)
            self._standing = StandingPose(qpos=qpos, com=com, feet_center_xy=corners[:, :2].mean(axis=0),
                                          com_height=float(com[2]), support_polygon=convex_hull_xy(corners[:, :2]))
        return self._standing


def missing_name(m: mujoco.MjModel, config: RobotConfig, kind: mujoco.mjtObj, name: str, what: str,
                 key: str) -> str:
    """The error for a configured name the model lacks: the file, the key and the nearest names."""
    names = [mujoco.mj_id2name(m, kind, i) or "" for i in range(_count(m, kind))]
    near = difflib.get_close_matches(name, [n for n in names if n], n=3, cutoff=0.5)
    where = f"{config.config_path}: {key}" if config.config_path else f"{config.name}: {key}"
    hint = f"; nearest: {', '.join(near)}" if near else ""
    return f"{where}: the model {config.model_path.name} has no {what} named {name!r}{hint}"


def _count(m: mujoco.MjModel, kind: mujoco.mjtObj) -> int:
    return {mujoco.mjtObj.mjOBJ_JOINT: m.njnt, mujoco.mjtObj.mjOBJ_BODY: m.nbody,
            mujoco.mjtObj.mjOBJ_GEOM: m.ngeom, mujoco.mjtObj.mjOBJ_SITE: m.nsite}[kind]


def default_soles(m: mujoco.MjModel, feet: set[int]) -> list[int]:
    """The geoms a foot stands on when none are named: its box geoms (a sole plate), or else
    every collision geom of the foot bodies (the G1's contact spheres, a mesh)."""
    on_feet = [g for g in range(m.ngeom) if m.geom_bodyid[g] in feet]
    boxes = [g for g in on_feet if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    return boxes or [g for g in on_feet if m.geom_contype[g] or m.geom_conaffinity[g]]


def sole_corners(m: mujoco.MjModel, g: int) -> np.ndarray:
    """Eight points in a sole geom's frame that bound where it touches the floor, shape (8, 3):
    a box's corners, a sphere's lowest point, or the corners of any other geom's bounding box."""
    kind = m.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return _BOX_CORNERS * m.geom_size[g]
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.tile([0.0, 0.0, -float(m.geom_size[g, 0])], (8, 1))
    centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
    return centre + _BOX_CORNERS * half


def convex_hull_xy(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Andrew's monotone chain), shape (k, 2).

    Written on Python floats: for the tens of sole corners it sees, that is several
    times faster than numpy's per-call overhead.
    """
    pts = sorted({(round(x, 9), round(y, 9)) for x, y in np.asarray(points, dtype=float)[:, :2].tolist()})
    if len(pts) <= 2:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def signed_distance_to_polygon(point: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance [m] from a point to a CCW convex polygon: negative inside."""
    if len(polygon) < 3:
        return float(np.min(np.linalg.norm(polygon - point, axis=1))) if len(polygon) else np.inf
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    edge = b - a
    normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / np.linalg.norm(edge, axis=1)[:, None]
    side = np.einsum("ij,ij->i", point - a, normal)  # > 0 outside that edge
    if side.max() <= 0:
        return float(side.max())
    t = np.clip(np.einsum("ij,ij->i", point - a, edge) / np.einsum("ij,ij->i", edge, edge), 0.0, 1.0)
    closest = a + t[:, None] * edge
    return float(np.min(np.linalg.norm(closest - point, axis=1)))


def signed_distances_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """:func:`signed_distance_to_polygon` for many points at once, (n, 2) -> (n,); NaN rows stay NaN."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(polygon) < 3:
        return np.array([signed_distance_to_polygon(p, polygon) if np.isfinite(p).all() else np.nan
                         for p in points])
    a = polygon
    edge = np.roll(polygon, -1, axis=0) - a  # (k, 2)
    length = np.linalg.norm(edge, axis=1)
    normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / length[:, None]
    rel = points[:, None, :] - a[None, :, :]  # (n, k, 2)
    side = np.einsum("nkj,kj->nk", rel, normal).max(axis=1)  # > 0 outside some edge
    t = np.clip(np.einsum("nkj,kj->nk", rel, edge) / (length * length), 0.0, 1.0)
    gap = rel - t[:, :, None] * edge[None, :, :]
    dist = np.sqrt((gap * gap).sum(axis=2)).min(axis=1)
    return np.where(side <= 0, side, dist)
