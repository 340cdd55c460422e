"""What the current gains can take, and how a tuning study is going.

* ``POST /api/recovery-map``: a grid of headless push tests (impulse x direction) with
  the live gains, each in its own simulation, in the experiment worker process: the
  live robot is untouched. Recovered or not per cell, with the push-test metrics.
* ``GET /api/tuning``: the Optuna studies in the tuner's storage (``pushlab tune``
  writes there; by default ``<data dir>/tune.db``): trials done, the best score so
  far after each trial, the best gains, and the preset they were saved as.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import sqlite3
from pathlib import Path

# Imported with the server: optuna's import takes about 0.4 s of the interpreter lock, which
# inside the dashboard's first tuning poll stalled the control loop (an import in a request
# was the one tick over 20 ms of a 600 s soak).
import optuna
from fastapi import APIRouter, HTTPException, Request, status
from pydantic import Field, model_validator

from app.lab.pushtest import recovery_map_plain
from app.server.api.deps import RuntimeDep, TokenDep
from app.server.api.experiments import experiment_pool
from app.server.api.models import Strict

router = APIRouter(tags=["analysis"])

MAX_CELLS = 120
MAX_SIMULATED_S = 360.0


class RecoveryMapIn(Strict):
    directions_deg: list[float] = Field(default_factory=lambda: [0.0, 90.0, 180.0, 270.0], min_length=1,
                                        max_length=24)
    impulses_Ns: list[float] = Field(default_factory=lambda: [0.4, 0.8, 1.2, 1.6, 2.0, 2.4], min_length=1,
                                     max_length=40)
    duration_s: float = Field(0.1, ge=0.001, le=2.0, allow_inf_nan=False)
    seconds: float = Field(3.0, ge=1.0, le=10.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _sane(self) -> RecoveryMapIn:
        if any(not math.isfinite(d) or abs(d) > 360 for d in self.directions_deg):
            raise ValueError("directions_deg: finite angles within +-360")
        if any(not math.isfinite(j) or j < 0 or j > 100 for j in self.impulses_Ns):
            raise ValueError("impulses_Ns: finite impulses in [0, 100] N*s")
        cells = len(self.directions_deg) * len(self.impulses_Ns)
        if cells > MAX_CELLS:
            raise ValueError(f"impulses_Ns x directions_deg: at most {MAX_CELLS} cells")
        if cells * self.seconds > MAX_SIMULATED_S:
            raise ValueError(f"impulses_Ns x directions_deg x seconds: at most {MAX_SIMULATED_S:g} simulated "
                             "seconds per map (about 15 s of work)")
        return self


@router.post("/api/recovery-map", dependencies=[TokenDep])
async def recovery_map(request: Request, runtime: RuntimeDep, body: RecoveryMapIn) -> dict:
    """Which pushes the live gains and strategies recover (a grid of headless push tests, on the
    simulation the live one runs: nominal or identified)."""
    while True:  # a gains change between the two reads would mislabel the map: read until stable
        version = runtime.gains_version
        gains = runtime.gains
        if runtime.gains_version == version:
            break
    enabled = bool(runtime.controller.enabled)
    strategies = sorted(runtime.controller.strategies) if enabled else []
    loop = asyncio.get_running_loop()
    plant = request.app.state.plants.active()
    cells = await loop.run_in_executor(
        experiment_pool(request), recovery_map_plain, runtime.config, gains.to_dict(), strategies,
        enabled, list(body.directions_deg), list(body.impulses_Ns), body.duration_s, body.seconds, plant)
    return {"robot": runtime.config.name, "simulation": "nominal" if plant is None else "identified",
            "gains_version": version, "controller": enabled,
            "strategies": strategies, "directions_deg": body.directions_deg, "impulses_Ns": body.impulses_Ns,
            "duration_s": body.duration_s, "cells": cells}


def _storage(request: Request) -> tuple[str, Path | None]:
    settings = request.app.state.settings
    url = getattr(settings, "tune_storage", None)
    if url:
        return url, None
    path = Path(settings.data_dir) / "tune.db"
    return f"sqlite:///{path}", path


def _sqlite_ready(path: Path) -> bool:
    """Whether the tuner has finished creating its SQLite storage, read without writing: given a
    file without its tables, optuna creates them, and the server doing that while ``pushlab
    tune`` does made one of the two fail (``UNIQUE constraint failed: alembic_version``)."""
    if not path.exists():
        return False
    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=2.0)) as db:
            return db.execute("SELECT count(*) FROM alembic_version").fetchone()[0] > 0
    except sqlite3.Error:  # no such table yet, or locked while it is being made
        return False


@router.get("/api/tuning")
def tuning(request: Request, study: str | None = None) -> dict:
    """Progress of the tuner's studies: trials, best-so-far after each, the best gains. The
    server only reads the storage: one still being created reads as no studies yet."""
    url, path = _storage(request)
    if path is not None and not _sqlite_ready(path):
        return {"storage": url, "studies": []}
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        summaries = optuna.get_all_study_summaries(storage=url)
    except Exception as exc:  # a storage that cannot be read is the user's to fix: say which
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"cannot read tuning storage {url}: {exc}") from None
    names = [s.study_name for s in summaries]
    if study is not None and study not in names:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no study {study!r} in {url}; studies: {names}")
    out = []
    for name in [study] if study is not None else names:
        s = optuna.load_study(study_name=name, storage=url)
        complete = [t for t in s.trials if t.state == optuna.trial.TrialState.COMPLETE]
        best_so_far, best = [], -math.inf
        for t in complete:
            best = max(best, float(t.value or 0.0))
            best_so_far.append(round(best, 4))
        entry = {"study": name, "trials": len(s.trials), "complete": len(complete),
                 "running": sum(t.state == optuna.trial.TrialState.RUNNING for t in s.trials),
                 "best_so_far": best_so_far,
                 "values": [round(float(t.value or 0.0), 4) for t in complete]}
        if complete:
            bt = s.best_trial
            entry.update(best_value=round(float(bt.value or 0.0), 4), best_trial=bt.number, best_params=bt.params,
                         preset=f"tuned-{name}")
        out.append(entry)
    return {"storage": url, "studies": out}
