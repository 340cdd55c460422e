"""What one recovery step can do, from the model alone: how far the feet can end apart and how
soon the swing foot can be down there (docs/control.md, "Physical limits": the one-step limit).

Nothing hand-tuned goes in. The legs are the configured joints on the path from the floating
base to each foot (or the ``[stepping]`` table's ``legs``); the reach comes from the legs' own
kinematics and joint limits (the stepping strategy's IK, the sole kept flat); the swing time
from the swing leg's servos: the torque each joint has for the inertia of the leg below it, its
speed limit, and the command rate limit every command is clamped to.

Two choices, each a share of the model's own size: the pelvis is lowered by
:data:`SINK_SHARE` of the hip height for the step (a leg standing on a straight knee reaches
nowhere without it), and the swing foot clears the floor by :data:`LIFT_SHARE` of the leg
length at mid-swing. What is left out makes the figures an upper bound: gravity on the swing
leg, the servos' lag behind their targets, the time the pelvis takes to sink (the swing starts
from the lowered pose), and the time a pushed robot takes to unload the foot it lifts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from controller.config import RobotConfig
from controller.errors import ConfigError
from controller.limits import descendants, joint_speed_limits, joint_torque_limits, turn_inertias
from controller.model import RobotModel
from controller.stepping.geometry import StanceGeometry
from controller.stepping.ik import LegIK

SINK_SHARE = 0.10
"""The pelvis is this share of its hip height lower during the step than standing."""
LIFT_SHARE = 0.10
"""At mid-swing the foot is this share of the leg length above the floor."""
REACHED_M = 2e-3
"""A foot pose the IK meets within this [m + rad] is within reach."""
IK_ITERATIONS = 100
STEP_SHARES = (0.25, 0.5, 0.75, 1.0)
"""The steps offered per direction, as shares of the reach: a shorter step is down sooner."""
DIRECTIONS = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


@dataclass(frozen=True)
class StepMove:
    """One step: the swing foot ends ``length_m`` further along the direction than it stood
    (relative to the stance foot), ``swing_time_s`` after lift-off."""

    length_m: float
    swing_time_s: float
    swing_foot: int
    """In ``feet.bodies`` order."""


@dataclass(frozen=True)
class StepCapability:
    legs: tuple[tuple[str, ...], ...]
    leg_length_m: float
    """Hip to knee to ankle, stretched (the shorter leg)."""
    hip_height_m: float
    sink_m: float
    lift_m: float
    moves: dict[str, tuple[StepMove, ...]]
    """Per direction, the steps offered (:data:`STEP_SHARES` of the reach), shortest first."""
    speed_rad_s: float
    """The swing joints' speed limit used (the lowest of the servos' and the command rate limit)."""
    speed_source: str

    def reach_m(self, direction: str) -> float:
        """The longest step along a direction of :data:`DIRECTIONS`: how much further along it
        the swing foot can end than it stood, relative to the stance foot. Both legs add to it,
        seen from the lowered pelvis: the swing foot reaches out along the direction and the
        stance foot the other way (sideways both legs spread; no foot crosses the other)."""
        moves = self.moves[direction]
        return moves[-1].length_m if moves else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def leg_chains(rm: RobotModel) -> tuple[tuple[str, ...], ...]:
    """Per foot (``feet.bodies`` order), the configured joints on the path from the floating base
    to the foot body, hip first."""
    m = rm.model
    names = {int(j): name for name, j in zip(rm.config.joints, rm.joint_ids, strict=True)}
    chains = []
    for foot in rm.foot_body_ids:
        chain: list[str] = []
        b = int(foot)
        while b != rm.root_body and b > 0:
            first, count = int(m.body_jntadr[b]), int(m.body_jntnum[b])
            chain += [names[j] for j in reversed(range(first, first + count)) if j in names]
            b = int(m.body_parentid[b])
        chains.append(tuple(reversed(chain)))
    return tuple(chains)


def rest_to_rest_time(angle: float, accel: float, speed: float) -> float:
    """The shortest time [s] a joint turns ``angle`` [rad] from rest to rest with at most
    ``accel`` [rad/s^2] and ``speed`` [rad/s]: bang-bang, with a coast at the speed limit when
    it is reached."""
    angle = abs(float(angle))
    if angle == 0.0:
        return 0.0
    if accel * angle <= speed * speed:
        return 2.0 * math.sqrt(angle / accel)
    return angle / speed + speed / accel


def step_capability(config: RobotConfig, rm: RobotModel | None = None) -> StepCapability:
    """The steps this robot's legs and servos allow, per direction (:class:`StepCapability`).

    Raises :class:`~controller.errors.ConfigError` where the model has no two legs of six
    joints (hip to ankle), which the stepping IK needs."""
    rm = rm if rm is not None else RobotModel(config)
    legs = config.stepping.legs if config.stepping is not None else leg_chains(rm)
    if len(legs) != 2 or any(len(leg) != 6 for leg in legs):
        raise ConfigError(f"{config.name}: a step needs two legs of six joints, hip to ankle; the model's are "
                          f"{[list(leg) for leg in legs]} (name them in [stepping].legs)")
    ik = LegIK(rm, legs)
    geo = StanceGeometry(rm, ik)
    m = rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    leg_ids = [rm.joint_ids[idx] for idx in ik.joint_index]
    hip_height = float(min(d.xanchor[ids][:, 2].max() for ids in leg_ids))
    leg_length = geo.leg_reach
    q0 = [rm.q_nominal[idx] for idx in ik.joint_index]
    start = [ik.foot_pose(f, q0[f]) for f in range(2)]

    def solve(foot: int, offset: np.ndarray) -> tuple[np.ndarray, bool]:
        p0, r0 = start[foot]
        q, err = ik.solve(foot, q0[foot], p0 + offset, r0, iterations=IK_ITERATIONS)
        return q, err < REACHED_M

    # The deepest sink of SINK_SHARE, half of it and none at which both feet still stand; the
    # legs' angles there are where each swing starts.
    for share in (SINK_SHARE, SINK_SHARE / 2, 0.0):
        sink = share * hip_height
        low = [solve(f, np.array([0.0, 0.0, sink])) for f in range(2)]
        if all(reached for _, reached in low):
            break
    q_low = [q for q, _ in low]
    lift = LIFT_SHARE * leg_length

    reached: dict[tuple[int, str], float] = {}

    def excursion(foot: int, name: str) -> float:
        """How far [m] the foot reaches along a direction from where it stands (bisection)."""
        if (foot, name) in reached:
            return reached[(foot, name)]
        u = DIRECTIONS[name]
        lo, hi = 0.0, 1.5 * leg_length
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if solve(foot, np.array([mid * u[0], mid * u[1], sink]))[1]:
                lo = mid
            else:
                hi = mid
        reached[(foot, name)] = lo
        return lo

    # The swing joints' limits: torque on the leg below each joint, and speed.
    com = d.subtree_com[rm.root_body]
    accel, speed, sources = [], [], set()
    for f, ids in enumerate(leg_ids):
        idx = ik.joint_index[f]
        tau, _ = joint_torque_limits(m, rm.actuator_ids[idx], ids)
        servo, source = joint_speed_limits(m, ids, tau, config.rate_limit_rad_s)
        sources.add(source)
        inertia = np.array([turn_inertias(m, d, descendants(m, int(m.jnt_bodyid[j])), d.xanchor[j],
                                          d.xaxis[j] / np.linalg.norm(d.xaxis[j]), com)[0] for j in ids])
        accel.append(tau / np.maximum(inertia, 1e-9))
        speed.append(np.minimum(servo, config.rate_limit_rad_s))
    slowest = float(min(float(s.min()) for s in speed))
    source = ", ".join(sorted(sources)) + f"; commands clamped to {config.rate_limit_rad_s:g} rad/s"

    def swing_time(foot: int, offset: np.ndarray) -> float:
        """Up to mid-way and :data:`LIFT_SHARE` high, then down at ``offset``: per joint the two
        halves rest to rest where it turns back (a knee bends, then straightens), else as one."""
        q_mid, _ = solve(foot, 0.5 * offset + np.array([0.0, 0.0, sink + lift]))
        q_end, _ = solve(foot, offset + np.array([0.0, 0.0, sink]))
        first, second = q_mid - q_low[foot], q_end - q_mid
        times = []
        for j in range(6):
            a, v = float(accel[foot][j]), float(speed[foot][j])
            if first[j] * second[j] < 0:
                times.append(rest_to_rest_time(first[j], a, v) + rest_to_rest_time(second[j], a, v))
            else:
                times.append(rest_to_rest_time(abs(first[j]) + abs(second[j]), a, v))
        return float(max(times))

    left = 0 if geo.left_is_positive_y else 1
    moves: dict[str, tuple[StepMove, ...]] = {}
    opposite = {"forward": "backward", "backward": "forward", "left": "right", "right": "left"}
    for name, (ux, uy) in DIRECTIONS.items():
        u = np.array([ux, uy])
        # Forward or back either foot may step, the stance leg leaning the other way; sideways
        # the foot on that side steps out and the stance leg leans out the other way.
        options = [0, 1] if uy == 0.0 else [left if uy > 0 else 1 - left]
        best: tuple[StepMove, ...] = ()
        for swing in options:
            out = excursion(swing, name)
            back = excursion(1 - swing, opposite[name])
            found = tuple(StepMove(length_m=share * (out + back),
                                   swing_time_s=swing_time(swing, np.array([*(share * out * u), 0.0])),
                                   swing_foot=swing) for share in STEP_SHARES if out + back > 0)
            if not best or (found and found[-1].length_m > best[-1].length_m):
                best = found
        moves[name] = best
    return StepCapability(legs=tuple(tuple(leg) for leg in legs), leg_length_m=leg_length, hip_height_m=hip_height,
                          sink_m=sink, lift_m=lift, moves=moves, speed_rad_s=slowest, speed_source=source)
