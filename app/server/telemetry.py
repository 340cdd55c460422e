"""Telemetry: a fixed-size ring buffer of per-tick rows, and its exports.

The runtime writes one row per control tick into a preallocated numpy array
(no allocation on the hot path); readers copy out the last ``n`` rows. Exports:
CSV, JSON (columns + rows) and MCAP (one JSON message per tick on
``/pushlab/telemetry``, readable by Foxglove).
"""

from __future__ import annotations

import io
import json
import math
import threading

import numpy as np

# Imported with the server, not at the first export: the import takes about 170 ms of the
# interpreter lock, and inside a request it stalled the control loop for a tick (the one tick
# over 20 ms of a 600 s soak: MainThread in importlib while the step waited).
from mcap.writer import Writer

from backends.base import GroundTruth
from controller.balance import ControlStep
from controller.config import RobotConfig
from controller.estimator import Estimate

BASE_COLUMNS = (
    "t", "com_x", "com_y", "com_z", "cp_est_x", "cp_est_y", "cp_true_x", "cp_true_y", "cp_ref_x", "cp_ref_y",
    "cop_x", "cop_y", "cmp_est_x", "cmp_est_y", "cmp_true_x", "cmp_true_y", "tilt", "fallen", "push_fx",
    "push_fy", "gains_version", "late",
)


def telemetry_columns(config: RobotConfig) -> tuple[str, ...]:
    """The columns of a telemetry row: :data:`BASE_COLUMNS`, then each joint group's output [rad]."""
    return BASE_COLUMNS + tuple(f"offset_{k}" for k in config.group_keys)


_NAN2 = (math.nan, math.nan)


def fill_row(row: np.ndarray, *, t: float, step: ControlStep, est: Estimate, truth: GroundTruth | None,
             fallen: bool, gains_version: int, lateness: float, group_keys: tuple[str, ...]) -> None:
    """Write one tick into ``row`` (a view of the ring), in :func:`telemetry_columns` order:
    the estimate's CP and CMP, the simulation's truth where there is one (NaN on hardware)."""
    row[:] = (
        t, *(truth.com if truth is not None else est.com), *est.cp,
        *(truth.cp if truth is not None else _NAN2), *step.cp_ref, *(truth.cop if truth is not None else _NAN2),
        *est.cmp, *(truth.cmp if truth is not None else _NAN2), truth.tilt if truth is not None else est.tilt,
        float(fallen), *(truth.push_force[:2] if truth is not None else (0.0, 0.0)),
        gains_version, lateness, *(step.group_output[k] for k in group_keys),
    )


class TelemetryRing:
    """The last ``capacity`` rows, written by one thread, read by any.

    Args:
        columns: Column names.
        capacity: Rows kept (60 s at 100 Hz is 6000).
    """

    def __init__(self, columns: tuple[str, ...], capacity: int) -> None:
        self.columns = columns
        self.index = {c: i for i, c in enumerate(columns)}
        self._buf = np.full((capacity, len(columns)), np.nan)
        self._capacity = capacity
        self._count = 0  # rows ever written
        self._lock = threading.Lock()

    @property
    def capacity(self) -> int:
        return self._capacity

    def row(self) -> np.ndarray:
        """The next row to fill in place; :meth:`commit` publishes it."""
        return self._buf[self._count % self._capacity]

    def commit(self) -> None:
        with self._lock:
            self._count += 1

    def clear(self) -> None:
        with self._lock:
            self._count = 0

    def __len__(self) -> int:
        return min(self._count, self._capacity)

    @property
    def total(self) -> int:
        """Rows ever written (a monotonically increasing tick counter)."""
        return self._count

    def last(self, n: int | None = None) -> np.ndarray:
        """A copy of the last ``n`` rows (all kept rows when omitted), oldest first."""
        with self._lock:
            count = self._count
            n = min(len(self) if n is None else n, len(self))
            if n <= 0:
                return np.zeros((0, len(self.columns)))
            end = count % self._capacity
            start = (count - n) % self._capacity
            if start < end:
                return self._buf[start:end].copy()
            return np.concatenate([self._buf[start:], self._buf[:end]])

    def since(self, total_index: int) -> np.ndarray:
        """Rows written after the ``total_index``-th (as far back as the ring holds)."""
        return self.last(self.total - total_index)


def csv_rows(rows: np.ndarray) -> str:
    """Rows (k, n) as CSV lines, six significant digits, each ending in a newline. One ``%`` of
    a whole row per line: a thread that formats holds the interpreter lock the control loop
    needs, and a value at a time took 2.3 times as long (121 against 52 ms for ten seconds of
    telemetry)."""
    rows = np.asarray(rows, dtype=float)
    if rows.size == 0:
        return ""
    line = ",".join(["%.6g"] * rows.shape[1]) + "\n"
    return "".join([line % tuple(r) for r in rows.tolist()])


def to_csv(columns: tuple[str, ...], rows: np.ndarray) -> str:
    return ",".join(columns) + "\n" + csv_rows(rows)


def _with_nulls(rows: np.ndarray) -> list:
    """Rows as lists of floats, NaN and inf as None (JSON's null)."""
    out = rows.astype(object)
    out[~np.isfinite(rows)] = None
    return out.tolist()


def to_json(columns: tuple[str, ...], rows: np.ndarray) -> dict:
    """Columns and rows, NaN/inf as null (JSON has no NaN). Vectorised: a poll of the last
    seconds must not hold the interpreter (and so the control loop) for milliseconds."""
    rows = np.asarray(rows, dtype=float)
    return {"columns": list(columns), "rows": _with_nulls(rows)}


def iter_json(columns: tuple[str, ...], rows: np.ndarray, rows_per_chunk: int = 10):
    """:func:`to_json`'s document as text chunks of a few rows each.

    ``json.dumps`` holds the interpreter lock for the whole document: 1.6 ms for one second of
    telemetry, 14 ms for ten, and the control thread waits that long. A few rows at a time
    lets the lock go between chunks (about 0.15 ms each)."""
    rows = np.asarray(rows, dtype=float)
    yield '{"columns":' + json.dumps(list(columns)) + ',"rows":['
    for start in range(0, len(rows), rows_per_chunk):
        chunk = rows[start:start + rows_per_chunk]
        text = json.dumps(_with_nulls(chunk), allow_nan=False)[1:-1]
        yield ("," if start else "") + text
    yield "]}"


MCAP_TOPIC = "/pushlab/telemetry"


def to_mcap(columns: tuple[str, ...], rows: np.ndarray, *, robot: str) -> bytes:
    """An MCAP file with one JSON message per row (JSON-schema channel)."""
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start(profile="", library="pushlab")
    schema = {"type": "object", "title": "pushlab.Telemetry",
              "properties": {c: {"type": ["number", "null"]} for c in columns}}
    schema_id = writer.register_schema(name="pushlab.Telemetry", encoding="jsonschema",
                                       data=json.dumps(schema).encode())
    channel_id = writer.register_channel(topic=MCAP_TOPIC, message_encoding="json", schema_id=schema_id,
                                         metadata={"robot": robot})
    t_col = columns.index("t")
    for seq, r in enumerate(rows):
        t_ns = int(max(r[t_col], 0.0) * 1e9)
        msg = {c: (float(v) if np.isfinite(v) else None) for c, v in zip(columns, r, strict=True)}
        writer.add_message(channel_id=channel_id, log_time=t_ns, publish_time=t_ns, sequence=seq,
                           data=json.dumps(msg).encode())
    writer.finish()
    return buf.getvalue()
