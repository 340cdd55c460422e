"""A humanoid's anatomy read from its MuJoCo model alone: feet, legs, arms, waist, each joint's
role and plane, and the sign with which each balance group must move (``pushlab robot init``).

Nothing here knows a robot by name. The feet are the bodies lowest in the standing pose, one
per branch of the tree below the floating base; a leg is the chain of hinges from the base to
a foot, an arm a chain that ends far out to one side; the joints both arms share are the
waist. A joint's plane is its axis in the world frame at the nominal pose (about y: pitch,
about x: roll, about z: yaw); its role is its place in its chain. A group's signs are
computed, never guessed: each joint is turned a little with the standing foot held where it
is, and the sign is the direction in which the turn moves the CoM (ankles, arms) or makes
centroidal angular momentum (hips) against the CP error (docs/control.md, "Signs");
:mod:`app.lab.signs` then confirms each group in closed loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controller.errors import ConfigError

KEYFRAME_NAMES = ("stand", "standing", "home", "init", "default")
"""Keyframes taken as the nominal pose, in this order of preference (else the first one)."""
OBLIQUE = 0.8
"""A joint axis whose largest world component is below this is reported as oblique."""
ARM_DROP = 0.85
"""With no keyframe, arms held out sideways are lowered this share of the way to hanging (the
rest keeps them clear of the body)."""
PROBE_RAD = 1e-3


@dataclass
class Joint:
    name: str
    id: int
    plane: str  # "pitch", "roll" or "yaw"
    limb: str = ""  # "left leg", "right arm", "waist", "head"
    role: str = ""  # "hip", "knee", "ankle", "shoulder", "elbow", "wrist", "waist", "head"
    axis: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class Anatomy:
    """What :func:`read_anatomy` found. ``groups`` maps ``"plane.group"`` to joint -> sign."""

    model: mujoco.MjModel
    root_body: int
    joints: list[Joint]
    nominal: dict[str, float]
    nominal_source: str
    feet: list[str]
    torso: str
    groups: dict[str, dict[str, int]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def joint(self, name: str) -> Joint:
        return next(j for j in self.joints if j.name == name)


def _name(m: mujoco.MjModel, kind: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(m, kind, i) or f"#{i}"


def _path(m: mujoco.MjModel, body: int, root: int) -> list[int]:
    """Bodies from ``root`` down to ``body`` (both included)."""
    out = [body]
    while out[-1] != root and out[-1] != 0:
        out.append(int(m.body_parentid[out[-1]]))
    return out[::-1]


def _hinges_on(m: mujoco.MjModel, bodies: list[int], actuated: set[int]) -> list[int]:
    return [j for b in bodies for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
            if j in actuated]


def _forward(m: mujoco.MjModel, d: mujoco.MjData, qpos: np.ndarray) -> None:
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)


def _geom_bottom(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(d.geom_xpos[g, 2] - m.geom_size[g, 0])
    centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
    corners = centre + np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    world = d.geom_xpos[g] + corners @ d.geom_xmat[g].reshape(3, 3).T
    return float(world[:, 2].min())


def read_anatomy(model_path: str) -> Anatomy:
    """Read the anatomy of the humanoid in ``model_path`` (an MJCF with one floating base)."""
    try:
        m = mujoco.MjModel.from_xml_path(model_path)
    except Exception as exc:
        raise ConfigError(f"cannot load model {model_path}: {exc}") from exc
    free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not free:
        raise ConfigError(f"{model_path}: the model has no free joint (a floating base is needed)")
    root = int(m.jnt_bodyid[free[0]])
    robot = [b for b in range(m.nbody) if m.body_rootid[b] == root]
    warnings: list[str] = []
    driven = {int(m.actuator_trnid[a, 0]) for a in range(m.nu) if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
              and m.body_rootid[m.jnt_bodyid[j]] == root]
    actuated = {j for j in hinges if j in driven}
    passive = [_name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinges if j not in driven]
    if passive:
        warnings.append(f"joints with no actuator, left out of the configuration: {', '.join(passive)}")
    if not actuated:
        raise ConfigError(f"{model_path}: no hinge joint of the robot is driven by an actuator")

    d = mujoco.MjData(m)
    nominal_q, nominal_source = _keyframe_pose(m, actuated)
    qpos = _upright(m, free[0], nominal_q)
    _forward(m, d, qpos)

    feet = _find_feet(m, d, robot, root, warnings)
    joints: dict[int, Joint] = {}
    for j in sorted(actuated):
        ax = d.xaxis[j] / max(np.linalg.norm(d.xaxis[j]), 1e-12)
        k = int(np.argmax(np.abs(ax)))
        plane = ("roll", "pitch", "yaw")[k]
        if abs(ax[k]) < OBLIQUE:
            warnings.append(f"joint {_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}: axis {np.round(ax, 2).tolist()} is "
                            f"oblique at the nominal pose, taken as {plane}")
        joints[j] = Joint(_name(m, mujoco.mjtObj.mjOBJ_JOINT, j), j, plane, axis=tuple(np.round(ax, 3).tolist()))

    sole_z = min(_geom_bottom(m, d, g) for g in range(m.ngeom) if m.geom_bodyid[g] in feet
                 and (m.geom_contype[g] or m.geom_conaffinity[g]))
    for f in feet:
        _label_leg(m, d, [joints[j] for j in _hinges_on(m, _path(m, f, root), actuated)],
                   "left" if d.xpos[f, 1] > d.xpos[root, 1] else "right", sole_z, warnings)
    arms = _find_arms(m, d, robot, root, feet, actuated)
    torso = root
    if len(arms) == 2:
        paths = [_path(m, leaf, root) for leaf in arms]
        shared = [a for a, b in zip(*paths, strict=False) if a == b]
        torso = shared[-1]
        waist = _hinges_on(m, shared, actuated)
        for j in waist:
            joints[j].limb, joints[j].role = "waist", "waist"
        for leaf, path in zip(arms, paths, strict=True):
            side = "left" if d.xpos[leaf, 1] > d.xpos[root, 1] else "right"
            _label_arm([joints[j] for j in _hinges_on(m, path, actuated) if j not in waist], side)
    else:
        warnings.append(f"found {len(arms)} arms, not two: no shoulder or elbow groups")
    for joint in joints.values():
        if not joint.limb:
            above = d.xpos[m.jnt_bodyid[joint.id], 2] > d.xpos[torso, 2]
            joint.limb, joint.role = "head" if above else "body", "other"

    anatomy = Anatomy(model=m, root_body=root, joints=[joints[j] for j in sorted(joints)],
                      nominal={joints[j].name: float(nominal_q[m.jnt_qposadr[j]]) for j in sorted(joints)},
                      nominal_source=nominal_source, feet=[_name(m, mujoco.mjtObj.mjOBJ_BODY, f) for f in feet],
                      torso=_name(m, mujoco.mjtObj.mjOBJ_BODY, torso), warnings=warnings)
    if nominal_source == "zero" and len(arms) == 2:
        _lower_arms(anatomy, free[0])
    anatomy.groups = _signed_groups(anatomy, free[0])
    return anatomy


def _keyframe_pose(m: mujoco.MjModel, actuated: set[int]) -> tuple[np.ndarray, str]:
    """qpos of the standing keyframe, or the model's zero pose (joints clipped into range)."""
    names = [_name(m, mujoco.mjtObj.mjOBJ_KEY, k) for k in range(m.nkey)]
    for wanted in KEYFRAME_NAMES:
        if wanted in names:
            k = names.index(wanted)
            return m.key_qpos[k].copy(), f"keyframe {wanted!r}"
    if m.nkey:
        return m.key_qpos[0].copy(), f"keyframe {names[0]!r}"
    q = m.qpos0.copy()
    for j in actuated:
        if m.jnt_limited[j]:
            a = m.jnt_qposadr[j]
            q[a] = min(max(0.0, m.jnt_range[j, 0]), m.jnt_range[j, 1])
    return q, "zero"


def _upright(m: mujoco.MjModel, free: int, q: np.ndarray) -> np.ndarray:
    q = q.copy()
    a = m.jnt_qposadr[free]
    q[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
    return q


def _find_feet(m: mujoco.MjModel, d: mujoco.MjData, robot: list[int], root: int, warnings: list[str]) -> list[int]:
    """The lowest collision bodies, one per branch below the base: left first."""
    bottoms: dict[int, float] = {}
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b in robot and b != root and (m.geom_contype[g] or m.geom_conaffinity[g]):
            bottoms[b] = min(bottoms.get(b, math.inf), _geom_bottom(m, d, g))
    if not bottoms:
        raise ConfigError("the robot has no collision geoms to stand on")
    low = min(bottoms.values())
    height = float(d.subtree_com[root, 2] - low)
    near = [b for b, z in bottoms.items() if z <= low + max(0.01, 0.02 * height)]
    by_branch: dict[int, int] = {}
    for b in near:
        branch = _path(m, b, root)[1]
        if branch not in by_branch or len(_path(m, b, root)) < len(_path(m, by_branch[branch], root)):
            by_branch[branch] = b
    feet = sorted(by_branch.values(), key=lambda b: -d.xpos[b, 1])
    if len(feet) != 2:
        names = ", ".join(_name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in feet)
        raise ConfigError(f"expected two feet (the lowest bodies in the standing pose, one per leg), found "
                          f"{len(feet)}: {names}; name them in [feet] bodies")
    return feet


def _label_leg(m: mujoco.MjModel, d: mujoco.MjData, chain: list[Joint], side: str, sole_z: float,
               warnings: list[str]) -> None:
    """Hip, knee and ankle along a leg's chain (base to foot)."""
    for j in chain:
        j.limb = f"{side} leg"
    pitch = [j for j in chain if j.plane == "pitch"]
    roll = [j for j in chain if j.plane == "roll"]
    for j in chain:
        if j.plane == "yaw":
            j.role = "hip"
    if len(pitch) >= 2:
        pitch[0].role, pitch[-1].role = "hip", "ankle"
        for j in pitch[1:-1]:
            j.role = "knee"
    elif pitch:
        warnings.append(f"the {side} leg has one pitch joint ({pitch[0].name}): taken as the ankle")
        pitch[0].role = "ankle"
    if len(roll) >= 2:
        roll[0].role, roll[-1].role = "hip", "ankle"
        for j in roll[1:-1]:
            j.role = "knee"
    elif roll:
        hip_z = d.xanchor[chain[0].id, 2]
        low = d.xanchor[roll[0].id, 2] - sole_z < 0.3 * (hip_z - sole_z)
        roll[0].role = "ankle" if low else "hip"


def _find_arms(m: mujoco.MjModel, d: mujoco.MjData, robot: list[int], root: int, feet: list[int],
               actuated: set[int]) -> list[int]:
    """The end bodies of the two arms: leaves off the legs, far out to each side (left first)."""
    leg_branches = {_path(m, f, root)[1] for f in feet}
    parents = {int(m.body_parentid[b]) for b in robot}
    leaves = [b for b in robot if b not in parents and b != root and _path(m, b, root)[1] not in leg_branches
              and _hinges_on(m, _path(m, b, root), actuated)]
    half = float(np.mean([abs(d.xpos[f, 1] - d.xpos[root, 1]) for f in feet]))
    best: dict[str, tuple[int, int]] = {}
    for leaf in leaves:
        y = float(d.subtree_com[leaf, 1] - d.xpos[root, 1])
        if abs(y) < 0.75 * half:
            continue
        side = "left" if y > 0 else "right"
        depth = len(_path(m, leaf, root))
        if side not in best or depth > best[side][1]:
            best[side] = (leaf, depth)
    return [best[s][0] for s in ("left", "right") if s in best]


def _label_arm(chain: list[Joint], side: str) -> None:
    """Shoulder (first pitch, first roll), elbow (second pitch), wrist (the rest)."""
    pitch_seen = roll_seen = 0
    for j in chain:
        j.limb = f"{side} arm"
        if j.plane == "pitch":
            j.role = ("shoulder", "elbow")[pitch_seen] if pitch_seen < 2 else "wrist"
            pitch_seen += 1
        elif j.plane == "roll":
            j.role = "shoulder" if roll_seen == 0 else "wrist"
            roll_seen += 1
        else:
            j.role = "shoulder" if pitch_seen + roll_seen < 2 else "wrist"


def _anchored(m: mujoco.MjModel, d: mujoco.MjData, q0: np.ndarray, adr: int, delta: float, free: int,
              anchor: int) -> np.ndarray:
    """qpos with one joint turned by ``delta`` and the base moved so ``anchor`` (a foot) stays put."""
    _forward(m, d, q0)
    p0, r0 = d.xpos[anchor].copy(), d.xmat[anchor].reshape(3, 3).copy()
    q1 = q0.copy()
    q1[adr] += delta
    _forward(m, d, q1)
    p1, r1 = d.xpos[anchor].copy(), d.xmat[anchor].reshape(3, 3).copy()
    fix = r0 @ r1.T
    a = m.jnt_qposadr[free]
    base_r = np.zeros(9)
    mujoco.mju_quat2Mat(base_r, q1[a + 3:a + 7])
    q1[a:a + 3] = fix @ (q1[a:a + 3] - p1) + p0
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (fix @ base_r.reshape(3, 3)).ravel())
    q1[a + 3:a + 7] = quat
    return q1


def _response(an: Anatomy, joint: Joint, free: int) -> tuple[np.ndarray, np.ndarray]:
    """CoM shift [m] and centroidal angular momentum [kg*m^2/s] per rad of ``joint``, the foot
    of its own leg (or the left foot) held still."""
    m = an.model
    d = mujoco.MjData(m)
    q0 = _upright(m, free, m.qpos0)
    for j in an.joints:
        q0[m.jnt_qposadr[j.id]] = an.nominal[j.name]
    side = "right" if joint.limb == "right leg" else "left"
    anchor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, an.feet[0 if side == "left" else 1])
    _forward(m, d, q0)
    c0 = d.subtree_com[an.root_body].copy()
    q1 = _anchored(m, d, q0, int(m.jnt_qposadr[joint.id]), PROBE_RAD, free, anchor)
    _forward(m, d, q1)
    c1 = d.subtree_com[an.root_body].copy()
    v = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, v, 1.0, q0, q1)
    d.qpos[:] = q0
    d.qvel[:] = v / PROBE_RAD
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    return (c1 - c0) / PROBE_RAD, d.subtree_angmom[an.root_body].copy()


def _signed_groups(an: Anatomy, free: int) -> dict[str, dict[str, int]]:
    """Every balance group with each joint's sign from the kinematics (docs/control.md, "Signs").

    A positive law output answers a CP behind the reference. With the foot of its leg held,
    an ankle turn leans the whole body: its sign is the direction in which the CoM moves
    (+x sagittal, +y lateral), which loads the heel (the CoP moves back) while it accelerates.
    An arm on a position servo acts the same way, by where its mass goes. A hip turns the
    upper body: its sign is the one whose centroidal angular momentum moves the CMP back
    (about -y sagittal, +x lateral). :mod:`app.lab.signs` then checks each group in closed loop.
    """
    groups: dict[str, dict[str, int]] = {}
    wanted = (("sagittal", "pitch", ("ankle", "hip", "shoulder", "elbow")),
              ("lateral", "roll", ("ankle", "hip", "shoulder")))
    for plane, axis_name, names in wanted:
        k = 0 if plane == "sagittal" else 1
        for gname in names:
            members = [j for j in an.joints if j.plane == axis_name and j.role == gname
                       and (j.limb.endswith("leg") if gname in ("ankle", "hip") else j.limb.endswith("arm"))]
            signs = {}
            for j in members:
                dcom, momentum = _response(an, j, free)
                value = (-momentum[1] if plane == "sagittal" else momentum[0]) if gname == "hip" else dcom[k]
                if abs(value) < 1e-9:
                    an.warnings.append(f"{plane}.{gname}: {j.name} moves neither the CoM nor the momentum; left out")
                    continue
                signs[j.name] = 1 if value > 0 else -1
            if signs:
                groups[f"{plane}.{gname}"] = signs
    return groups


def _lower_arms(an: Anatomy, free: int) -> None:
    """Arms held out (no keyframe): turn each shoulder roll most of the way to hanging."""
    m = an.model
    d = mujoco.MjData(m)
    for side in ("left", "right"):
        rolls = [j for j in an.joints if j.limb == f"{side} arm" and j.role == "shoulder" and j.plane == "roll"]
        if not rolls:
            continue
        j = rolls[0]
        lo, hi = (m.jnt_range[j.id] if m.jnt_limited[j.id] else (-math.pi, math.pi))

        def droop(angle: float, joint: Joint = j) -> float:
            q = _upright(m, free, m.qpos0)
            for other in an.joints:
                q[m.jnt_qposadr[other.id]] = an.nominal[other.name]
            q[m.jnt_qposadr[joint.id]] = angle
            _forward(m, d, q)
            arm = d.subtree_com[int(m.jnt_bodyid[joint.id])] - d.xanchor[joint.id]
            return float(-arm[2] / max(np.linalg.norm(arm), 1e-12))  # 1 = hanging straight down

        start = an.nominal[j.name]
        if droop(start) > math.cos(math.radians(45)):
            continue
        grid = np.linspace(lo, hi, 721)
        best = float(grid[int(np.argmax([droop(a) for a in grid]))])
        an.nominal[j.name] = round(start + ARM_DROP * (best - start), 4)
        an.nominal_source = "zero, arms lowered"
