"""Why a tick of the live loop came late: each long period with what ran during it.

The loop reports the parts of every tick (the command drain, the control step, publishing the
snapshot, the sleep and how late it woke); the interpreter's garbage collector reports each
collection (:data:`gc.callbacks`, called in whichever thread triggered it, and holding the
interpreter lock, so every thread waits); the kernel reports the loop thread's page faults
and context switches (``getrusage(RUSAGE_THREAD)``); ``sys.modules`` tells whether a module was
imported meanwhile (an import runs its module's code and unmarshals its bytecode holding the
interpreter lock: a first request that imports a library can stall the loop). A period over ``threshold`` is kept with
the share of each, and a cause named from the largest.

Cost per tick: two ``perf_counter`` calls, one ``getrusage`` and a ``len(sys.modules)``
(about 2 µs together).
"""

from __future__ import annotations

import gc
import resource
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)


@dataclass(frozen=True)
class Stall:
    """One long period of the loop, and what filled it [ms]."""

    at_s: float
    """When the late tick started (``time.perf_counter()``) [s]."""
    period_ms: float
    step_ms: float
    """The previous tick's control step and backend exchange."""
    publish_ms: float
    """The previous tick's snapshot, telemetry row and trial update."""
    wake_late_ms: float
    """How late the loop woke from its sleep (the kernel, or another thread holding the lock)."""
    drain_ms: float
    """This tick's commands (gain changes, pushes, resets) before it started."""
    gc_ms: float
    """Garbage collections that overlapped the period, in any thread."""
    gc_generations: tuple[int, ...]
    minor_faults: int
    major_faults: int
    involuntary_switches: int
    """Times the kernel took the loop thread off its core during the period."""
    cause: str
    others: tuple[str, ...] = ()
    """Where each other Python thread was when the late tick started (its innermost frames):
    after a late wake-up with no collection and no preemption, the thread that held the
    interpreter lock has just let it go, so it is usually at or just past the call that held it."""
    modules_imported: int = 0
    """Modules imported (by any thread) during the period."""
    modules: tuple[str, ...] = ()
    """Their names (the last few: ``sys.modules`` keeps the order they were imported in)."""
    voluntary_switches: int = 0
    """Times the loop thread gave up its core to wait during the period: its sleeps (one or two
    a tick), and beyond those a wait for the interpreter lock or for I/O."""


def _other_threads(depth: int = 3) -> tuple[str, ...]:
    """Each other thread's name and its innermost ``depth`` frames, as ``file:line function``."""
    names = {t.ident: t.name for t in threading.enumerate()}
    me = threading.get_ident()
    out = []
    for ident, frame in sys._current_frames().items():  # noqa: SLF001 - the stdlib's way to sample threads
        if ident == me:
            continue
        where: list[str] = []
        f: Any = frame
        while f is not None and len(where) < depth:
            where.append(f"{Path(f.f_code.co_filename).name}:{f.f_lineno} {f.f_code.co_name}")
            f = f.f_back
        out.append(f"{names.get(ident, ident)}: " + " < ".join(where))
    return tuple(out)


class StallRecorder:
    """Keeps the last ``keep`` periods over ``threshold`` [s] with what ran during them.

    ``clock`` (``time.perf_counter``, the loop's clock) is injected for tests.
    """

    def __init__(self, threshold: float = 0.015, keep: int = 500,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.threshold = threshold
        self._clock = clock
        self.stalls: deque[Stall] = deque(maxlen=keep)
        self.causes: Counter[str] = Counter()
        self._gcs: deque[tuple[float, float, int]] = deque(maxlen=256)  # (start, end, generation)
        self._gc_start: dict[int, float] = {}
        self._last: tuple[float, float, float, float] | None = None  # prev start, step, publish, wake late
        self._usage: tuple[int, int, int, int] | None = None
        self._modules = len(sys.modules)
        self._started = 0.0
        self._installed = False

    # -- the garbage collector's side (any thread) ----------------------------------------------

    def install(self) -> None:
        if not self._installed:
            gc.callbacks.append(self._on_gc)
            self._installed = True

    def uninstall(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._on_gc)
            self._installed = False

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        ident = threading.get_ident()
        if phase == "start":
            self._gc_start[ident] = self._clock()
        else:
            start = self._gc_start.pop(ident, None)
            if start is not None:
                self._gcs.append((start, self._clock(), int(info.get("generation", -1))))

    # -- the loop's side ------------------------------------------------------------------------

    def _thread_usage(self) -> tuple[int, int, int, int]:
        if _RUSAGE_THREAD is None:
            return (0, 0, 0, 0)
        u = resource.getrusage(_RUSAGE_THREAD)
        return (u.ru_minflt, u.ru_majflt, u.ru_nivcsw, u.ru_nvcsw)

    def tick_started(self, start: float, drain: float) -> None:
        """A tick started at ``start``, after ``drain`` of commands [s]: if the period since the
        last one is long, keep it with what filled it."""
        usage = self._thread_usage()
        last, before, self._usage = self._last, self._usage, usage
        modules, modules_before, self._modules = len(sys.modules), self._modules, len(sys.modules)
        self._started = start
        if last is None or before is None:
            return
        period = start - last[0]
        if period <= self.threshold:
            return
        imported = modules - modules_before
        gcs = [(s, e, g) for s, e, g in self._gcs if e > last[0] and s < start]
        gc_s = sum(min(e, start) - max(s, last[0]) for s, e, _ in gcs)
        parts = {"the control step": last[1], "publishing": last[2], "a late wake-up": last[3],
                 "the commands": drain}
        cause = max(parts, key=lambda k: parts[k])
        if gc_s > 0.5 * parts[cause]:
            # A collection in another thread holds the interpreter lock that the loop waits
            # for, inside its step or its wake-up: the part it lands in is not the cause.
            cause = "garbage collection"
        elif imported > 0 and cause in ("a late wake-up", "the control step"):
            cause = "an import in another thread"  # it held the interpreter lock the loop waited for
        elif cause == "a late wake-up" and usage[2] > before[2]:
            cause = "the kernel (preempted)"
        others = (_other_threads() if cause in ("a late wake-up", "the control step", "publishing",
                                                "an import in another thread") else ())
        stall = Stall(at_s=round(start, 4), period_ms=round(period * 1e3, 2), step_ms=round(last[1] * 1e3, 2),
                      publish_ms=round(last[2] * 1e3, 2), wake_late_ms=round(last[3] * 1e3, 2),
                      drain_ms=round(drain * 1e3, 2), gc_ms=round(gc_s * 1e3, 2),
                      gc_generations=tuple(g for _, _, g in gcs), minor_faults=usage[0] - before[0],
                      major_faults=usage[1] - before[1], involuntary_switches=usage[2] - before[2], cause=cause, others=others,
                      modules_imported=imported, modules=tuple(list(sys.modules)[-min(imported, 5):]) if imported > 0 else (),
                      voluntary_switches=usage[3] - before[3])
        self.stalls.append(stall)
        self.causes[cause] += 1

    def tick_done(self, step: float, publish: float, wake_late: float) -> None:
        """The tick that started last stepped for ``step``, published for ``publish`` and woke
        ``wake_late`` after the next deadline [s]."""
        self._last = (self._started, step, publish, wake_late)

    def report(self) -> dict[str, Any]:
        """The stalls kept and a count of each cause since the start."""
        return {"threshold_ms": self.threshold * 1e3, "causes": dict(self.causes),
                "stalls": [asdict(s) for s in list(self.stalls)]}
