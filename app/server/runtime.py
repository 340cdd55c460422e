"""The live runtime: one thread owns the backend and runs the control loop.

HTTP handlers and GUI callbacks never touch the backend or the controller. They call
:meth:`Runtime.submit` (through the helpers below), which puts a command on a queue and
returns a :class:`concurrent.futures.Future`; the loop applies queued commands at the start
of a tick, then senses, computes and steps. Readers get the latest :class:`Snapshot`, an
immutable value swapped once per tick. Pacing is real time through :class:`RateLimiter`: no
burst after a late tick, which it counts.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace
from typing import Any

import numpy as np

from app.server.commands import CommandQueue
from app.server.events import EventLog
from app.server.snapshot import GainsChange, Snapshot, fault_kind, status_of, status_of_backend, step_dict
from app.server.telemetry import TelemetryRing, fill_row, telemetry_columns
from app.server.timing import LoopTimer, RateLimiter
from app.server.trials import TrialBook
from backends.base import Backend, BackendError, PushRequest, SimulationExtras
from controller.balance import BalanceController, ControlStep, Priority
from controller.config import ALL_STRATEGIES, RobotConfig
from controller.errors import SafetyError
from controller.gains import Gains
from controller.model import RobotModel
from controller.types import Command

log = logging.getLogger("pushlab.runtime")


class Runtime:
    """Owns one backend and one controller; runs the loop in its own thread.

    Args:
        config: The robot configuration.
        backend_factory: Builds the backend (called in the loop thread).
        gains: Initial gains (the configuration's defaults when omitted).
        telemetry_seconds: Length of the telemetry ring [s] (at least 60).
        trials: Where trials are kept (in memory when omitted).
        realtime: Pace at the control rate (False: as fast as possible, for tests).
        backend_name: What the backend is called in the snapshot (``mujoco``, ``dynamixel``).
        loop_nice, loop_rt_priority: The control thread's nice value (None: leave it) and ``SCHED_FIFO``
            priority (0: none; ignored when not ``realtime``), where allowed (``raise_thread_priority``).
        lock_reserve_s: How early before each tick the control thread takes the interpreter lock [s].
    """

    def __init__(self, config: RobotConfig, backend_factory: Callable[[], Backend], *,
                 gains: Gains | None = None, telemetry_seconds: float = 60.0, trials: TrialBook | None = None,
                 realtime: bool = True, backend_name: str = "mujoco", loop_nice: int | None = None,
                 loop_rt_priority: int = 0, lock_reserve_s: float = 0.0) -> None:
        self.config = config
        self.loop_nice, self.loop_rt_priority = loop_nice, loop_rt_priority if realtime else 0
        self.lock_reserve_s = lock_reserve_s
        self._backend_factory = backend_factory
        self.backend_name = backend_name
        self.rm = RobotModel(config)
        self.controller = BalanceController(config, gains=gains, robot_model=self.rm)
        _ = self.controller.stepper  # build the stepping planner now, not in the first tick
        ring_ticks = int(math.ceil(max(telemetry_seconds, 60.0) / config.control_period_s)) + 1
        self.telemetry = TelemetryRing(telemetry_columns(config), ring_ticks)
        self.trials = trials or TrialBook()
        self.realtime = realtime
        self._commands = CommandQueue()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._started = threading.Event()
        self._gains_version = 0
        self.gains_log: deque[GainsChange] = deque(maxlen=1000)
        self._log_gains("initial")
        self._estop = False
        self._hold: np.ndarray | None = None
        self._error: str | None = None
        self.timer = LoopTimer()
        self.backend: Backend | None = None
        self._snapshot: Snapshot | None = None
        self.events = EventLog()
        """What happened: falls, sensor faults, simulation resets, halts, e-stops, backend switches."""
        self._fault_kind: str | None = None  # the sensor fault now, without its values
        self._fallen = False
        self._enabled_before_fall: bool | None = None
        self.on_fall_hardware = config.fall_on_hardware

    # -- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="pushlab-runtime", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout=30.0):
            raise RuntimeError("the runtime did not start within 30 s")
        if self._error and self._snapshot is None:
            raise RuntimeError(self._error)

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None
        self.trials.close()  # the finished trials on disk

    def set_event_sink(self, fn: Callable[[dict], None]) -> None:
        """Called (in the loop thread) with every event, e.g. to append it to a file."""
        self.events.sink = fn

    def _event(self, kind: str, message: str) -> None:
        self.events.add(kind, message, time_s=self._now())

    @property
    def snapshot(self) -> Snapshot:
        snap = self._snapshot
        if snap is None:
            raise RuntimeError("the runtime has not produced a snapshot yet")
        return snap

    def has_body(self, name: str) -> bool:
        """Whether the robot has a body of this name (a push may name one)."""
        return name in self.rm.robot_body_names

    @property
    def is_simulation(self) -> bool:
        return isinstance(self.backend, SimulationExtras)

    # -- commands (any thread) -------------------------------------------------------------------

    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` in the loop thread at the start of the next tick; its result comes in the future."""
        if not self._running.is_set():
            fut: Future = Future()
            fut.set_exception(RuntimeError("the runtime is not running"))
            return fut
        return self._commands.put(fn)

    def set_gains(self, gains: Gains, source: str = "api") -> Future:
        def apply() -> int:
            self.controller.gains = gains
            self._log_gains(source)
            return self._gains_version

        return self.submit(apply)

    def set_priority(self, priority: Priority) -> Future:
        """Strategy priority on/off and its blend thresholds (a validated value)."""

        def apply() -> dict:
            self.controller.priority = priority
            return priority.__dict__.copy()

        return self.submit(apply)

    def patch_gains(self, changes: dict[str, dict[str, float]], source: str = "api") -> Future:
        """Change some groups against the gains in force when the loop applies it (no lost update)."""

        def apply() -> int:
            self.controller.gains = self.controller.gains.replace(changes)
            self._log_gains(source)
            return self._gains_version

        return self.submit(apply)

    @property
    def gains(self) -> Gains:
        return self.controller.gains

    @property
    def gains_version(self) -> int:
        return self._gains_version

    def set_controller(self, enabled: bool | None = None, strategies: frozenset[str] | None = None) -> Future:
        def apply() -> dict:
            if enabled is not None:
                self.controller.enabled = enabled
            if strategies is not None:
                self.controller.strategies = frozenset(strategies)
            return {"enabled": self.controller.enabled, "strategies": sorted(self.controller.strategies)}

        return self.submit(apply)

    def push(self, request: PushRequest) -> Future:
        def apply() -> dict:
            if not isinstance(self.backend, SimulationExtras):
                raise SafetyError("pushes on a real robot are physical: push it by hand (or with a ball)")
            if self._estop:
                raise SafetyError("e-stop is engaged; release it before pushing")
            self.backend.push(request)
            self.trials.note_push(request, self._now())
            return {"time": self._now(), "impulse_Ns": request.impulse_ns, "force_N": request.force_n}

        return self.submit(apply)

    def reset(self) -> Future:
        def apply() -> dict:
            if not isinstance(self.backend, SimulationExtras):
                raise SafetyError("reset is only for simulations; stand the robot up by hand")
            self._reset_backend()
            self._event("reset", "the simulation was reset" + ("; the e-stop stays engaged" if self._estop else ""))
            return {"time": self._now()}

        return self.submit(apply)

    def estop(self) -> Future:
        def apply() -> dict:
            self._estop = True
            self._hold = self._obs.q.copy()
            if self.backend is not None:  # a halted backend has stopped already; the e-stop still holds
                self.backend.stop()
            self._event("estop", "e-stop engaged")
            return {"estop": True}

        return self.submit(apply)

    def estop_release(self) -> Future:
        def apply() -> dict:
            if self.backend is None:
                raise SafetyError(f"the backend is halted ({self._error}); switch or restart it before releasing")
            self._estop = False
            self._hold = None
            self.backend.resume()
            self.controller.reset(self._obs.q)
            self._event("estop_release", "e-stop released")
            return {"estop": False}

        return self.submit(apply)

    def arm(self) -> Future:
        def apply() -> dict:
            arm = getattr(self.backend, "arm", None)
            if arm is None:
                raise SafetyError("this backend needs no arming (a simulation drives its servos always)")
            if self._estop:
                raise SafetyError("e-stop is engaged; release it before arming")
            arm()
            self.controller.reset(self._obs.q)
            self._event("arm", "torque on")
            return {"armed": True}

        return self.submit(apply)

    def disarm(self) -> Future:
        def apply() -> dict:
            disarm = getattr(self.backend, "disarm", None)
            if disarm is None:
                raise SafetyError("this backend has no torque to switch off (a simulation)")
            disarm()
            self._event("disarm", "torque off")
            return {"armed": False}

        return self.submit(apply)

    def set_servo_gains(self, changes: dict[str, dict[str, int]]) -> Future:
        """Servo position P/I/D gains per joint group (hardware only), in the servos' own units."""

        def apply() -> dict:
            setter = getattr(self.backend, "set_servo_gains", None)
            if setter is None:
                raise SafetyError("servo gains are a hardware setting; the simulation's servos are in its model")
            for group, gains in changes.items():
                setter(group, gains)
            return {"servo_gains": changes}

        return self.submit(apply)

    def switch_backend(self, factory: Callable[[], Backend], name: str, what: str = "") -> Future:
        """Start another backend, then stop the old one safely (torque off); gains and trials stay.

        The new backend is opened first: when it cannot start, the old one goes on untouched.
        ``what`` says more in the event (``the identified plant``)."""

        def apply() -> dict:
            try:
                new = factory()
                obs = new.reset()
            except Exception as exc:
                raise SafetyError(f"could not start the {name} backend: {exc}") from exc
            old, self.backend = self.backend, new
            self.timer.prioritise(new, self.loop_nice, self.loop_rt_priority)
            if old is not None:
                try:
                    old.stop()
                finally:
                    old.close()
            self.trials.abort_running("backend switched")
            self.backend_name = name
            self._obs = obs
            self.controller.reset(obs.q)
            self._fallen = False
            self.telemetry.clear()
            self._error = None
            if self._estop:  # an e-stop is the user's to release, not a switch's
                self._hold = obs.q.copy()
                new.stop()
            disarmed = " (disarmed)" if getattr(new, "armed", None) is False else ""
            self._event("backend", f"switched to {name}" + (f" ({what})" if what else "") + disarmed
                        + ("; the e-stop stays engaged" if self._estop else ""))
            return {"backend": name, "armed": getattr(new, "armed", None)}

        return self.submit(apply)

    def start_trial(self, seconds: float, label: str = "") -> Future:
        def apply() -> dict:
            trial = self.trials.start(label=label, seconds=seconds, start_time=self._now(),
                                      start_tick=self.telemetry.total, gains_version=self._gains_version,
                                      gains=self.controller.gains.to_dict(),
                                      strategies=sorted(self.controller.strategies),
                                      enabled=self.controller.enabled,
                                      feet_displacement=float(self.backend.ground_truth().feet_displacement)
                                      if isinstance(self.backend, SimulationExtras) else 0.0)
            return trial.summary()

        return self.submit(apply)

    # -- loop (the runtime thread) ---------------------------------------------------------------

    def _now(self) -> float:
        return float(self._obs.time) if getattr(self, "_obs", None) is not None else 0.0

    def _log_gains(self, source: str) -> None:
        self._gains_version += 1
        self.gains_log.append(GainsChange(self._gains_version, self._now(), time.time(), source,
                                          self.controller.gains.to_dict()))

    def _reset_backend(self) -> None:
        assert self.backend is not None, "only a running simulation is reset"
        self._obs = self.backend.reset()
        self.controller.reset(self._obs.q)
        if self._fallen and self._enabled_before_fall is not None:
            self.controller.enabled = self._enabled_before_fall
        self._fallen, self._enabled_before_fall = False, None
        if self._estop:  # the e-stop holds the new pose: it is the user's to release
            self._hold = self._obs.q.copy()
            self.backend.stop()
        self.telemetry.clear()
        self.trials.abort_running("reset")

    def _open(self, factory: Callable[[], Backend]) -> None:
        self.backend = factory()
        self._obs = self.backend.reset()
        self.controller.reset(self._obs.q)
        self.telemetry.clear()

    def _halt(self, why: str) -> None:
        """The backend cannot go on (a hardware one): torque off, close it, keep serving."""
        self._error = why
        self._event("halt", why)
        log.error("backend halted: %s", why)
        backend, self.backend = self.backend, None
        if backend is not None:
            try:
                backend.stop()
            finally:
                backend.close()
        self.trials.abort_running("backend halted")

    def _publish_halted(self) -> None:
        snap = self._snapshot
        if snap is not None and (snap.status != "halted" or snap.error != self._error):
            self._snapshot = replace(snap, status="halted", error=self._error, backend=self.backend_name,
                                     armed=False, _cache={})

    def _run(self) -> None:
        try:
            self._open(self._backend_factory)
            self.timer.prioritise(self.backend, self.loop_nice, self.loop_rt_priority)
            self._publish(self.controller.step(self._obs), None, 0.0)
        except Exception as exc:  # noqa: BLE001
            self._error = f"backend failed to start: {exc}"
            log.exception("backend failed to start")
            self._started.set()
            self._running.clear()
            return
        self._started.set()
        limiter = RateLimiter(self.config.control_period_s, reserve=self.lock_reserve_s) if self.realtime else None
        self.timer.limiter = limiter
        try:
            self.timer.start()
            while self._running.is_set():
                t_drain = time.perf_counter()
                self._commands.drain()
                if self.backend is None:
                    self._publish_halted()
                    self.timer.spare_time(None)
                    time.sleep(self.config.control_period_s)
                    continue
                t0 = time.perf_counter()
                self.timer.tick_started(t0, t0 - t_drain)
                try:
                    self._obs = self.backend.sense() or self._obs  # hardware reads now (Backend.sense)
                    step = self.controller.step(self._obs)
                    command = Command(self._hold) if self._estop and self._hold is not None else step.command
                    self._obs = self.backend.step(command)
                except BackendError as exc:
                    if isinstance(self.backend, SimulationExtras):
                        self._error = str(exc)
                        self._event("sim_reset", f"{exc}; the simulation was reset"
                                    + ("; the e-stop stays engaged" if self._estop else ""))
                        self._reset_backend()  # a blown-up simulation starts over, e-stop and all
                    else:
                        self._halt(str(exc))
                    continue
                t1 = time.perf_counter()
                self._publish(step, command, limiter.lateness if limiter else 0.0)
                t2 = time.perf_counter()
                self.timer.spare_time(limiter)
                if limiter is not None:
                    limiter.sleep()
                self.timer.tick_done(t1 - t0, t2 - t1, limiter.lateness if limiter else 0.0)
        except Exception as exc:  # noqa: BLE001
            self._error = f"runtime stopped: {exc}"
            log.exception("runtime stopped")
        finally:
            self._running.clear()
            self.timer.stop()
            if self.backend is not None:
                try:
                    self.backend.stop()
                finally:
                    self.backend.close()
            self._commands.fail_pending("the runtime stopped")

    def _publish(self, step: ControlStep, command: Command | None, lateness: float) -> None:
        self.timer.ticks += 1
        kind = fault_kind(step.fault)
        if kind != self._fault_kind:
            if step.fault is not None:
                self._event("sensor_fault", f"{step.fault}: holding the last safe command")
            else:
                self._event("sensor_ok", "sensor data is usable again")
            self._fault_kind = kind
        est = step.estimate
        if est is None:
            return  # no good reading yet: nothing to show
        truth = self.backend.ground_truth() if isinstance(self.backend, SimulationExtras) else None
        fallen = truth.fallen if truth is not None else est.tilt > self.config.fall_tilt_rad
        if fallen and not self._fallen:
            self._on_fall()
        fill_row(self.telemetry.row(), t=self._obs.time, step=step, est=est, truth=truth, fallen=fallen,
                 gains_version=self._gains_version, lateness=lateness, group_keys=self.config.group_keys)
        self.telemetry.commit()
        stepper = self.controller.stepper
        trial = self.trials.update(self.telemetry, self.config, polygon=self.standing_polygon,
                                   steps=stepper.steps if stepper is not None else 0, truth=truth)
        status = status_of(fault=step.fault is not None, estop=self._estop,
                           armed=getattr(self.backend, "armed", None), fallen=fallen,
                           recovering=bool(np.linalg.norm(step.error) > self.config.settle_radius_m))
        snap = Snapshot(
            time=float(self._obs.time), tick=self.timer.ticks, com=truth.com if truth is not None else est.com,
            cp_est=est.cp, cp_true=truth.cp if truth is not None else None, cp_ref=step.cp_ref,
            cop=truth.cop if truth is not None else None, cmp_est=est.cmp,
            cmp_true=truth.cmp if truth is not None else None, support_polygon=est.support_polygon,
            support_polygon_true=truth.support_polygon if truth is not None else None, fallen=bool(fallen),
            tilt=float(truth.tilt if truth is not None else est.tilt), controller_enabled=self.controller.enabled,
            strategies=tuple(s for s in ALL_STRATEGIES if s in self.controller.strategies),
            gains_version=self._gains_version, estop=self._estop,
            push_force=truth.push_force if truth is not None else None, group_output=dict(step.group_output),
            q=self._obs.q, loop=self.timer.stats(), backend=self.backend_name, status=status,
            error=self._error or step.fault,
            trial=trial, body_poses=self._body_poses(), armed=getattr(self.backend, "armed", None),
            backend_status=status_of_backend(self.backend),
            blend=step.blend, capture_region=self.controller.capture_region(),
            step=step_dict(step.step),
        )
        self._snapshot = snap

    def _on_fall(self) -> None:
        """Stop driving recovery: the nominal pose in simulation, torque off (or the nominal pose,
        as configured) on hardware."""
        self._fallen = True
        self._enabled_before_fall = self.controller.enabled
        self.controller.enabled = False
        if (self.backend is not None and not isinstance(self.backend, SimulationExtras)
                and self.on_fall_hardware == "torque_off"):
            self.backend.stop()
            self._event("fall", "the robot fell: torque off")
        else:
            self._event("fall", "the robot fell: recovery stopped, moving to the nominal pose")

    def _body_poses(self) -> np.ndarray:
        """World poses of the robot's bodies, (n_bodies, 7) pos + wxyz: the simulation's own,
        or on hardware the estimator's forward kinematics from encoders and IMU."""
        data = getattr(self.backend, "data", None)
        if data is None:
            return self.controller.estimator.body_poses()
        bodies = self.rm.robot_bodies
        return np.concatenate([data.xpos[bodies], data.xquat[bodies]], axis=1)

    def standing_polygon(self) -> np.ndarray:
        """The standing support polygon [m], (k, 2)."""
        return self.rm.standing_pose().support_polygon
