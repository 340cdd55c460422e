"""Scored trials on the live robot.

A trial records a window of telemetry, finds the push onset from the CP error
(as on a real robot, where the push is external and nobody tells the software
when it came), and scores recovery with the push-test metrics. Finished trials
are appended to ``trials.jsonl`` (one JSON object per line, flushed and
fsynced) with their trace beside it as CSV, so a crash loses at most the trial
being recorded (or the one being written, a few milliseconds after it ends).

The control thread only copies a finished trial's rows; scoring it and writing it and
its trace happen on a writer thread: formatting a 4 s trace as CSV took 40 ms, four
missed ticks, and scoring it up to 18 ms, when the control thread did them
(``pushlab bench server --soak``).
Finished traces live on disk, read back when asked for; only a book without a
data directory keeps them in memory, the last :data:`MEMORY_TRACES` of them.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.lab.metrics import feet_tolerance_m, score_recovery
from app.server.telemetry import TelemetryRing, to_csv, to_json
from app.server.timing import lower_thread_priority
from backends.base import GroundTruth, PushRequest
from controller.config import RobotConfig
from controller.errors import SafetyError

MEMORY_TRACES = 100
"""Traces a book without a data directory keeps (older trials keep their metrics only)."""

log = logging.getLogger("pushlab.trials")

ONSET_THRESHOLD_M = 0.01
"""A push starts when the estimated CP error rises this far above its resting value [m]."""


@dataclass
class Trial:
    id: int
    label: str
    seconds: float
    start_time: float
    start_tick: int
    gains_version: int
    gains: dict
    strategies: list[str]
    enabled: bool
    feet_displacement_start: float
    wall_time: float = field(default_factory=time.time)
    status: str = "recording"
    pushes: list[dict] = field(default_factory=list)
    onset_s: float | None = None
    metrics: dict | None = None
    columns: list[str] = field(default_factory=list)
    trace: np.ndarray | None = field(default=None, repr=False)
    """The recorded rows while in memory; None once they are only on disk (``trace_file``)."""
    trace_file: Path | None = None

    def summary(self) -> dict[str, Any]:
        out = {"id": self.id, "label": self.label, "status": self.status, "seconds": self.seconds,
               "start_time": self.start_time, "onset_s": self.onset_s, "gains_version": self.gains_version,
               "strategies": self.strategies, "controller": "on" if self.enabled else "off",
               "pushes": self.pushes, "wall_time": self.wall_time}
        if self.metrics is not None:
            out.update(self.metrics)
        return out

    def rows(self) -> np.ndarray:
        """The recorded trace, from memory or from its file (empty when neither has it)."""
        trace = self.trace
        if trace is None and self.trace_file is not None and self.trace_file.is_file():
            trace = np.loadtxt(self.trace_file, delimiter=",", skiprows=1, ndmin=2)
        return trace if trace is not None else np.zeros((0, len(self.columns)))

    def full(self) -> dict[str, Any]:
        return {**self.summary(), "gains": self.gains, "trace": to_json(tuple(self.columns), self.rows())}


@dataclass
class _Finished:
    """A trial whose time is up, with what scoring it needs (taken in the control thread)."""

    trial: Trial
    rows: np.ndarray
    index: dict[str, int]
    columns: list[str]
    config: RobotConfig
    polygon: np.ndarray
    steps: int
    feet_displacement: float


class TrialBook:
    """All trials of this server; the running one is updated by the runtime thread.

    Args:
        data_dir: Where trials are kept on disk (memory only when omitted). Trials
            already there are loaded, so the history survives a restart.
    """

    def __init__(self, data_dir: str | Path | None = None) -> None:
        self.dir = Path(data_dir) if data_dir is not None else None
        self._lock = threading.Lock()
        self._trials: dict[int, Trial] = {}
        self._running: Trial | None = None
        self._writes: queue.Queue[_Finished | None] = queue.Queue()
        self.finished = 0
        """Trials scored since the start (a dashboard watches it to show the newest)."""
        self._writer: threading.Thread | None = None
        if self.dir is not None:
            (self.dir / "trials").mkdir(parents=True, exist_ok=True)
            self._load(self.dir)
        self._next_id = max(self._trials, default=0) + 1

    # -- called from any thread -------------------------------------------------------------------

    def summaries(self) -> list[dict[str, Any]]:
        """Every trial's summary, oldest first."""
        with self._lock:
            return [t.summary() for t in sorted(self._trials.values(), key=lambda t: t.id)]

    def get(self, trial_id: int) -> Trial | None:
        with self._lock:
            return self._trials.get(trial_id)

    # -- called from the runtime thread -----------------------------------------------------------

    def start(self, *, label: str, seconds: float, start_time: float, start_tick: int, gains_version: int,
              gains: dict, strategies: list[str], enabled: bool, feet_displacement: float) -> Trial:
        with self._lock:
            if self._running is not None:
                raise SafetyError(f"trial {self._running.id} is still recording; wait for it to end")
            trial = Trial(id=self._next_id, label=label, seconds=seconds, start_time=start_time,
                          start_tick=start_tick, gains_version=gains_version, gains=gains, strategies=strategies,
                          enabled=enabled, feet_displacement_start=feet_displacement)
            self._next_id += 1
            self._trials[trial.id] = trial
            self._running = trial
            return trial

    def note_push(self, request: PushRequest, t: float) -> None:
        with self._lock:
            if self._running is not None:
                self._running.pushes.append({"time": t, "impulse_Ns": request.impulse_ns,
                                             "direction_deg": request.direction_deg, "duration_s": request.duration})

    def abort_running(self, why: str) -> None:
        with self._lock:
            if self._running is not None:
                self._running.status = f"aborted: {why}"
                self._running = None

    def update(self, telemetry: TelemetryRing, config: RobotConfig, *, polygon: Callable[[], np.ndarray],
               steps: int, truth: GroundTruth | None) -> dict | None:
        """One tick of the running trial (the runtime thread): its progress, or its result once
        its time is up. ``polygon`` gives the standing support polygon [m], ``steps`` the
        steps the controller has taken since its last reset."""
        trial = self._running
        if trial is None:
            return None
        ticks = telemetry.total - trial.start_tick
        needed = round(trial.seconds / config.control_period_s)
        if ticks < needed:
            return {"id": trial.id, "status": "recording", "elapsed": round(ticks * config.control_period_s, 2),
                    "seconds": trial.seconds}
        # The rows and the robot's state now; the scoring and the writing are the writer
        # thread's (a trial's end must not cost the control loop a tick).
        feet = (truth.feet_displacement - trial.feet_displacement_start) if truth is not None else 0.0
        work = _Finished(trial, telemetry.since(trial.start_tick), dict(telemetry.index), list(telemetry.columns),
                         config, polygon(), steps if trial.enabled and "step" in trial.strategies else 0, feet)
        trial.status = "scoring"
        with self._lock:
            self._running = None
        if self._writer is None:  # started with the first trial, again after a close()
            self._writer = threading.Thread(target=self._write_finished, name="pushlab-trials", daemon=True)
            self._writer.start()
        self._writes.put(work)
        return {"id": trial.id, "status": "scoring"}

    def _score(self, w: _Finished) -> None:
        trial, rows, c, config = w.trial, w.rows, w.index, w.config
        t = rows[:, c["t"]]
        cp_est = rows[:, [c["cp_est_x"], c["cp_est_y"]]]
        cp_true = rows[:, [c["cp_true_x"], c["cp_true_y"]]]
        cp_ref = rows[0, [c["cp_ref_x"], c["cp_ref_y"]]]
        # Onset from the estimate, as a robot without force sensors sees it.
        err = np.linalg.norm(cp_est - cp_ref, axis=1)
        rest = np.median(err[: max(3, int(0.2 / config.control_period_s))])
        over = np.flatnonzero(err > rest + ONSET_THRESHOLD_M)
        onset = float(t[over[0]]) if len(over) else None
        # Back up to where the error started rising (the push itself began a little earlier).
        if len(over):
            k = over[0]
            while k > 0 and err[k - 1] < err[k] and err[k - 1] > rest + 0.2 * ONSET_THRESHOLD_M:
                k -= 1
            onset = float(t[max(k - 1, 0)])
        cp = cp_true if np.all(np.isfinite(cp_true)) else cp_est
        cmp_true = rows[:, [c["cmp_true_x"], c["cmp_true_y"]]]
        cmp = cmp_true if np.isfinite(cmp_true).any() else rows[:, [c["cmp_est_x"], c["cmp_est_y"]]]
        # Steps since the controller's last reset: after one, the CP reference moves with the
        # feet and lives in the estimate's frame, which the step has shifted against the world's
        # (as in pushlab push-test).
        steps = w.steps
        score = score_recovery(
            t=t, cp=cp, cp_ref=rows[:, [c["cp_ref_x"], c["cp_ref_y"]]] if steps else cp_ref,
            tilt=rows[:, c["tilt"]], fallen=rows[:, c["fallen"]] > 0.5,
            onset_s=onset if onset is not None else float(t[0]), polygon=w.polygon,
            settle_radius_m=config.settle_radius_m, feet_displacement_m=max(w.feet_displacement, 0.0),
            feet_tolerance_m=feet_tolerance_m(config, trial.strategies if trial.enabled else (), steps),
            cop=rows[:, [c["cop_x"], c["cop_y"]]], cmp=cmp, cp_est=cp_est if steps else None,
        )
        trial.onset_s = onset
        trial.metrics = {**score.to_dict(), "push_detected": onset is not None}
        trial.columns = w.columns
        trial.trace = rows
        trial.status = "done"
        with self._lock:
            self.finished += 1
            if self.dir is None:
                for old in [t for t in self._trials.values() if t.trace is not None][:-MEMORY_TRACES]:
                    old.trace = None

    # -- disk ---------------------------------------------------------------------------------------

    def _write_finished(self) -> None:
        """The writer thread: each finished trial scored, written, then its trace out of memory."""
        lower_thread_priority()  # started from the control thread: not at its priority
        while True:
            work = self._writes.get()
            if work is None:
                self._writes.task_done()
                return
            try:
                self._score(work)
                if self.dir is not None:
                    self._persist(work.trial)
            except Exception:  # noqa: BLE001 - one bad trial must not stop the writer
                work.trial.status = "failed: see the server log"
                log.exception("trial %d not scored or not written", work.trial.id)
            finally:
                self._writes.task_done()

    def flush(self, timeout: float = 10.0) -> None:
        """Wait until every finished trial is on disk (at most ``timeout`` [s])."""
        deadline = time.monotonic() + timeout
        while self._writes.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.005)

    def close(self) -> None:
        """Write what is finished and stop the writer."""
        if self._writer is not None:
            self._writes.put(None)
            self._writer.join(timeout=10)
            self._writer = None

    def _persist(self, trial: Trial) -> None:
        assert self.dir is not None and trial.trace is not None
        trace = self.dir / "trials" / f"{trial.id}.csv"
        tmp = trace.with_suffix(".csv.tmp")
        tmp.write_text(to_csv(tuple(trial.columns), trial.trace))
        os.replace(tmp, trace)  # whole or absent
        record = {**trial.summary(), "gains": trial.gains, "trace_file": trace.name}
        with (self.dir / "trials.jsonl").open("a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        trial.trace_file = trace
        trial.trace = None

    def _load(self, folder: Path) -> None:
        path = folder / "trials.jsonl"
        if not path.is_file():
            return
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line from a crash: everything before it is intact
            metrics = {k: rec[k] for k in ("recovered", "fell_at_s", "max_cp_error_m", "settle_time_s",
                                           "max_tilt_rad", "cop_max_excursion_m", "cmp_max_excursion_m",
                                           "cp_max_outside_m", "cop_max_outside_m", "cmp_max_outside_m",
                                           "feet_displacement_m", "push_detected") if k in rec}
            trial = Trial(id=int(rec["id"]), label=rec.get("label", ""), seconds=rec.get("seconds", 0.0),
                          start_time=rec.get("start_time", 0.0), start_tick=0,
                          gains_version=rec.get("gains_version", 0), gains=rec.get("gains", {}),
                          strategies=rec.get("strategies", []), enabled=rec.get("controller") == "on",
                          feet_displacement_start=0.0, wall_time=rec.get("wall_time", 0.0), status=rec.get("status", "done"),
                          pushes=rec.get("pushes", []), onset_s=rec.get("onset_s"), metrics=metrics)
            trace = folder / "trials" / rec.get("trace_file", f"{trial.id}.csv")
            if trace.is_file():
                with trace.open() as f:
                    trial.columns = f.readline().strip().split(",")
                trial.trace_file = trace  # read when asked for, not at start-up
            self._trials[trial.id] = trial
