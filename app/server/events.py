"""What happened to the robot, as events: falls, faults, halts, e-stops, backend switches."""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

log = logging.getLogger("pushlab.runtime")

WARNINGS = ("fall", "sensor_fault", "halt", "sim_reset", "estop")
"""The kinds logged as warnings; the rest are information."""


class EventLog:
    """The last ``size`` events in memory (``GET /api/events``), each also logged and handed
    to a sink (a file) when one is set. Appended by the runtime thread; read by any."""

    def __init__(self, size: int = 500) -> None:
        self._events: deque[dict] = deque(maxlen=size)
        self.sink: Callable[[dict], None] | None = None

    def add(self, kind: str, message: str, *, time_s: float) -> dict:
        """Record an event at simulation (or robot) time ``time_s`` [s]."""
        event = {"time": time_s, "wall_time": time.time(), "kind": kind, "message": message}
        self._events.append(event)
        (log.warning if kind in WARNINGS else log.info)("%s: %s", kind, message)
        if self.sink is not None:
            try:
                self.sink(event)
            except Exception:  # noqa: BLE001 - a full disk must not stop the loop
                log.exception("event sink failed")
        return event

    def __iter__(self) -> Iterator[dict]:
        return iter(list(self._events))  # a copy: the loop thread appends meanwhile

    def __len__(self) -> int:
        return len(self._events)


class JsonLines:
    """Append one JSON object per line, flushed at once: readable after any crash."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("a", buffering=1)

    def __call__(self, record: dict) -> None:
        self._file.write(json.dumps(record) + "\n")
