"""Putting the server together: backends by name, the runtime with its event log, and the
process set-up that keeps the control loop first on a busy computer."""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from app.server.events import JsonLines
from app.server.plants import Plants
from app.server.runtime import Runtime
from app.server.timing import SERVER_NICE
from app.server.trials import TrialBook
from backends.base import Backend
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from backends.mujoco_backend import MuJoCoBackend, Realism
from controller.config import RobotConfig
from controller.errors import UsageError
from controller.gains import Gains

log = logging.getLogger("pushlab.serve")

BACKENDS = ("mujoco", "dynamixel")

BackendMaker = Callable[[str, str | None], Callable[[], Backend]]
"""``make_backend(name, device)``: a factory for the named backend, as ``POST /api/backend`` needs."""


def backend_factory(config: RobotConfig, name: str, *, device: str | None = None, realism: bool = False,
                    read_only: bool = False, latency_timer_ms: float | None = None,
                    plants: Plants | None = None) -> Callable[[], Backend]:
    """A zero-argument callable that builds the named backend (called in the runtime thread);
    the simulation runs on the plant ``plants`` has chosen, if any."""
    if name == "mujoco":
        if plants is not None:
            return plants.factory()
        return lambda: MuJoCoBackend(config, realism=Realism.typical() if realism else Realism())
    if name == "dynamixel":
        dx = dynamixel_config(config, port=device)  # check the [dynamixel] table now, not in the loop
        if latency_timer_ms is not None:
            dx = replace(dx, latency_timer_ms=latency_timer_ms)
        return lambda: DynamixelBackend(config, dx, read_only=read_only)
    raise UsageError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")


def build_runtime(config: RobotConfig, *, backend: str, realism: bool, gains: Gains | None, data_dir: Path,
                  device: str | None = None, read_only: bool = False, latency_timer_ms: float | None = None,
                  loop_nice: int | None = None, loop_rt_priority: int = 0, lock_reserve_ms: float = 0.0,
                  plants: Plants | None = None) -> Runtime:
    """A runtime (not yet started) on the named backend, its trials and events kept in ``data_dir``."""
    factory = backend_factory(config, backend, device=device, realism=realism, read_only=read_only,
                              latency_timer_ms=latency_timer_ms, plants=plants)
    runtime = Runtime(config, factory, gains=gains, trials=TrialBook(data_dir / "trials" / config.name),
                      backend_name=backend, loop_nice=loop_nice, loop_rt_priority=loop_rt_priority,
                      lock_reserve_s=lock_reserve_ms / 1000.0)
    runtime.set_event_sink(JsonLines(data_dir / "events" / f"{config.name}.jsonl"))
    return runtime


def yield_to_the_control_loop() -> None:
    """Lower this (main) thread's CPU priority once the control thread has started: uvicorn,
    viser and the experiment pool are started from here and inherit it, so on a busy machine
    the control loop gets the CPU first. Linux sets nice per thread; elsewhere a no-op."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), SERVER_NICE)
    except (AttributeError, OSError) as exc:  # not Linux, or not allowed: run as is
        log.info("could not lower the server's priority: %s", exc)


def freeze_start_up_objects(collect: bool = True) -> None:
    """Move everything built at start-up (modules, the model, FastAPI's and numba's objects) out
    of the garbage collector's reach. A full collection otherwise walks all of it, with the
    interpreter lock held, and the control thread waits: 20-80 ms on this server, a stall of
    several ticks. What is allocated later is still collected as usual.

    The collection itself is such a walk: with ``collect`` it runs before the control loop
    starts. Once the loop runs, call it with ``collect=False`` for what was built since (the web
    app, the dashboard): frozen as it is, a start-up's worth of garbage kept for good rather
    than a 90 ms stall (``pushlab bench server --soak``, 2026-12-18)."""
    if collect:
        gc.collect()
    gc.freeze()


MALLOC_ARENAS = 2
"""How many malloc arenas the server's threads share (glibc's default: 8 per core)."""


def limit_malloc_arenas(arenas: int = MALLOC_ARENAS) -> bool:
    """Have glibc's malloc share ``arenas`` arenas between all threads; call it before threads
    start. By default each thread that allocates under contention gets an arena of its own and
    the memory freed in one is not given back while any of it is in use: a long-running server
    with a dozen threads (uvicorn, viser, the writers, the experiment pool) grows its resident
    memory that way though its Python heap stays flat (``python -m research.memory_growth``).
    ``MALLOC_ARENA_MAX`` in the environment wins. Returns whether the limit was set."""
    if os.environ.get("MALLOC_ARENA_MAX"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_ARENA_MAX, arenas))
    except (OSError, AttributeError):  # not glibc: its allocator, its rules
        return False


M_ARENA_MAX = -8
"""glibc's mallopt parameter number for the arena limit (malloc.h)."""
