"""What holding or handing over Python's interpreter lock costs the control thread.

    python -m research.interpreter_lock

1. ``mj_step`` per call with one other busy Python thread: through the ``mujoco`` bindings
   (which release the lock around every call, so each call waits to get it back) and through
   :mod:`controller.mjcalls` (``ctypes.PyDLL``, which keeps it). Alone, for comparison.
2. How long one ``json.dumps`` of the telemetry export holds the lock (1 s and 10 s of it),
   against the longest chunk of the streamed export (:func:`app.server.telemetry.iter_json`).
"""

from __future__ import annotations

import json
import sys
import threading
import time

import mujoco
import numpy as np

from app.server.telemetry import iter_json, to_json
from backends.mujoco_backend import MuJoCoBackend
from controller.mjcalls import MjCalls
from robots import resolve_robot


def per_call_us(fn, n: int = 2000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    sys.setswitchinterval(0.0002)  # as pushlab serve sets it
    backend = MuJoCoBackend(resolve_robot("surena_mini"))
    m, d = backend.model, backend.data
    locked = MjCalls(m, d)
    print(f"mj_step alone: bindings {per_call_us(lambda: mujoco.mj_step(m, d)):.1f} us, "
          f"kept lock {per_call_us(locked.step):.1f} us")
    stop = threading.Event()

    def spin() -> None:  # a thread that always wants the lock
        while not stop.is_set():
            pass

    busy = threading.Thread(target=spin, daemon=True)
    busy.start()
    print(f"mj_step with a busy thread: bindings {per_call_us(lambda: mujoco.mj_step(m, d), 500):.1f} us, "
          f"kept lock {per_call_us(locked.step, 500):.1f} us")
    stop.set()
    busy.join()
    cols = tuple(f"c{i}" for i in range(27))
    for seconds in (1, 10):
        rows = np.random.default_rng(0).normal(size=(100 * seconds, len(cols)))
        doc = to_json(cols, rows)
        t0 = time.perf_counter()
        json.dumps(doc)
        whole = time.perf_counter() - t0
        longest, t0 = 0.0, time.perf_counter()
        for _chunk in iter_json(cols, rows):
            now = time.perf_counter()
            longest, t0 = max(longest, now - t0), now
        print(f"{seconds:2d} s of telemetry: one json.dumps holds the lock {1000 * whole:.1f} ms; "
              f"the streamed export's longest chunk {1000 * longest:.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
