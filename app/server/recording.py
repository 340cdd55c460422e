"""Telemetry written to disk as it happens, readable after any crash.

A writer thread (never the control loop) copies new rows from the telemetry
ring every 100 ms and appends them to a CSV file, flushing after each batch. A
process killed with SIGKILL leaves at most a torn last line, which
:func:`read_recording` drops: everything before it is intact.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, TextIO

import numpy as np

from app.server.telemetry import TelemetryRing, csv_rows

log = logging.getLogger("pushlab.recording")

MAX_BYTES = 50 * 1024 * 1024


class Recorder:
    """Appends a telemetry ring to ``<dir>/<prefix>-<start time>.csv`` (a new file past 50 MB)."""

    def __init__(self, ring: TelemetryRing, directory: str | Path, prefix: str, period_s: float = 0.1) -> None:
        self.ring = ring
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.period_s = period_s
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: TextIO | None = None
        self.path: Path | None = None
        self._written = ring.total

    def start(self) -> None:
        self._running.set()
        self._thread = threading.Thread(target=self._loop, name="pushlab-recorder", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._flush()
        if self._file is not None:
            self._file.close()
            self._file = None

    def _open(self) -> TextIO:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.path = self.dir / f"{self.prefix}-{stamp}.csv"
        n = 1
        while self.path.exists():
            self.path = self.dir / f"{self.prefix}-{stamp}-{n}.csv"
            n += 1
        f = self.path.open("w")
        f.write(",".join(self.ring.columns) + "\n")
        f.flush()
        return f

    def _loop(self) -> None:
        while self._running.is_set():
            time.sleep(self.period_s)
            try:
                self._flush()
            except OSError:
                log.exception("recording failed (disk full?); telemetry stays in memory")

    def _flush(self) -> None:
        total = self.ring.total
        if total < self._written:  # the ring was cleared (reset): go on from its start
            self._written = 0
        rows = self.ring.since(self._written)
        self._written = total
        if len(rows) == 0:
            return
        if self._file is None or self._file.tell() > MAX_BYTES:
            if self._file is not None:
                self._file.close()
            self._file = self._open()
        self._file.write(csv_rows(rows))
        self._file.flush()
        os.fsync(self._file.fileno())


def complete_length(f: BinaryIO, chunk: int = 65536) -> int:
    """The length [bytes] of an open recording up to its last complete row (its last newline)
    as it is now: a row being appended is left out."""
    f.seek(0, os.SEEK_END)
    end = f.tell()
    pos = end
    while pos > 0:
        start = max(0, pos - chunk)
        f.seek(start)
        block = f.read(pos - start)
        nl = block.rfind(b"\n")
        if nl >= 0:
            return start + nl + 1
        pos = start
    return 0


def read_bytes(f: BinaryIO, length: int, chunk: int = 65536) -> Iterator[bytes]:
    """The first ``length`` bytes of ``f`` in chunks, then closes it."""
    try:
        f.seek(0)
        left = length
        while left > 0:
            block = f.read(min(chunk, left))
            if not block:
                break
            left -= len(block)
            yield block
    finally:
        f.close()


def read_recording(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Columns and rows of a recording, up to its last complete line."""
    text = Path(path).read_text()
    lines = text.split("\n")
    columns = lines[0].split(",")
    rows = []
    complete = lines[1:-1] if not text.endswith("\n") else lines[1:]
    for line in complete:
        if not line:
            continue
        values = line.split(",")
        if len(values) != len(columns):
            break
        try:
            rows.append([float(v) for v in values])
        except ValueError:
            break
    return columns, np.array(rows).reshape(-1, len(columns))
