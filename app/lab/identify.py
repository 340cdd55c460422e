"""``pushlab identify``: what the robot on the wire is, measured through the real backend path.

The robot stands, armed, on its feet; the experiments move it a little, one joint group at a
time, through :class:`~backends.dynamixel.backend.DynamixelBackend` at the control rate
(read, then write, as the live loop does), and record every reading and every goal sent:

* ``still``: the nominal pose held (the gyro's zero-rate bias);
* ``bus``: timed single reads of one servo (the bus's response time);
* ``step <group>``: for each plant group (:func:`backends.plant.group_of_joint`),
  steps of ``step_deg`` either way on its joints (their servos' stiffness and play; a free
  joint's ring after each step, its damping);
* ``sway <group>``: the same joints swayed at two amplitudes (their damping and Coulomb
  friction: :mod:`app.lab.identify_damping`);
* ``lean``: the torso leaned forward and back slowly by the hip pitch joints, a sinusoid
  well below the robot's sway, with a small fast dither on the legs' joints (the torso's mass,
  from the part of the hip torques the servos' present current reports that follows the lean);
* ``turn <joint>``: the IMU's own body turned slowly on its joint (a waist yaw; with that
  joint's steps, the IMU's mounting tilt and the torso's centre of mass across the axis:
  :mod:`app.lab.identify_imu`).

Safety: nothing moves unless the caller confirms the robot stands free (``armed``); every goal
is the nominal pose plus at most ``lean_deg`` inside the joint limits; a fall (the IMU tilted
past ``tilt_limit_deg`` from where it started, beyond the lean the experiment asks for) or a
servo past ``torque_fraction`` of its torque limit stops the experiment and turns the torque
off. :mod:`app.lab.identify_fit` fits the simulation's plant to the recording.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from app.lab.identify_damping import sway
from app.lab.trace import Recording, Trace
from backends.dynamixel.backend import DynamixelBackend, _sdk
from backends.dynamixel.control_table import signed, ticks_to_rad
from backends.plant import group_of_joint, torque_limits
from controller.config import RobotConfig
from controller.errors import SafetyError
from controller.model import RobotModel
from controller.stepping.reach import leg_chains
from controller.types import Command, Observation


class IdentifyError(RuntimeError):
    """An experiment stopped: the robot fell, a servo reached its torque limit, the bus failed."""


@dataclass(frozen=True)
class Excitation:
    """How far and how long the experiments move the robot."""

    step_deg: float = 4.0
    """Each group's step either way [deg]."""
    hold_s: float = 0.4
    """How long each step is held [s]."""
    ramp_s: float = 0.05
    """Each step's ramp [s]."""
    lean_deg: float = 6.0
    """The torso's largest lean by the hip pitch joints [deg]. At 8, a robot on ankles at 0.65
    of the model's stiffness (random:58446) went over backwards after the lean."""
    lean_hz: float = 0.25
    """The lean's frequency: a quarter of the robot's sway on its feet (about 1 Hz), so that it
    leans as if held at each angle, yet slow drifts and the gears' friction (in phase with the
    lean's rate, not with the lean) fall out of its lock-in."""
    lean_cycles: int = 2
    """Whole cycles at ``lean_deg``, after one that ramps up and before one that ramps down."""
    dither_deg: float = 0.3
    """A dither on every leg joint through the lean, at ``dither_hz``: it keeps the gears
    sliding, so that their friction acts as a damping and not as a stiffness. Without it, a
    leg's joints stick as the lean loads them, the torso tilts less than it would, and the
    mass came out 0.92 of the hidden one on random:77 (0.05 N*m joints; 0.997 and 1.001 with
    0.2 and 0.4 deg of dither, in the simulation given that plant)."""
    dither_hz: float = 8.0
    sway_hz: float = 2.0
    """Each group's sway (its damping and friction: :mod:`app.lab.identify_damping`), at the
    step's amplitude and at ``sway_ratio`` of it, ``sway_cycles`` whole cycles each (0: no
    sway), its goals rounded to ``sway_grid_deg``, more than a servo's deadband."""
    sway_cycles: int = 3
    sway_ratio: float = 0.5
    sway_grid_deg: float = 0.25
    still_s: float = 2.0
    turn_deg: float = 8.0
    """The slow turn of the IMU's own body on its joint (a waist yaw), either way [deg]."""
    turn_hz: float = 0.25
    """Well below the robot's sway on its feet (about 1 Hz): the turn leans it only as its
    torso's centre of mass moves, where the steps of the same joint rock it (the IMU's tilt)."""
    turn_cycles: int = 2
    """Whole cycles at full amplitude, after one that ramps up."""
    tilt_limit_deg: float = 20.0
    torque_fraction: float = 0.9
    limit_margin_deg: float = 2.0
    """Goals stay this far inside each joint's range [deg]."""


def imu_body_joints(config: RobotConfig, rm: RobotModel) -> list[int]:
    """The hinge joints (indices into ``config.joints``) that turn the IMU's own body about an
    axis fixed in it: the joints of the body its site is on (a torso's waist yaw). None where
    the IMU is on the floating base (it has no joint of its own)."""
    m = rm.model
    body = int(m.site_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, config.imu_site)])
    out = []
    for j in range(int(m.body_jntadr[body]), int(m.body_jntadr[body] + m.body_jntnum[body])):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and name in config.joints:
            out.append(config.joints.index(name))
    return out


def _tilt(quat: np.ndarray) -> np.ndarray:
    """The IMU's z axis in the world (its third rotation-matrix column) from a wxyz quaternion."""
    w, x, y, z = quat
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class Experimenter:
    """Runs the experiments on an armed backend (see the module's docstring)."""

    def __init__(self, backend: DynamixelBackend, config: RobotConfig, rm: RobotModel,
                 excitation: Excitation | None = None, *, log: Callable[[str], None] = print,
                 dry_run: Callable[[Trace], str | None] | None = None) -> None:
        if not backend.armed:
            raise SafetyError("identify: the servos are not armed (torque off); arm them with the robot "
                              "standing on its feet and free to move")
        if backend.read_only:
            raise SafetyError("identify: the backend is read-only; identification moves the robot")
        self.backend = backend
        self.config = config
        self.rm = rm
        self.ex = excitation or Excitation()
        lying = math.degrees(math.acos(float(np.clip(_tilt(backend.sense().imu_quat)[2], -1.0, 1.0))))
        if lying > self.ex.tilt_limit_deg:  # every experiment's fall check is from where it starts
            backend.disarm()
            raise IdentifyError(f"the robot is not standing: its IMU is {lying:.0f} deg from upright (limit "
                                f"{self.ex.tilt_limit_deg:g}); stand it on its feet and start again; torque off")
        self.log = log
        self.dry_run = dry_run
        """Simulates a planned experiment first: what would go wrong on the robot, or None."""
        self.torque_watch: np.ndarray | None = None
        """The joints (a mask) whose torque the fall check watches; None: every joint."""
        self.period = config.control_period_s
        margin = math.radians(self.ex.limit_margin_deg)
        self.lo = rm.q_min + margin
        self.hi = rm.q_max - margin
        self.q_nominal = np.clip(rm.q_nominal, self.lo, self.hi)
        self._up0: np.ndarray | None = None
        self._torque_limit = torque_limits(rm.model, rm.actuator_ids)
        self._over = np.zeros(rm.n_joints, dtype=int)
        ct = backend.dx.servos[0].model
        self._goal_item = ct.item("goal_position")
        self._tick_item = ct.items.get("realtime_tick")
        self._tick = (0, 0.0, 0.0)  # the last tick read, the host's time then, the trace's time then
        self._servo_joint = [config.joints.index(s.joint) for s in backend.dx.servos]
        self.command_latencies_s: list[float] = []
        """Each tick's time from its reading's start to its goals sent, less the held goals' read."""
        self._held_read = None
        if backend.dx.protocol == 2.0 and self._tick_item is not None and self._goal_item.size == 4:
            # One sync read of Goal Position and Realtime Tick (116-121, X series) after each reading.
            self._held_read = _sdk().GroupSyncRead(backend.port, backend.ph, self._goal_item.address, 6)
            for sv in backend.dx.servos:
                self._held_read.addParam(sv.id)

    # -- one experiment ----------------------------------------------------------------------------

    def run(self, name: str, plan: Callable[[float], np.ndarray], seconds: float, group: str | None = None,
            marks: list[tuple[float, float]] | None = None, tilted: Callable[[float], float] | None = None,
            robot_clock: bool = False,
            watch: Callable[[Observation, np.ndarray, np.ndarray], str | None] | None = None) -> Trace:
        """Read, send ``plan(t)`` (clipped to the joint ranges), at the control rate, for ``seconds``.
        ``tilted(t)``: how far the plan itself tilts the IMU then [rad], which the fall check allows.
        ``robot_clock``: ``t`` on the robot's clock (its servos'), not the host's: a motion that
        must keep its frequency where it happens (a virtual robot starved of CPU runs slow).
        ``watch(reading, held, torque)`` (``held``: the goals the servos hold, read back, or else
        the last sent; ``torque``: the joints' [N*m], NaN where not read): why to stop here (the torque stays on, the goals where they were; the trace ends
        at that reading, :attr:`Trace.stopped` says why), or None to go on."""
        n = int(round(seconds / self.period))
        J = self.rm.n_joints
        t, host = np.empty(n), np.empty(n)
        goal, q, torque, held = np.empty((n, J)), np.empty((n, J)), np.empty((n, J)), np.empty((n, J))
        gyro, quat, accel = np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3))
        start = time.perf_counter()
        stopped = None
        try:
            for k in range(n):
                delay = start + k * self.period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                obs = self.backend.sense()
                host[k] = time.perf_counter() - start
                now, held[k] = self._servo_side(host[k], k == 0)
                extra = time.perf_counter() - start - host[k]
                self._check(obs, name, tilted(host[k]) if tilted else 0.0)
                torque[k] = self.backend.present_torque_Nm()
                standing = np.where(np.isfinite(held[k]), held[k], goal[k - 1] if k else obs.q)
                stopped = watch(obs, standing, torque[k]) if watch is not None else None
                if stopped is None:
                    g = np.clip(plan(now if robot_clock else host[k]), self.lo, self.hi)  # n and the marks: the host's
                    count = self.backend.latencies_counted
                    self.backend.step(Command(g))
                    if self.backend.latencies_counted != count:
                        # The live loop sends its goals right after the reading; here the held goals'
                        # read comes between, and is not the robot's latency.
                        self.command_latencies_s.append(max(0.0, self.backend.command_latencies_s[-1] - extra))
                else:  # nothing sent: the goals stay
                    g = standing
                t[k], goal[k], q[k] = now, g, obs.q
                gyro[k], quat[k], accel[k] = obs.gyro, obs.imu_quat, obs.accel
                if stopped is not None:
                    n = k + 1
                    break
        except BaseException:
            self.backend.disarm()
            raise
        return Trace(name=name, group=group, t=t[:n], goal=goal[:n], q=q[:n], torque=torque[:n], gyro=gyro[:n],
                     quat=quat[:n], marks=marks or [], held=held[:n], t_host=host[:n], accel=accel[:n],
                     stopped=stopped)

    def held_goals(self) -> np.ndarray:
        """The goal each servo holds now [rad] (NaN where it was not read back)."""
        return self._servo_side(0.0, True)[1]

    def _servo_side(self, host_s: float, first: bool) -> tuple[float, np.ndarray]:
        """What the servos say about the reading just taken: when it was on their own clock (the
        first servo's Realtime Tick, from the experiment's start [s]; the host's clock where
        there is none or the read fails), and the goal each servo holds [rad] (NaN: not read).
        A servo's clock is the robot's, so a host that falls behind does not stretch the trace;
        the goal it holds is the one it acts on, whenever the bus delivered it."""
        held = np.full(self.rm.n_joints, np.nan)
        gsr = self._held_read
        if gsr is None:
            return host_s, held
        value, ok = 0, gsr.txRxPacket() == 0
        if ok:
            tick = self._tick_item
            for s, j in zip(self.backend.dx.servos, self._servo_joint, strict=True):
                if gsr.isAvailable(s.id, self._goal_item.address, 4):
                    raw = signed(gsr.getData(s.id, self._goal_item.address, 4), 4)
                    held[j] = ticks_to_rad(raw, s.model, s.direction, s.offset)
            first_id = self.backend.dx.servos[0].id
            ok = tick is not None and gsr.isAvailable(first_id, tick.address, 2)
            if ok and tick is not None:
                value = gsr.getData(first_id, tick.address, 2)
        if first:
            self._tick = (value, host_s, 0.0)
            return 0.0, held
        last_value, last_host, last_t = self._tick
        if not ok:
            t = last_t + host_s - last_host
        else:
            t = last_t + ((value - last_value) % 32768) / 1000.0
            last_value = value
        self._tick = (last_value, host_s, t)
        return t, held

    def _check(self, obs: Observation, name: str, tilted: float = 0.0) -> None:
        up = _tilt(obs.imu_quat)
        if self._up0 is None:
            self._up0 = up
        angle = math.degrees(math.acos(float(np.clip(up @ self._up0, -1.0, 1.0))))
        beyond = angle - math.degrees(abs(tilted))
        if beyond > self.ex.tilt_limit_deg:
            self.backend.disarm()
            asked = f", {math.degrees(abs(tilted)):.0f} of them asked" if tilted else ""
            raise IdentifyError(f"identify: {name}: the robot tilted {angle:.0f} deg{asked} (limit "
                                f"{self.ex.tilt_limit_deg:g} beyond): it fell or is falling; torque off")
        tau = np.abs(self.backend.present_torque_Nm())
        over = np.nan_to_num(tau) > self.ex.torque_fraction * self._torque_limit
        if self.torque_watch is not None:
            over &= self.torque_watch
        self._over = np.where(over, self._over + 1, 0)
        if self._over.max() > 2:  # three ticks in a row: held there, not a step's first kick
            k = int(np.argmax(self._over))
            self.backend.disarm()
            raise IdentifyError(f"identify: {name}: {self.config.joints[k]} at {tau[k]:.2f} N*m, over "
                                f"{self.ex.torque_fraction:.0%} of its limit for three ticks; torque off")

    # -- the experiments -----------------------------------------------------------------------------

    def to_nominal(self, seconds: float = 1.0) -> Trace:
        """From where the robot stands to the nominal pose, smoothly."""
        q0 = self.backend.sense().q.copy()
        target = self.q_nominal

        def plan(t: float) -> np.ndarray:
            s = min(1.0, t / seconds)
            s = s * s * (3 - 2 * s)
            return q0 + s * (target - q0)

        return self.run("to nominal", plan, seconds + 0.5)

    def still(self) -> Trace:
        return self.run("still", lambda t: self.q_nominal, self.ex.still_s)

    def turn(self, joint: int) -> Trace | None:
        """The IMU's own body turned on ``joint`` by a slow sinusoid (:attr:`Excitation.turn_hz`),
        its amplitude ramped up over the first cycle; None when the dry run finds it unsafe."""
        amp, hz = math.radians(self.ex.turn_deg), self.ex.turn_hz
        seconds = (self.ex.turn_cycles + 1) / hz
        name = f"turn {self.config.joints[joint]}"

        def plan(t: float) -> np.ndarray:
            g = self.q_nominal.copy()
            g[joint] += amp * min(1.0, t * hz) * math.sin(2 * math.pi * hz * min(t, seconds))
            return g

        problem = self.dry(name, None, plan, seconds, amp)
        if problem:
            self.log(f"identify: {name}: {problem} in the dry run")
            return None
        trace = self.run(name, plan, seconds + 0.3, group=None)
        trace.amplitude = amp
        return trace

    def group_joints(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Plant group -> (its joints' indices, the sign each moves with: a gain group's own)."""
        groups = group_of_joint(self.config)
        signs = {j: s for g in self.config.groups for j, s in zip(g.joints, g.signs, strict=True)}
        out: dict[str, tuple[list[int], list[float]]] = {}
        for k, name in enumerate(self.config.joints):
            idx, sg = out.setdefault(groups[name], ([], []))
            idx.append(k)
            sg.append(float(signs.get(name, 1.0)))
        return {g: (np.array(i), np.array(s)) for g, (i, s) in out.items()}

    def step_levels(self, joints: np.ndarray) -> list[tuple[float, ...]]:
        """The step sequences to try for a group, in order: both ways, then one way or the other.
        Each step is ``step_deg`` or less: at most 0.4 of the servos' torque limit at the model's
        stiffness, so that a stiffer servo than modelled still stays clear of its limit."""
        m = self.rm.model
        kp = m.actuator_gainprm[self.rm.actuator_ids[joints], 0]
        room = float(np.min(0.4 * self._torque_limit[joints] / np.maximum(kp, 1e-9)))
        d = min(math.radians(self.ex.step_deg), room)
        return [(0.0, d, 0.0, -d, 0.0), (0.0, d, 0.0, 0.5 * d, 0.0), (0.0, -d, 0.0, -0.5 * d, 0.0)]

    def step_candidates(self, joints: np.ndarray) -> list[tuple[tuple[float, ...], float]]:
        """(levels, ramp [s]) to try in order: sharp steps both ways (the most to fit a servo's
        response to), the same ramped (a leg's servos kicked at once can tip the robot off its
        feet), then ramped one way or the other."""
        both, *one_way = self.step_levels(joints)
        return [(both, 0.0), (both, self.ex.ramp_s), *((levels, self.ex.ramp_s) for levels in one_way)]

    def step_plan(self, joints: np.ndarray, signs: np.ndarray, levels: tuple[float, ...],
                  ramp: float = 0.0) -> Callable[[float], np.ndarray]:
        hold = self.ex.hold_s

        def plan(t: float) -> np.ndarray:
            k = min(int(t / hold), len(levels) - 1)
            s = min(1.0, (t - k * hold) / ramp) if ramp > 0 else 1.0
            prev = levels[k - 1] if k else levels[0]
            u = prev + (levels[k] - prev) * s * s * (3 - 2 * s)
            g = self.q_nominal.copy()
            g[joints] += signs * u
            return g

        return plan

    def dry(self, name: str, group: str | None, plan: Callable[[float], np.ndarray], seconds: float,
            amplitude: float) -> str | None:
        """What the dry run (when given) finds wrong with ``plan`` (the joints' physical goals)
        over ``seconds``, or None."""
        if self.dry_run is None:
            return None
        n = int(round(seconds / self.period))
        t = np.arange(n) * self.period
        goal = np.array([np.clip(plan(x), self.lo, self.hi) for x in t])
        return self.dry_run(Trace(name=name, group=group, t=t, goal=goal, q=goal, torque=goal,
                                  gyro=np.zeros((n, 3)), quat=np.zeros((n, 4)), amplitude=amplitude))

    def step(self, group: str, joints: np.ndarray, signs: np.ndarray) -> Trace | None:
        """Steps on the group's joints, ``hold_s`` each: the first of :meth:`step_candidates` that
        the dry run (when given) finds safe, or None when none is."""
        for levels, ramp in self.step_candidates(joints):
            plan = self.step_plan(joints, signs, levels, ramp)
            seconds = self.ex.hold_s * len(levels)
            problem = self.dry(f"step {group}", group, plan, seconds, abs(levels[1]))
            if problem:
                self.log(f"identify: step {group} {levels[1]:+.3f} rad{' ramped' if ramp else ''}: "
                         f"{problem} in the dry run")
                continue
            trace = self.run(f"step {group}", plan, seconds, group=group)
            trace.amplitude = abs(levels[1])
            return trace
        return None

    def lean(self, joints: np.ndarray, signs: np.ndarray) -> Trace:
        """The torso leaned ``lean_deg`` forward and back by the hip pitch joints at ``lean_hz``:
        one cycle ramping up, ``lean_cycles`` at full lean, one ramping down. ``marks`` holds
        the window of the full cycles on the host's clock."""
        lean, w = math.radians(self.ex.lean_deg), 2.0 * math.pi * self.ex.lean_hz
        dither, wd = math.radians(self.ex.dither_deg), 2.0 * math.pi * self.ex.dither_hz
        legs = sorted({self.config.joints.index(j) for chain in leg_chains(self.rm) for j in chain})
        period = 1.0 / self.ex.lean_hz
        full = self.ex.lean_cycles * period
        seconds = full + 2.0 * period

        def envelope(t: float) -> float:
            """Ramps up over a cycle, holds, ramps down over a cycle."""
            s = min(1.0, max(0.0, t / period), max(0.0, (seconds - t) / period))
            return s * s * (3 - 2 * s)

        def leaned(t: float) -> float:
            """The torso's lean on the hips at ``t`` [rad]."""
            return lean * envelope(t) * math.sin(w * t)

        def plan(t: float) -> np.ndarray:
            g = self.q_nominal.copy()
            g[joints] += signs * leaned(t)
            g[legs] += dither * envelope(t) * math.sin(wd * t)
            return g

        # The fall check allows the lean asked for: leaning the torso 9 deg tilts its IMU 9 deg
        # more, and soft ankles (0.65 of the model's stiffness, random:58446) add as much again.
        return self.run("lean", plan, seconds + 0.2, group="lean", marks=[(period, period + full)], tilted=leaned)

    def everything(self, groups: list[str] | None = None, *, lean: bool = True) -> Recording:
        """Every experiment: to the nominal pose, still, bus timing, the lean, the steps.

        The lean comes before the steps: its fit replays it from the model's standing start,
        and the steps leave the robot standing a little otherwise (the nominal plant's torso
        came out 1.085 of its mass after all 16 groups' steps, 0.999 after one's; the steps'
        own fits are relative to where each starts)."""
        traces: dict[str, Trace] = {}
        self.to_nominal()
        self.log("identify: still")
        traces["still"] = self.still()
        self.log("identify: bus timing")
        round_trip = self.backend.time_single_reads(100)
        hips = self.hip_pitch() if lean else None
        if hips is not None:
            self.log("identify: lean")
            traces["lean"] = self.lean(*hips)
        for j in imu_body_joints(self.config, self.rm):
            self.log(f"identify: turn {self.config.joints[j]}")
            trace = self.turn(j)
            if trace is not None:
                traces[trace.name] = trace
        by_group = self.group_joints()
        for g in groups or list(by_group):
            joints, signs = by_group[g]
            self.log(f"identify: step {g}")
            trace = self.step(g, joints, signs)
            if trace is None:
                self.log(f"identify: {g} skipped: no step of it is safe in the dry run")
                continue
            traces[f"step {g}"] = trace
            if self.ex.sway_cycles > 0:
                self.log(f"identify: sway {g}")
                trace = sway(self, g, joints, signs)
                if trace is not None:
                    traces[trace.name] = trace
        self.run("back to nominal", lambda t: self.q_nominal, 0.5)
        return Recording(robot=self.config.name, traces=traces, round_trip_s=round_trip,
                         control_period_s=self.period, excitation=self.ex,
                         command_latency_s=list(self.command_latencies_s))

    def hip_pitch(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The joints that lean the torso forward and back: the ``sagittal.hip`` group's."""
        for g in self.config.groups:
            if g.key == "sagittal.hip":
                idx = np.array([self.config.joints.index(j) for j in g.joints])
                return idx, np.array([float(s) for s in g.signs])
        return None
