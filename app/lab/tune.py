"""Automatic gain tuning with Optuna (``pushlab tune``).

Each trial samples every group's kp and kd within the configuration's bounds and
scores a robust recovery over a set of pushes (directions x impulses) with the
MuJoCo backend's realism on (encoder quantisation, IMU noise and bias, a tick
of latency, deadband), so the gains do not overfit a perfect simulation.

The study lives in a storage: a SQLite file by default; any SQLAlchemy URL (a
PostgreSQL server, say) lets workers on many machines share one study, which is
how tuning scales past one machine. ``--workers K`` starts K processes here; each
stops when the study holds the requested number of finished trials.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from controller.config import RobotConfig
from controller.errors import PushlabError
from controller.gains import Gains

DEFAULT_PUSHES = ((0.0, 0.9), (0.0, 1.3), (180.0, 0.9), (180.0, 1.2), (90.0, 1.2), (270.0, 1.2))
HELD_OUT_PUSHES = ((0.0, 1.1), (180.0, 1.0), (45.0, 1.1), (135.0, 1.0), (90.0, 1.4), (315.0, 1.1))


def _optuna() -> ModuleType:
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise PushlabError("pushlab tune needs optuna (pip install optuna)") from exc
    return optuna


def score(config: RobotConfig, gains: Gains, pushes: tuple[tuple[float, float], ...], *, seed: int = 0,
          seconds: float = 3.0, duration: float = 0.1) -> float:
    """Robust recovery score in [0, 1]: per push, 1 for a recovery, less for a slow settle
    (0.6 + 0.4 * (1 - settle / 3 s)), 0 for a fall; averaged over the pushes."""
    total = 0.0
    for k, (direction, impulse) in enumerate(pushes):
        r = run_push_test(config, PushTestSpec(
            push=PushRequest(impulse=impulse, duration=duration, direction_deg=direction), gains=gains,
            realism=Realism.typical(seed=seed + k), seconds=seconds))
        if r.recovered:
            settle = r.settle_time_s or 0.0
            total += 0.6 + 0.4 * max(0.0, 1.0 - settle / 3.0)
    return total / len(pushes)


@dataclass(frozen=True)
class TuneJob:
    config: RobotConfig
    storage: str
    study: str
    trials: int
    pushes: tuple[tuple[float, float], ...]
    seed: int
    seconds: float


def search_space(config: RobotConfig) -> dict[str, tuple[float, float]]:
    """Per gain, [0, hi]: up to 2.5x the default (at least a tenth of the bound), within the bound.
    Random gains over the whole bounds almost all fall; this keeps the search near sense."""
    space = {}
    for g in config.groups:
        space[f"{g.key}.kp"] = (0.0, min(g.kp_max, max(2.5 * g.kp_default, 0.1 * g.kp_max)))
        space[f"{g.key}.kd"] = (0.0, min(g.kd_max, max(2.5 * g.kd_default, 0.1 * g.kd_max)))
    return space


def _sample(trial: Any, config: RobotConfig) -> Gains:
    space = search_space(config)
    values = {g.key: {"kp": trial.suggest_float(f"{g.key}.kp", *space[f"{g.key}.kp"]),
                      "kd": trial.suggest_float(f"{g.key}.kd", *space[f"{g.key}.kd"])} for g in config.groups}
    return Gains(config, values)


def worker(job: TuneJob) -> int:
    """Run trials of a shared study until it holds ``job.trials`` finished ones."""
    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=job.study, storage=job.storage, direction="maximize",
                                load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=job.seed + os.getpid()))

    def objective(trial: Any) -> float:
        trial.set_user_attr("worker_pid", os.getpid())
        return score(job.config, _sample(trial, job.config), job.pushes, seed=job.seed, seconds=job.seconds)

    done = optuna.study.MaxTrialsCallback(job.trials, states=(optuna.trial.TrialState.COMPLETE,))
    if len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) < job.trials:
        study.optimize(objective, n_trials=job.trials, callbacks=[done])
    return os.getpid()


def tune(config: RobotConfig, *, storage: str, study: str, trials: int, workers: int = 1,
         pushes: tuple[tuple[float, float], ...] = DEFAULT_PUSHES, seed: int = 0, seconds: float = 3.0,
         progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the study with ``workers`` processes; return the best trial and its gains.
    ``progress(done, trials)`` is called as trials finish (polled from the study)."""
    optuna = _optuna()
    s = optuna.create_study(study_name=study, storage=storage, direction="maximize", load_if_exists=True)
    job = TuneJob(config, storage, study, trials, pushes, seed, seconds)
    if not s.trials:  # start from the configuration's defaults: the tuner only has to beat them
        s.enqueue_trial({f"{g.key}.{f}": getattr(g, f"{f}_default") for g in config.groups for f in ("kp", "kd")})
        # Scored here, before any worker starts: with SQLite two workers can pop the same
        # waiting trial (no row locks) and the second one's result is refused.
        worker(dataclasses.replace(job, trials=1))
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers) as pool:
        running = pool.map_async(worker, [job] * workers)
        while not running.ready():
            if progress is not None:
                progress(min(trials, len(s.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))), trials)
            running.wait(1.0)
        running.get()  # a worker's error, raised here
    s = optuna.load_study(study_name=study, storage=storage)
    if progress is not None:
        progress(min(trials, len(s.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))), trials)
    best = s.best_trial
    gains = Gains(config, {g.key: {"kp": best.params[f"{g.key}.kp"], "kd": best.params[f"{g.key}.kd"]}
                           for g in config.groups})
    complete = s.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    return {"study": study, "storage": storage, "trials": len(complete), "best_value": best.value,
            "best_trial": best.number, "workers": sorted({t.user_attrs.get("worker_pid") for t in complete}),
            "gains": gains.to_dict()}
