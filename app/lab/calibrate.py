"""``pushlab robot calibrate``: which servos are mounted the other way round, the IMU's mount,
the legs' zero offsets.

A servo mounted reversed reads and moves consistently with itself: its encoder says the joint
went where it was sent, and its current says the torque it holds. Only the world can tell, so
the robot stands on its feet and each joint in turn moves a little either way while the IMU
watches the torso: how much it turns in the end (the robot leaning on its joints' new angles)
and while the joint moves (the reaction of the moving limb). The same moves in the nominal
simulation say how the torso should turn. A joint whose torso turns the opposite way is
reversed; one that moves the torso too little to tell (a wrist, a head) is reported as
undetermined rather than guessed.

Each move is simulated first: a move that would tip the simulated robot past
:data:`TIP_DEG` is not made on the robot. On the robot the moves run through
:class:`app.lab.identify.Experimenter` (its fall and torque stops).

Then the IMU board's mount (:func:`calibrate_imu`) and the legs' zero offsets
(:mod:`app.lab.calibrate_zero`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.lab.identify import Experimenter, imu_body_joints
from app.lab.identify_imu import ImuFit, fit_imu
from app.lab.replay import Replay
from app.lab.trace import Recording
from backends.mujoco_backend import MuJoCoBackend
from backends.plant import Plant, group_of_joint, nominal_plant, torque_limits
from controller.config import RobotConfig
from controller.model import RobotModel, load_mj_model
from controller.types import Command

RAMP_S = 0.15
HOLD_S = 0.6
REST_S = 0.4
TIP_DEG = 8.0
LEG_DEG = 3.0
"""A leg joint's move either way [deg]: the whole robot leans on it."""
LIMB_DEG = 15.0
"""Any other joint's move [deg]: an arm or the head moves the torso only through its own mass."""
TORQUE_FRACTION = 0.4
"""A move is at most this fraction of the servo's torque limit at the model's stiffness."""
NOISE_FLOOR = np.array([2e-5] * 6)
"""The least a feature is taken to read standing still [rad]: the standing noise is measured
on the robot (:data:`NULL_RUNS` moves of size 0), never taken as below this."""
NULL_RUNS = 3
SETTLE_S = 1.0
"""Standing still before the moves, on the robot and in the simulation [s]."""
PROJECTED = 0.3
"""A decided joint's measured response along the predicted one is at least this fraction of it,
either way."""
DECIDABLE = 8.0
"""The predicted response's size, in units of :data:`NOISE`, below which a joint is undetermined."""


def _leg_joints(config: RobotConfig, rm: RobotModel) -> set[str]:
    """Joints on a chain from the root to a foot."""
    m = rm.model
    out = set()
    for foot in rm.foot_body_ids.tolist():
        b = int(foot)
        while b > 0:
            for j in range(m.body_jntnum[b]):
                out.add(m.joint(int(m.body_jntadr[b]) + j).name)
            b = int(m.body_parentid[b])
    return out & set(config.joints)


def move_sizes(config: RobotConfig, rm: RobotModel) -> np.ndarray:
    """Each joint's move [rad], inside its range: :data:`LEG_DEG` for a leg joint, at most
    :data:`TORQUE_FRACTION` of its torque limit at the model's stiffness (the floor holds the
    leg, so the servo pushes against it); :data:`LIMB_DEG` for any other (a free limb: the
    simulated move's own torque is checked instead, :func:`simulate_move`)."""
    legs = _leg_joints(config, rm)
    kp = rm.model.actuator_gainprm[rm.actuator_ids, 0]
    tau = torque_limits(rm.model, rm.actuator_ids)
    out = np.empty(len(config.joints))
    for k, name in enumerate(config.joints):
        size = math.radians(LEG_DEG if name in legs else LIMB_DEG)
        if name in legs and kp[k] > 0 and math.isfinite(tau[k]):
            size = min(size, TORQUE_FRACTION * tau[k] / kp[k])
        room = min(rm.q_nominal[k] - rm.q_min[k], rm.q_max[k] - rm.q_nominal[k]) - math.radians(1.0)
        out[k] = max(0.0, min(size, room))
    return out


def plan(q0: np.ndarray, joint: int, size: float) -> tuple[Callable[[float], np.ndarray], float]:
    """Joint ``joint`` to +size, back, to -size, back (smooth ramps); the rest held at ``q0``."""
    seg = RAMP_S + HOLD_S

    def s(x: float) -> float:
        x = min(max(x / RAMP_S, 0.0), 1.0)
        return x * x * (3 - 2 * x)

    def at(t: float) -> np.ndarray:
        q = q0.copy()
        if t < seg:
            v = s(t)
        elif t < 2 * seg + REST_S:
            v = 1.0 - s(t - seg)
        elif t < 3 * seg + REST_S:
            v = -s(t - 2 * seg - REST_S)
        else:
            v = -1.0 + s(t - 3 * seg - REST_S)
        q[joint] = q0[joint] + size * v
        return q

    return at, 4 * seg + 2 * REST_S


def _rotvec(r: np.ndarray) -> np.ndarray:
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return angle * w / (2.0 * math.sin(angle))


def _mat(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = quat / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def features(t: np.ndarray, gyro: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """The torso's response to one move (6,): how it turned at the end of each hold (in the
    IMU's frame at the start), half the difference of +size and -size, then the gyro's
    integral over each move's ramp (the moving limb's reaction), the same way."""
    seg = RAMP_S + HOLD_S
    r0 = _mat(quat[0])

    def turned(t_end: float) -> np.ndarray:
        sel = (t >= t_end - 0.2) & (t < t_end)
        if not sel.any():
            sel = np.abs(t - t_end) == np.min(np.abs(t - t_end))
        return np.mean([_rotvec(r0.T @ _mat(q)) for q in quat[sel]], axis=0)

    def swept(t_start: float) -> np.ndarray:
        sel = (t >= t_start) & (t < t_start + RAMP_S + 0.1)
        if sel.sum() < 2:
            return np.zeros(3)
        dt = np.diff(t[sel], prepend=t[sel][0])
        return (gyro[sel] * dt[:, None]).sum(axis=0)

    plus, minus = turned(seg), turned(3 * seg + REST_S)
    return np.concatenate([(plus - minus) / 2.0, (swept(0.0) - swept(2 * seg + REST_S)) / 2.0])


def simulate_move(config: RobotConfig, joint: int, size: float) -> tuple[np.ndarray, float, float]:
    """The move in the nominal simulation, from the nominal standing pose once settled on its
    feet: its features, the largest tilt of the torso on the way [deg], and the moved joint's
    largest torque as a fraction of its limit."""
    b = MuJoCoBackend(config)
    obs = b.reset()
    hold = Command(b.rm.q_nominal.copy())
    for _ in range(round(SETTLE_S / config.control_period_s)):
        obs = b.step(hold)
    start = obs.time
    at0, seconds = plan(b.rm.q_nominal.copy(), joint, size)

    def at(t: float) -> np.ndarray:
        return at0(t - start)

    n = int(round(seconds / config.control_period_s))
    t, gyro, quat = np.empty(n), np.empty((n, 3)), np.empty((n, 4))
    tilt = torque = 0.0
    act = int(b.rm.actuator_ids[joint])
    limit = float(torque_limits(b.model, [act])[0])
    for k in range(n):
        t[k], gyro[k], quat[k] = obs.time, obs.gyro, obs.imu_quat
        obs = b.step(Command(at(obs.time)))
        tilt = max(tilt, b.ground_truth().tilt)
        torque = max(torque, abs(float(b.data.actuator_force[act])))
    t -= t[0]
    b.close()
    return features(t, gyro, quat), math.degrees(tilt), torque / limit if math.isfinite(limit) else 0.0


@dataclass(frozen=True)
class JointCheck:
    joint: str
    size_deg: float
    verdict: str
    """"as configured", "reversed", "undetermined" or "not moved"."""
    agreement: float | None
    """The measured response along the predicted one, as a fraction of it (-1: exactly reversed)."""
    predicted: float
    """The predicted response's size, in units of the standing noise."""
    measured: float
    why: str = ""

    def to_dict(self) -> dict:
        return {"joint": self.joint, "move_deg": round(self.size_deg, 2), "verdict": self.verdict,
                "agreement": None if self.agreement is None else round(self.agreement, 3),
                "predicted_response": round(self.predicted, 1), "measured_response": round(self.measured, 1),
                **({"why": self.why} if self.why else {})}


def decide(joint: str, size: float, predicted: np.ndarray, measured: np.ndarray, noise: np.ndarray) -> JointCheck:
    """``noise``: what each feature reads standing still (see :data:`NOISE_FLOOR`)."""
    p, m = predicted / noise, measured / noise
    pn, mn = float(np.linalg.norm(p)), float(np.linalg.norm(m))
    if pn < DECIDABLE:
        return JointCheck(joint, math.degrees(size), "undetermined", None, pn, mn,
                          "it moves the torso too little to tell")
    # The measured response along the predicted one, as a fraction of it, in the features' own
    # units (radians): the prediction's dominant component decides. Weighed by the standing
    # noise instead, a component the robot hardly moves (its noise at the floor) but that a
    # plant's other stiffness turns a little counted as much as the main one (an arm's swing).
    raw = float(predicted @ predicted)
    along = float(predicted @ measured) / raw
    verdict = "undetermined"
    if along <= -PROJECTED:
        verdict = "reversed"
    elif along >= PROJECTED:
        verdict = "as configured"
    why = "" if verdict != "undetermined" else "the torso turned neither the way predicted nor against it"
    return JointCheck(joint, math.degrees(size), verdict, along, pn, mn, why)


def standing_noise(ex: Experimenter, q0: np.ndarray) -> np.ndarray:
    """What the features read with the robot standing still (:data:`NULL_RUNS` moves of size
    0), each at least :data:`NOISE_FLOOR`."""
    runs = []
    for k in range(NULL_RUNS):
        at, seconds = plan(q0, 0, 0.0)
        trace = ex.run(f"still {k + 1}", at, seconds)
        t = trace.t_host if trace.t_host is not None else trace.t
        runs.append(np.abs(features(t - t[0], trace.gyro, trace.quat)))
    return np.maximum(np.max(runs, axis=0), NOISE_FLOOR)


def calibrate_directions(ex: Experimenter, config: RobotConfig, joints: Sequence[str] | None = None,
                         log: Callable[[str], None] = print) -> list[JointCheck]:
    """Each joint's move on the robot (through ``experimenter``, an armed
    :class:`app.lab.identify.Experimenter`) against the same in the simulation."""
    rm = ex.rm
    sizes = move_sizes(config, rm)
    q0 = ex.backend.sense().q.copy()
    # A reversed joint reads its angle's negative, which may lie outside the range the model
    # gives the joint: clipped to that range, its goal would swing it across. The moves stay
    # around where each joint reads instead (the joint itself is where it physically is).
    outside = [(name, q0[k]) for k, name in enumerate(config.joints)
               if not rm.q_min[k] <= q0[k] <= rm.q_max[k]]
    for name, q in outside:
        log(f"calibrate: {name} reads {math.degrees(q):.1f} deg, outside its range in the model: "
            "mounted reversed, or its zero is off")
    ex.lo = np.minimum(ex.lo, q0 - sizes - 1e-3)
    ex.hi = np.maximum(ex.hi, q0 + sizes + 1e-3)
    ex.run("settle", lambda t: q0, SETTLE_S)  # just armed: let the robot settle on its feet first
    noise = standing_noise(ex, q0)
    log("calibrate: standing noise " + ", ".join(f"{v:.1e}" for v in noise) + " rad")
    out = []
    for k, name in enumerate(config.joints):
        if joints is not None and name not in joints:
            continue
        if sizes[k] <= 0:
            out.append(JointCheck(name, 0.0, "not moved", None, 0.0, 0.0, "no room in its range"))
            continue
        predicted, tilt, torque = simulate_move(config, k, float(sizes[k]))
        for _ in range(3):  # a free limb's move halved until it needs under TORQUE_FRACTION of its servo
            if torque <= TORQUE_FRACTION:
                break
            sizes[k] *= 0.5
            predicted, tilt, torque = simulate_move(config, k, float(sizes[k]))
        if tilt > TIP_DEG:
            out.append(JointCheck(name, math.degrees(sizes[k]), "not moved", None, 0.0, 0.0,
                                  f"the simulated robot tipped {tilt:.0f} deg"))
            continue
        at, seconds = plan(q0, k, float(sizes[k]))
        trace = ex.run(f"direction {name}", at, seconds)
        t = trace.t_host if trace.t_host is not None else trace.t
        check = decide(name, float(sizes[k]), predicted, features(t - t[0], trace.gyro, trace.quat), noise)
        log(f"calibrate: {name:22s} {check.verdict:14s} agreement "
            f"{'-' if check.agreement is None else f'{check.agreement:+.2f}'}, response {check.measured:.0f} "
            f"(predicted {check.predicted:.0f})")
        out.append(check)
    return out


def calibrate_imu(ex: Experimenter, config: RobotConfig, log: Callable[[str], None] = print,
                  plant: Plant | None = None, reversed_joints: Sequence[str] = ()) -> ImuFit | None:
    """The IMU board's mounting tilt (:mod:`app.lab.identify_imu`): the robot still, then the
    steps and the slow turn of a joint of the IMU's own body, around where it stands, fitted
    against their replays at the model's servos (or ``plant``'s). The replays stand the robot
    as it physically stood: a joint found reversed at the angle opposite to what it read
    (replayed as read, one hip bent the wrong way, the tilt came out 0.18 deg off, against
    0.06 deg). None where the IMU's body has no joint of its own (an IMU on the floating base)."""
    joints = imu_body_joints(config, ex.rm)
    if not joints:
        log("calibrate: the IMU's body has no joint of its own to turn it: its mount is not measured")
        return None
    base = ex.q_nominal
    ex.q_nominal = np.clip(ex.backend.sense().q, ex.lo, ex.hi)  # where it stands: a reversed joint reads so
    try:
        traces = {"still": ex.still()}
        groups, by_group = group_of_joint(config), ex.group_joints()
        for j in joints:
            g = groups[config.joints[j]]
            log(f"calibrate: the IMU's mount: step and turn {config.joints[j]}")
            step, turn = ex.step(g, *by_group[g]), ex.turn(j)
            if step is not None and turn is not None:
                traces[f"step {g}"], traces[turn.name] = step, turn
    finally:
        ex.q_nominal = base
    flip = np.ones(len(config.joints))
    flip[[config.joints.index(j) for j in reversed_joints]] = -1.0
    physical = {name: dataclasses.replace(tr, goal=tr.goal * flip, q=tr.q * flip) for name, tr in traces.items()}
    rec = Recording(robot=config.name, traces=physical, round_trip_s=[], control_period_s=ex.period,
                    excitation=ex.ex)
    replay = Replay(config, plant or nominal_plant(config, load_mj_model(config)))
    return fit_imu(rec, replay, traces["still"].gyro.mean(axis=0))


def rewrite_imu_mount(text: str, mount_rad: tuple[float, float]) -> tuple[str, list[str]]:
    """A robot configuration's text with ``[dynamixel.imu]``'s ``mount_rad`` set (replaced, or
    added as the table's last line), everything else as it was."""
    lines, where, old = text.splitlines(keepends=True), None, None
    in_imu = False
    for k, line in enumerate(lines):
        head = line.strip()
        if head.startswith("["):
            if in_imu:
                break
            in_imu = head.split("#")[0].strip() == "[dynamixel.imu]"
            where = k + 1 if in_imu else where
            continue
        if in_imu and head and not head.startswith("#"):
            where = k + 1
            if re.match(r"^mount_rad\s*=", head):
                old = tomllib.loads(head)["mount_rad"]
                lines[k] = ""
                where = k
    if where is None:
        raise ValueError("no [dynamixel.imu] table to write the IMU's mount into")
    value = f"[{mount_rad[0]:.5f}, {mount_rad[1]:.5f}]"
    lines.insert(where, f"mount_rad = {value}   # roll, pitch: pushlab robot calibrate found the board turned so\n")
    return "".join(lines), [f"[dynamixel.imu] mount_rad: {old if old is not None else 'none'} -> {value}"]


_SERVO_LINE = re.compile(r"^(\s*)([A-Za-z0-9_.\-\"]+)(\s*=\s*)(\{.*\})(\s*(#.*)?)$")


def _rewrite_servos(text: str, joints: Sequence[str],
                    edit: Callable[[str, dict], str]) -> tuple[str, list[str]]:
    """A robot configuration's text with the ``[dynamixel.servos]`` line of each of ``joints``
    rewritten by ``edit(joint, table)`` (which changes the table in place and says what it
    changed), everything else as it was. Returns the text and the changes, one line each."""
    lines, changes, in_servos = text.splitlines(keepends=True), [], False
    todo = set(joints)
    for k, line in enumerate(lines):
        head = line.strip()
        if head.startswith("["):
            in_servos = head.split("#")[0].strip() == "[dynamixel.servos]"
            continue
        m = _SERVO_LINE.match(line.rstrip("\n"))
        if not in_servos or m is None or m.group(2).strip('"') not in todo:
            continue
        joint = m.group(2).strip('"')
        table = tomllib.loads(f"x = {m.group(4)}")["x"]
        changes.append(edit(joint, table))
        body = ", ".join(f"{key} = {_toml(v)}" for key, v in table.items())
        lines[k] = f"{m.group(1)}{m.group(2)}{m.group(3)}{{ {body} }}{m.group(5) or ''}\n"
        todo.discard(joint)
    if todo:
        raise ValueError(f"no [dynamixel.servos] line for {', '.join(sorted(todo))}")
    return "".join(lines), changes


def rewrite_directions(text: str, reversed_joints: Sequence[str]) -> tuple[str, list[str]]:
    """A robot configuration's text with each reversed joint's servo ``direction`` flipped (and
    its ``offset_rad`` negated, so that it names the same joint angle), everything else as it
    was. Returns the text and what changed, one line each."""

    def flip(joint: str, table: dict) -> str:
        direction = -int(table.get("direction", 1))
        table["direction"] = direction
        if "offset_rad" in table:
            table["offset_rad"] = -float(table["offset_rad"])
        return f"{joint}: direction {-direction} -> {direction}"

    return _rewrite_servos(text, reversed_joints, flip)


def rewrite_offsets(text: str, offsets_rad: dict[str, float]) -> tuple[str, list[str]]:
    """A robot configuration's text with each joint's servo ``offset_rad`` less the offset found
    (a joint reading its angle plus ``e`` reads its angle after), everything else as it was.
    Made after :func:`rewrite_directions`: the offsets are in the joints' own frame."""

    def less(joint: str, table: dict) -> str:
        old = float(table.get("offset_rad", 0.0))
        table["offset_rad"] = round(old - offsets_rad[joint], 5)
        return f"{joint}: offset_rad {old:.5f} -> {table['offset_rad']:.5f}"

    return _rewrite_servos(text, list(offsets_rad), less)


def _toml(v: object) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


_MODEL_LINE = re.compile(r'^(\s*model\s*=\s*)"([^"]*)"(.*)$')


def relocate_model(text: str, source_dir: Path, target_dir: Path) -> str:
    """A configuration's text moved from ``source_dir`` to ``target_dir``: its top-level ``model``
    path (relative to the file) made to name the same model from there."""
    out = []
    top = True
    for line in text.splitlines(keepends=True):
        if line.strip().startswith("["):
            top = False
        m = _MODEL_LINE.match(line.rstrip("\n")) if top else None
        if m is not None and not Path(m.group(2)).is_absolute():
            model = (source_dir / m.group(2)).resolve()
            line = f'{m.group(1)}"{os.path.relpath(model, target_dir.resolve())}"{m.group(3)}\n'
        out.append(line)
    return "".join(out)
