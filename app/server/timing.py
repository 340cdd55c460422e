"""Pacing of the live loop: a rate limiter that never bursts, and its statistics.

Also the priorities the server runs at (Linux nice values), so the control thread gets the
CPU first on a busy computer.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from app.server.collector import LoopCollector
from app.server.stalls import StallRecorder
from backends.base import Backend
from backends.priority import autogroup_nice, set_session_priority

log = logging.getLogger("pushlab.runtime")

LOOP_NICE = -10
"""The control thread's nice value where the process may raise priority (root, CAP_SYS_NICE):
ahead of the load generators, browsers and compilers that share the computer."""

LOOP_RT_PRIORITY = 10
"""The control thread's ``SCHED_FIFO`` priority (1-99) where allowed and the backend does not
busy-wait (:func:`raise_thread_priority`); 0 for a nice value only. Low among real-time
threads: the kernel's own (interrupt threads at 50) stay ahead of it."""

LOCK_RESERVE_MS = 1.0
"""The control thread wakes this early, takes the interpreter lock and waits out the rest of
the period holding it (see :class:`RateLimiter`). Measured under the server benchmark's load:
loop period p99 10.6-11.6 ms without, 10.2-10.5 ms with 1 ms; 2 ms was no better."""

SERVER_NICE = 5
"""How much lower than the control loop the web server, the dashboard and the experiment
workers run (Linux nice). Lowering is always allowed; raising the loop would need root."""


def _locked_sleep_until() -> Callable[[float], None] | None:
    """A sleep until an absolute ``time.perf_counter()`` time that keeps the interpreter lock
    (libc's ``clock_nanosleep`` through ``ctypes.PyDLL``; CLOCK_MONOTONIC is perf_counter's
    clock on Linux). None where that is not available."""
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


def tighten_timer_slack() -> None:
    """Let the kernel wake this thread within 1 µs of its timers, not the default 50 µs
    (Linux ``PR_SET_TIMERSLACK``, per thread); elsewhere nothing."""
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
        sleep_until: Injected for tests: a sleep until an absolute ``clock`` time that keeps the
            interpreter lock (libc's ``clock_nanosleep`` where available).
        late_tolerance: A tick that starts more than this after its deadline is late [s].
        reserve: How early to take the interpreter lock before each deadline [s]; 0 for none.
    """

    def __init__(self, period: float, *, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, late_tolerance: float = 0.001,
                 reserve: float = 0.0, sleep_until: Callable[[float], None] | None = None) -> None:
        self.period = period
        self._clock = clock
        self._sleep = sleep
        self.late_tolerance = late_tolerance
        self._sleep_until = sleep_until or (_locked_sleep_until() if reserve > 0 else None)
        self.reserve = reserve if self._sleep_until is not None else 0.0
        self._next = clock() + period
        self.late_ticks = 0
        self.lateness = 0.0
        """How late the last tick was [s] (0 when on time)."""

    def slack(self) -> float:
        """Time left before the next tick's deadline [s] (negative when it has passed)."""
        return self._next - self._clock()

    def sleep(self) -> float:
        """Wait for the next tick; returns how late it starts [s] (0 on time)."""
        now = self._clock()
        remaining = self._next - now
        if remaining > 0:
            if self.reserve and self._sleep_until is not None:
                if remaining > self.reserve:
                    self._sleep(remaining - self.reserve)  # lets the lock go
                self._sleep_until(self._next)  # keeps it
            else:
                self._sleep(remaining)
            self.lateness = max(0.0, self._clock() - self._next)  # a sleep that overran
            self._next += self.period  # on the grid: the next tick makes up a small overrun
        else:
            self.lateness = -remaining
            self._next = now + self.period  # start afresh: no burst of catch-up ticks
        if self.lateness > self.late_tolerance:
            self.late_ticks += 1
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
    ticks_over_20ms: int = 0
    """Periods over 20 ms since the start (two missed ticks and more on a robot)."""




class LoopTimer:
    """The live loop's tick periods and step times, kept for the last ``window`` ticks.

    ``stats()`` is read every tick for the snapshot: its percentiles are recomputed every
    ``every`` ticks, not each tick.
    """

    def __init__(self, window: int = 2000, every: int = 25) -> None:
        self._periods: deque[float] = deque(maxlen=window)
        self._steps_us: deque[float] = deque(maxlen=window)
        self._every = every
        self._last_start: float | None = None
        self._cached: LoopStats | None = None
        self.ticks = 0
        self.over_20ms = 0
        self.limiter: RateLimiter | None = None
        self.stalls = StallRecorder()
        """The long periods and what filled them (:mod:`app.server.stalls`)."""
        self.collector = LoopCollector()
        """The garbage collector, run by the loop (:mod:`app.server.collector`)."""
        self.scheduling = "not started"
        """The control thread's scheduling class, as :func:`raise_thread_priority` got it."""

    def start(self) -> None:
        """The loop starts: record its stalls, and collect garbage in its spare time only."""
        self.stalls.install()
        self.collector.start()

    def stop(self) -> None:
        self.collector.stop()
        self.stalls.uninstall()

    def spare_time(self, limiter: RateLimiter | None) -> None:
        """Called after a tick's work, before its sleep: the collector may use the time left."""
        self.collector.spare_time(limiter.slack() if limiter is not None else float("inf"))

    def tick_started(self, t: float, drain: float = 0.0) -> None:
        """A tick began at ``t`` (``time.perf_counter()``), after ``drain`` of commands [s]."""
        self.stalls.tick_started(t, drain)
        if self._last_start is not None:
            period = t - self._last_start
            self._periods.append(period)
            self.over_20ms += period > 0.020
        self._last_start = t

    def step_took(self, seconds: float) -> None:
        self._steps_us.append(seconds * 1e6)

    def tick_done(self, step: float, publish: float, wake_late: float) -> None:
        """The tick stepped for ``step``, published for ``publish``, woke ``wake_late`` late [s]."""
        self.step_took(step)
        self.stalls.tick_done(step, publish, wake_late)

    def prioritise(self, backend: Backend | None, nice: int | None, rt_priority: int) -> None:
        """Schedule the calling (control) thread for the backend it now drives
        (:func:`raise_thread_priority`); called at start and at every live switch."""
        self.scheduling = raise_thread_priority(nice, rt_priority, busy_waits=bool(backend and backend.busy_waits))
        log.info("control loop scheduling: %s", self.scheduling)

    @property
    def late_ticks(self) -> int:
        return self.limiter.late_ticks if self.limiter is not None else 0

    def stats(self) -> LoopStats:
        """The statistics for this tick's snapshot (percentiles up to ``every`` ticks old)."""
        if self._cached is not None and self.ticks % self._every:
            return replace(self._cached, ticks=self.ticks, late_ticks=self.late_ticks, ticks_over_20ms=self.over_20ms)
        self._cached = self.window()
        return self._cached

    def window(self, last_ticks: int | None = None) -> LoopStats:
        """Statistics over the last ``last_ticks`` ticks (all kept when None)."""
        periods = list(self._periods)  # a copy: the loop thread appends meanwhile
        steps = list(self._steps_us)
        if last_ticks is not None:
            periods, steps = periods[-last_ticks:], steps[-last_ticks:]
        p = np.asarray(periods) * 1000.0 if periods else np.zeros(1)
        s = np.asarray(steps) if steps else np.zeros(1)
        return LoopStats(
            ticks=self.ticks, late_ticks=self.late_ticks,
            period_p50_ms=round(float(np.percentile(p, 50)), 3),
            period_p99_ms=round(float(np.percentile(p, 99)), 3),
            period_max_ms=round(float(p.max()), 3),
            step_p50_us=round(float(np.percentile(s, 50)), 1),
            step_p99_us=round(float(np.percentile(s, 99)), 1),
            ticks_over_20ms=self.over_20ms,
        )


def lower_thread_priority(nice: int = SERVER_NICE) -> None:
    """Run the calling thread at the server's lower priority. A thread inherits the priority of
    the thread that starts it, so one started from the control thread (the trials' writer)
    would otherwise compete with the loop at the loop's own priority. Lowering is always allowed."""
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)


def raise_thread_priority(nice: int | None, rt_priority: int = 0, *, busy_waits: bool = False) -> str:
    """Give the calling (control) thread the CPU ahead of the rest of the machine where allowed
    (root, or CAP_SYS_NICE); returns what it got (``"fifo 10"``, ``"nice -10"``, ``"as it was"``).

    With ``rt_priority`` > 0 the thread runs in Linux's real-time class (``SCHED_FIFO``): the
    kernel wakes it the moment its timer fires and no ordinary thread or process takes its core
    while it runs, where a nice value only weighs its share (on a busy machine a woken thread
    can wait a whole scheduler slice, several ms). ``SCHED_RESET_ON_FORK`` keeps the class from
    passing to the threads and processes it starts. Not for a backend that ``busy_waits`` (the
    Dynamixel SDK spins on its packet timeouts): a real-time thread that spins holds its core
    against everything else, so that backend gets the nice value, and a live switch between
    backends changes the class with it. The kernel's real-time throttling (95 % of each
    second by default) bounds what a runaway loop could take.
    """
    tighten_timer_slack()
    tid = threading.get_native_id()
    got = "as it was"
    _leave_real_time(tid)
    if nice is not None:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            got = f"nice {nice}"
        except (AttributeError, OSError) as exc:
            log.info("control loop keeps its priority (could not set nice %d: %s)", nice, exc)
        # With autogroup scheduling a nice value counts only within the session: raise the
        # session too where this server leads its own (backends.priority). In the real-time
        # class too: the server's other threads hold the interpreter lock the loop waits for.
        set_session_priority(nice)
    if rt_priority > 0 and not busy_waits and hasattr(os, "SCHED_FIFO"):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(rt_priority))
            got = f"fifo {rt_priority}"
        except OSError as exc:
            log.info("control loop not real-time (could not set SCHED_FIFO %d: %s)", rt_priority, exc)
    return got


@contextlib.contextmanager
def loop_priority(*, busy_waits: bool = True) -> Iterator[str]:
    """The calling thread at the control loop's priority (:func:`raise_thread_priority`) for a
    command that runs a loop on the robot itself (``transfer``, ``identify``), and back to what
    it had after, so that the simulations which follow compete as ordinary work. Yields what it
    got. A session's group (autogroup scheduling) is raised only where the command leads its
    session (started with ``setsid``), as for the server."""
    tid = threading.get_native_id()
    try:
        nice_before: int | None = os.getpriority(os.PRIO_PROCESS, tid)
    except (AttributeError, OSError):
        nice_before = None
    group_before = autogroup_nice()
    got = raise_thread_priority(LOOP_NICE, LOOP_RT_PRIORITY, busy_waits=busy_waits)
    try:
        yield got
    finally:
        _leave_real_time(tid)
        if nice_before is not None:
            with contextlib.suppress(AttributeError, OSError):
                os.setpriority(os.PRIO_PROCESS, tid, nice_before)
        if group_before is not None:
            set_session_priority(group_before)


def _leave_real_time(tid: int) -> None:
    """The thread back in the ordinary scheduling class, if it was in the real-time one."""
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(tid) != os.SCHED_OTHER:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
