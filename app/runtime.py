"""The live runtime: one thread owns the backend and runs the control loop.

HTTP handlers and GUI callbacks never touch the backend or the controller.
They call :meth:`Runtime.submit` (through the helpers below), which puts a
command on a queue and returns a :class:`concurrent.futures.Future`; the loop
applies queued commands at the start of a tick. Readers get the latest
:class:`Snapshot`, an immutable value swapped once per tick.

Pacing is real time through :class:`RateLimiter`, which never bursts to catch
up after a late tick and counts late ticks.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.telemetry import TelemetryRing, telemetry_columns
from app.trials import TrialBook
from backends.base import Backend, BackendError, PushRequest, SimulationExtras
from controller.balance import BalanceController
from controller.config import ALL_STRATEGIES, RobotConfig
from controller.errors import SafetyError
from controller.gains import Gains
from controller.model import RobotModel
from controller.types import Command

log = logging.getLogger("pushlab.runtime")


def _locked_sleep_until() -> Callable[[float], None] | None:
    """A sleep until an absolute ``time.perf_counter()`` time that keeps the interpreter lock
    (libc's ``clock_nanosleep`` through ``ctypes.PyDLL``; CLOCK_MONOTONIC is perf_counter's
    clock on Linux). None where that is not available."""
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.PyDLL(ctypes.util.find_library("c") or "libc.so.6")
        nanosleep = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None

    class _Timespec(ctypes.Structure):
        _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

    clock_monotonic, timer_abstime = 1, 1
    ts = _Timespec()
    ref = ctypes.byref(ts)

    def sleep_until(t: float) -> None:
        ts.tv_sec = int(t)
        ts.tv_nsec = int((t - int(t)) * 1e9)
        nanosleep(clock_monotonic, timer_abstime, ref, None)

    return sleep_until


def _tighten_timer_slack() -> None:
    """Let the kernel wake this thread within 1 µs of its timers, not the default 50 µs
    (Linux ``PR_SET_TIMERSLACK``, per thread); elsewhere nothing."""
    import ctypes
    import ctypes.util
    import sys

    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK


class RateLimiter:
    """Sleeps until the next tick of a fixed period; never bursts after a late tick.

    In a process where other threads run Python, a thread that wakes from a sleep must first
    win back the interpreter lock, which can take a switch interval or longer; that wait lands
    on the period. With ``reserve`` > 0 the limiter wakes that much early, takes the lock, and
    sleeps the rest of the way holding it (the other threads pause for at most ``reserve`` per
    tick), so the tick starts on time.

    Args:
        period: [s].
        clock, sleep: Injected for tests (a fake clock); ``time.perf_counter``/``time.sleep``.
        late_tolerance: A tick that starts more than this after its deadline is late [s].
        reserve: How early to take the interpreter lock before each deadline [s]; 0 for none.
    """

    def __init__(self, period: float, *, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, late_tolerance: float = 0.001,
                 reserve: float = 0.0) -> None:
        self.period = period
        self._clock = clock
        self._sleep = sleep
        self.late_tolerance = late_tolerance
        self._sleep_until = _locked_sleep_until() if reserve > 0 else None
        self.reserve = reserve if self._sleep_until is not None else 0.0
        self._next = clock() + period
        self.late_ticks = 0
        self.lateness = 0.0
        """How late the last tick was [s] (0 when on time)."""

    def sleep(self) -> float:
        now = self._clock()
        remaining = self._next - now
        if remaining > 0:
            if self.reserve:
                if remaining > self.reserve:
                    self._sleep(remaining - self.reserve)  # lets the lock go
                self._sleep_until(self._next)  # keeps it
            else:
                self._sleep(remaining)
            self._next += self.period
            self.lateness = 0.0
        else:
            self.lateness = -remaining
            if self.lateness > self.late_tolerance:
                self.late_ticks += 1
            self._next = now + self.period  # start afresh: no burst of catch-up ticks
        return self.lateness


@dataclass(frozen=True)
class LoopStats:
    ticks: int
    late_ticks: int
    period_p50_ms: float
    period_p99_ms: float
    period_max_ms: float
    step_p50_us: float
    step_p99_us: float


@dataclass(frozen=True)
class Snapshot:
    """The latest state, immutable. Arrays are world frame, SI units."""

    time: float
    tick: int
    com: np.ndarray
    cp_est: np.ndarray
    cp_true: np.ndarray | None
    cp_ref: np.ndarray
    cop: np.ndarray | None
    cmp_est: np.ndarray
    cmp_true: np.ndarray | None
    support_polygon: np.ndarray
    support_polygon_true: np.ndarray | None
    fallen: bool
    tilt: float
    controller_enabled: bool
    strategies: tuple[str, ...]
    gains_version: int
    estop: bool
    push_force: np.ndarray | None
    group_output: dict[str, float]
    q: np.ndarray
    loop: LoopStats
    backend: str
    status: str
    error: str | None
    trial: dict | None
    body_poses: np.ndarray | None = None
    armed: bool | None = None
    backend_status: dict | None = None
    blend: float = 1.0
    capture_region: np.ndarray | None = None
    step: dict | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready dict (computed once per snapshot)."""
        cached = self._cache.get("dict")
        if cached is not None:
            return cached

        def arr(a: np.ndarray | None) -> list | None:
            if a is None:
                return None
            a = np.asarray(a, dtype=float)
            if not np.all(np.isfinite(a)):
                return None
            return a.round(6).tolist()

        out = {
            "time": round(self.time, 4), "tick": self.tick, "com": arr(self.com), "cp_est": arr(self.cp_est),
            "cp_true": arr(self.cp_true), "cp_ref": arr(self.cp_ref), "cop": arr(self.cop),
            "cmp_est": arr(self.cmp_est), "cmp_true": arr(self.cmp_true),
            "support_polygon": arr(self.support_polygon), "support_polygon_true": arr(self.support_polygon_true),
            "fallen": self.fallen, "tilt": round(self.tilt, 5), "controller_enabled": self.controller_enabled,
            "strategies": list(self.strategies), "gains_version": self.gains_version, "estop": self.estop,
            "push_force": arr(self.push_force), "group_output": {k: round(v, 5) for k, v in self.group_output.items()},
            "loop": self.loop.__dict__, "backend": self.backend, "status": self.status, "error": self.error,
            "trial": self.trial, "armed": self.armed, "backend_status": self.backend_status,
            "blend": round(self.blend, 3), "capture_region": arr(self.capture_region), "step": self.step,
        }
        self._cache["dict"] = out
        return out

    def to_json(self) -> str:
        """The JSON text of :meth:`to_dict` (computed once per snapshot, shared by all clients)."""
        cached = self._cache.get("json")
        if cached is None:
            cached = self._cache["json"] = json.dumps(self.to_dict(), separators=(",", ":"))
        return cached


@dataclass(frozen=True)
class GainsChange:
    version: int
    time: float
    wall_time: float
    source: str
    gains: dict


def fault_kind(fault: str | None) -> str | None:
    """A sensor fault without its measured values: "encoder jump on joint 4: 0.371 rad in one
    tick" and the same joint's 0.398 rad next tick are one fault, logged once, and so are the
    counts of a frozen IMU (a new event each tick would flush the event log in seconds)."""
    return None if fault is None else re.sub(r"[-+]?\d+\.\d+|\d+ identical", "#", fault)


class Runtime:
    """Owns one backend and one controller; runs the loop in its own thread.

    Args:
        config: The robot configuration.
        backend_factory: Builds the backend (called in the loop thread).
        gains: Initial gains (the configuration's defaults when omitted).
        telemetry_seconds: Length of the telemetry ring [s] (at least 60).
        trials: Where trials are kept (in memory when omitted).
        realtime: Pace at the control rate (False: as fast as possible, for tests).
    """

    def __init__(self, config: RobotConfig, backend_factory: Callable[[], Backend], *,
                 gains: Gains | None = None, telemetry_seconds: float = 60.0, trials: TrialBook | None = None,
                 realtime: bool = True, backend_name: str = "mujoco", loop_nice: int | None = None,
                 lock_reserve_s: float = 0.0) -> None:
        self.config = config
        self.loop_nice = loop_nice
        self.lock_reserve_s = lock_reserve_s
        """How early before each tick the control thread takes the interpreter lock [s]."""
        """Nice value for the control thread (-20..19; lower runs first), None to leave it."""
        self._backend_factory = backend_factory
        self.backend_name = backend_name
        self.rm = RobotModel(config)
        self.controller = BalanceController(config, gains=gains, robot_model=self.rm)
        _ = self.controller.stepper  # build the stepping planner now, not in the first tick
        self.columns = telemetry_columns(config)
        self.telemetry = TelemetryRing(self.columns, int(math.ceil(max(telemetry_seconds, 60.0)
                                                                   / config.control_period_s)) + 1)
        self.trials = trials or TrialBook()
        self.realtime = realtime
        self._queue: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._started = threading.Event()
        self._gains_version = 0
        self.gains_log: deque[GainsChange] = deque(maxlen=1000)
        self._log_gains("initial")
        self._estop = False
        self._hold: np.ndarray | None = None
        self._error: str | None = None
        self._periods = deque(maxlen=2000)
        self._steps_us = deque(maxlen=2000)
        self._limiter: RateLimiter | None = None
        self.backend: Backend | None = None
        self._snapshot: Snapshot | None = None
        self._ticks = 0
        self.events: deque[dict] = deque(maxlen=500)
        """What happened: falls, sensor faults, simulation resets, halts, backend switches."""
        self._event_sink: Callable[[dict], None] | None = None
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

    def set_event_sink(self, fn: Callable[[dict], None]) -> None:
        """Called (in the loop thread) with every event, e.g. to append it to a file."""
        self._event_sink = fn

    def _event(self, kind: str, message: str) -> None:
        event = {"time": self._now(), "wall_time": time.time(), "kind": kind, "message": message}
        self.events.append(event)
        (log.warning if kind in ("fall", "sensor_fault", "halt", "sim_reset") else log.info)("%s: %s", kind, message)
        if self._event_sink is not None:
            try:
                self._event_sink(event)
            except Exception:  # noqa: BLE001 - a full disk must not stop the loop
                log.exception("event sink failed")

    @property
    def snapshot(self) -> Snapshot:
        snap = self._snapshot
        if snap is None:
            raise RuntimeError("the runtime has not produced a snapshot yet")
        return snap

    def has_body(self, name: str) -> bool:
        import mujoco

        i = mujoco.mj_name2id(self.rm.model, mujoco.mjtObj.mjOBJ_BODY, name)
        return i >= 0 and i in set(self.rm.robot_bodies.tolist())

    @property
    def is_simulation(self) -> bool:
        return isinstance(self.backend, SimulationExtras)

    # -- commands (any thread) -------------------------------------------------------------------

    def submit(self, fn: Callable[[], Any]) -> Future:
        fut: Future = Future()
        if not self._running.is_set():
            fut.set_exception(RuntimeError("the runtime is not running"))
            return fut
        self._queue.put((fn, fut))
        return fut

    def set_gains(self, gains: Gains, source: str = "api") -> Future:
        def apply() -> int:
            self.controller.gains = gains
            self._log_gains(source)
            return self._gains_version

        return self.submit(apply)

    def set_priority(self, priority) -> Future:  # noqa: ANN001 - controller.balance.Priority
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
            return {"time": self._now()}

        return self.submit(apply)

    def estop(self) -> Future:
        def apply() -> dict:
            self._estop = True
            self._hold = self._obs.q.copy()
            self.backend.stop()
            log.warning("e-stop engaged at t = %.3f s", self._now())
            return {"estop": True}

        return self.submit(apply)

    def estop_release(self) -> Future:
        def apply() -> dict:
            self._estop = False
            self._hold = None
            self.backend.resume()
            self.controller.reset(self._obs.q)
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
            return {"armed": True}

        return self.submit(apply)

    def disarm(self) -> Future:
        def apply() -> dict:
            disarm = getattr(self.backend, "disarm", None)
            if disarm is None:
                raise SafetyError("this backend has no torque to switch off (a simulation)")
            disarm()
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

    def switch_backend(self, factory: Callable[[], Backend], name: str) -> Future:
        """Start another backend, then stop the old one safely (torque off); gains and trials stay.

        The new backend is opened first: when it cannot start, the old one goes on untouched.
        """

        def apply() -> dict:
            try:
                new = factory()
                obs = new.reset()
            except Exception as exc:
                raise SafetyError(f"could not start the {name} backend: {exc}") from exc
            old, self.backend = self.backend, new
            if old is not None:
                try:
                    old.stop()
                finally:
                    old.close()
            self.trials.abort_running("backend switched")
            self.backend_name = name
            self._obs = obs
            self.controller.reset(obs.q)
            self._estop = False
            self._hold = None
            self._fallen = False
            self.telemetry.clear()
            self._error = None
            self._event("backend", f"switched to {name}" + (" (disarmed)" if getattr(new, "armed", None)
                                                              is False else ""))
            return {"backend": name, "armed": getattr(new, "armed", None)}

        return self.submit(apply)

    def start_trial(self, seconds: float, label: str = "") -> Future:
        def apply() -> dict:
            trial = self.trials.start(label=label, seconds=seconds, start_time=self._now(),
                                      start_tick=self.telemetry.total, gains_version=self._gains_version,
                                      gains=self.controller.gains.to_dict(),
                                      strategies=sorted(self.controller.strategies),
                                      enabled=self.controller.enabled,
                                      feet_displacement=self._feet_displacement())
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
        self._obs = self.backend.reset()
        self.controller.reset(self._obs.q)
        if self._fallen and self._enabled_before_fall is not None:
            self.controller.enabled = self._enabled_before_fall
        self._fallen = False
        self._enabled_before_fall = None
        self._estop = False
        self._hold = None
        self.telemetry.clear()
        self.trials.abort_running("reset")

    def _feet_displacement(self) -> float:
        if isinstance(self.backend, SimulationExtras):
            return float(self.backend.ground_truth().feet_displacement)
        return 0.0

    def _drain(self) -> None:
        while True:
            try:
                fn, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                fut.set_exception(exc)

    def _open(self, factory: Callable[[], Backend]) -> None:
        self.backend = factory()
        self._obs = self.backend.reset()
        self.controller.reset(self._obs.q)
        self._estop = False
        self._hold = None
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
            from dataclasses import replace

            self._snapshot = replace(snap, status="halted", error=self._error, backend=self.backend_name,
                                     armed=False, _cache={})

    def _run(self) -> None:
        self._raise_priority()
        try:
            self._open(self._backend_factory)
            self._publish(self.controller.step(self._obs), None, 0.0)
        except Exception as exc:  # noqa: BLE001
            self._error = f"backend failed to start: {exc}"
            log.exception("backend failed to start")
            self._started.set()
            self._running.clear()
            return
        self._started.set()
        self._limiter = (RateLimiter(self.config.control_period_s, reserve=self.lock_reserve_s)
                         if self.realtime else None)
        last = time.perf_counter()
        try:
            while self._running.is_set():
                self._drain()
                if self.backend is None:
                    self._publish_halted()
                    time.sleep(self.config.control_period_s)
                    continue
                t0 = time.perf_counter()
                self._periods.append(t0 - last)
                last = t0
                step = self.controller.step(self._obs)
                command = Command(self._hold) if self._estop and self._hold is not None else step.command
                try:
                    self._obs = self.backend.step(command)
                except BackendError as exc:
                    if isinstance(self.backend, SimulationExtras):
                        self._error = str(exc)
                        stopped = self._estop
                        self._event("sim_reset", f"{exc}; the simulation was reset"
                                    + ("; the e-stop stays engaged" if stopped else ""))
                        self._reset_backend()  # a blown-up simulation starts over
                        if stopped:  # an e-stop is the user's to release, not a blow-up's
                            self._estop = True
                            self._hold = self._obs.q.copy()
                            self.backend.stop()
                    else:
                        self._halt(str(exc))
                    continue
                self._steps_us.append((time.perf_counter() - t0) * 1e6)
                self._publish(step, command, self._limiter.lateness if self._limiter else 0.0)
                if self._limiter is not None:
                    self._limiter.sleep()
        except Exception as exc:  # noqa: BLE001
            self._error = f"runtime stopped: {exc}"
            log.exception("runtime stopped")
        finally:
            self._running.clear()
            if self.backend is not None:
                try:
                    self.backend.stop()
                finally:
                    self.backend.close()
            self._fail_pending()

    def _raise_priority(self) -> None:
        """Give this (the control) thread a higher CPU priority than the rest of the machine
        when allowed (root, or CAP_SYS_NICE): on a busy computer the kernel then wakes it first.
        A nice value, not a real-time class: a real-time thread that busy-waits (the Dynamixel
        SDK does, for its packet timeouts) starves everything else on its core."""
        _tighten_timer_slack()
        if self.loop_nice is None:
            return
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.loop_nice)
        except (AttributeError, OSError) as exc:
            log.info("control loop keeps its priority (could not set nice %d: %s)", self.loop_nice, exc)

    def _fail_pending(self) -> None:
        while True:
            try:
                _, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            if fut.set_running_or_notify_cancel():
                fut.set_exception(RuntimeError("the runtime stopped"))

    def _stats(self) -> LoopStats:
        # Percentiles over the last 2000 ticks, recomputed every 25 ticks (not per tick).
        if self._ticks % 25 and getattr(self, "_stats_cache", None) is not None:
            cached = self._stats_cache
            return LoopStats(**{**cached.__dict__, "ticks": self._ticks,
                                "late_ticks": self._limiter.late_ticks if self._limiter else 0})
        self._stats_cache = self._compute_stats()
        return self._stats_cache

    def loop_stats(self, last_ticks: int | None = None) -> LoopStats:
        """Loop statistics over the last ``last_ticks`` ticks (all kept, up to 2000, when None)."""
        return self._compute_stats(last_ticks)

    def _compute_stats(self, last_ticks: int | None = None) -> LoopStats:
        periods = list(self._periods)  # a copy: the loop thread appends meanwhile
        steps = list(self._steps_us)
        if last_ticks is not None:
            periods, steps = periods[-last_ticks:], steps[-last_ticks:]
        periods = np.asarray(periods) * 1000.0 if periods else np.zeros(1)
        steps = np.asarray(steps) if steps else np.zeros(1)
        return LoopStats(
            ticks=self._ticks, late_ticks=self._limiter.late_ticks if self._limiter else 0,
            period_p50_ms=round(float(np.percentile(periods, 50)), 3),
            period_p99_ms=round(float(np.percentile(periods, 99)), 3),
            period_max_ms=round(float(periods.max()), 3),
            step_p50_us=round(float(np.percentile(steps, 50)), 1),
            step_p99_us=round(float(np.percentile(steps, 99)), 1),
        )

    def _publish(self, step, command: Command | None, lateness: float) -> None:  # noqa: ANN001
        self._ticks += 1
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
        row = self.telemetry.row()
        nan2 = (math.nan, math.nan)
        row[:] = (
            self._obs.time, *(truth.com if truth is not None else est.com), *est.cp,
            *(truth.cp if truth is not None else nan2), *step.cp_ref, *(truth.cop if truth is not None else nan2),
            *est.cmp, *(truth.cmp if truth is not None else nan2), truth.tilt if truth is not None else est.tilt,
            float(fallen), *(truth.push_force[:2] if truth is not None else (0.0, 0.0)),
            self._gains_version, lateness, *(step.group_output[k] for k in self.config.group_keys),
        )
        self.telemetry.commit()
        trial = self.trials.update(self, truth)
        if step.fault is not None:
            status = "sensor fault"
        elif self._estop:
            status = "e-stop"
        elif getattr(self.backend, "armed", True) is False:
            status = "disarmed"
        elif fallen:
            status = "fell"
        elif np.linalg.norm(step.error) > self.config.settle_radius_m:
            status = "recovering"
        else:
            status = "standing"
        snap = Snapshot(
            time=float(self._obs.time), tick=self._ticks, com=truth.com if truth is not None else est.com,
            cp_est=est.cp, cp_true=truth.cp if truth is not None else None, cp_ref=step.cp_ref,
            cop=truth.cop if truth is not None else None, cmp_est=est.cmp,
            cmp_true=truth.cmp if truth is not None else None, support_polygon=est.support_polygon,
            support_polygon_true=truth.support_polygon if truth is not None else None, fallen=bool(fallen),
            tilt=float(truth.tilt if truth is not None else est.tilt), controller_enabled=self.controller.enabled,
            strategies=tuple(s for s in ALL_STRATEGIES if s in self.controller.strategies),
            gains_version=self._gains_version, estop=self._estop,
            push_force=truth.push_force if truth is not None else None, group_output=dict(step.group_output),
            q=self._obs.q, loop=self._stats(), backend=self.backend_name, status=status,
            error=self._error or step.fault,
            trial=trial, body_poses=self._body_poses(), armed=getattr(self.backend, "armed", None),
            backend_status=self.backend.status() if hasattr(self.backend, "status") else None,
            blend=step.blend, capture_region=self.controller.capture_region(),
            step=None if step.step is None else {
                "phase": step.step.phase, "swing_foot": step.step.swing_foot,
                "target_xy": [round(float(v), 4) for v in step.step.target_xy],
                "foot_polygon": step.step.foot_polygon.round(4).tolist(), "progress": round(step.step.progress, 3),
                "steps": step.step.steps},
        )
        self._snapshot = snap

    def _on_fall(self) -> None:
        """Stop driving recovery: the nominal pose in simulation, torque off (or the nominal pose,
        as configured) on hardware."""
        self._fallen = True
        self._enabled_before_fall = self.controller.enabled
        self.controller.enabled = False
        if not isinstance(self.backend, SimulationExtras) and self.on_fall_hardware == "torque_off":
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
