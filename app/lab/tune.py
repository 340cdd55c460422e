"""Automatic gain tuning with Optuna (``pushlab tune``), sized by the robot's own limits.

Each trial samples every group's kp and kd in bounds scaled from the model's first gains
(:mod:`app.lab.firstgains`) and the configured defaults, and scores them by the share of each
direction's capture limit they recover: per direction (both planes and the diagonals), pushes
climb a ladder of fractions of the ankle+hip+arm limit of ``pushlab limits`` (0.1 s pushes)
until one is lost, and the score is the mean of the largest fraction recovered. The MuJoCo
backend's realism is on (encoder quantisation, IMU noise and bias, a tick of latency,
deadband), so the gains do not overfit a perfect simulation. A held-out plan (other
directions, rungs between the training ones) scores the result.

The study lives in a storage: a SQLite file by default; any SQLAlchemy URL (a
PostgreSQL server, say) lets workers on many machines share one study, which is
how tuning scales past one machine. ``--workers K`` starts K processes here; each
stops when the study holds the requested number of finished trials.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from app.lab.firstgains import first_gains
from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from backends.plant import Plant
from controller.config import RobotConfig
from controller.errors import PushlabError
from controller.gains import Gains
from controller.limits import capture_limits


@dataclass(frozen=True)
class LadderPlan:
    """Directions [deg] and rungs (fractions of each direction's ankle+hip+arm limit)."""

    directions: tuple[float, ...]
    fractions: tuple[float, ...]


TRAINING = LadderPlan(directions=(0.0, 45.0, 90.0, 180.0, 270.0, 135.0),
                      fractions=tuple(round(0.05 * k, 2) for k in range(1, 21)))
HELD_OUT = LadderPlan(directions=(315.0, 225.0, 0.0, 90.0, 180.0, 270.0),
                      fractions=tuple(round(0.025 + 0.05 * k, 3) for k in range(1, 20)))
STARTS = ((1.0, 1.0), (0.5, 0.5), (1.5, 1.5), (1.0, 0.0), (0.5, 0.0))
"""The first trials: the configured defaults at these (kp, kd) scales, within the search space."""


def _optuna() -> ModuleType:
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise PushlabError("pushlab tune needs optuna (pip install optuna)") from exc
    return optuna


def score(config: RobotConfig, gains: Gains, pushes: tuple[tuple[float, float], ...], *, seed: int = 0,
          seconds: float = 3.0, duration: float = 0.1, plant: Plant | None = None) -> float:
    """Robust recovery score in [0, 1]: per push, 1 for a recovery, less for a slow settle
    (0.6 + 0.4 * (1 - settle / 3 s)), 0 for a fall; averaged over the pushes."""
    total = 0.0
    for k, (direction, impulse) in enumerate(pushes):
        r = run_push_test(config, PushTestSpec(
            push=PushRequest(impulse=impulse, duration=duration, direction_deg=direction), gains=gains,
            realism=Realism.typical(seed=seed + k), seconds=seconds, plant=plant))
        if r.recovered:
            settle = r.settle_time_s or 0.0
            total += 0.6 + 0.4 * max(0.0, 1.0 - settle / 3.0)
    return total / len(pushes)


def limit_impulses(config: RobotConfig, directions: tuple[float, ...], duration: float = 0.1) -> dict[float, float]:
    """Per direction, the ankle+hip+arm capture limit [N*s] of ``duration`` pushes."""
    lim = capture_limits(config, directions_deg=directions, duration_s=duration)
    return {d.direction_deg: d.ankle_hip_arm_Ns for d in lim.directions}


def ladder_score(config: RobotConfig, gains: Gains, plan: LadderPlan, *, seed: int = 0, seconds: float = 3.0,
                 duration: float = 0.1, limits: dict[float, float] | None = None,
                 plant: Plant | None = None) -> float:
    """The mean over ``plan``'s directions of the largest rung (fraction of that direction's
    limit) recovered, climbing until one is lost; realism on, a seed per push."""
    limits = limits or limit_impulses(config, plan.directions, duration)
    total, k = 0.0, 0
    for direction in plan.directions:
        best = 0.0
        for fraction in plan.fractions:
            r = run_push_test(config, PushTestSpec(
                push=PushRequest(impulse=fraction * limits[direction], duration=duration, direction_deg=direction),
                gains=gains, realism=Realism.typical(seed=seed + k), seconds=seconds, plant=plant))
            k += 1
            if not r.recovered:
                break
            best = fraction
        total += best
    return total / len(plan.directions)


@dataclass(frozen=True)
class TuneJob:
    config: RobotConfig
    storage: str
    study: str
    trials: int
    pushes: tuple[tuple[float, float], ...] | None
    """Fixed (direction, impulse) pushes scored by :func:`score`; None: the limit ladder."""
    seed: int
    seconds: float
    plan: LadderPlan = TRAINING
    plant: Plant | None = None
    """The robot as identified: every push test of the study runs on it."""


SPACE_FACTOR = 3.0
"""The search reaches this many times the larger of a group's model gain and its default."""


def search_space(config: RobotConfig) -> dict[str, tuple[float, float]]:
    """Per gain, [0, hi]: up to SPACE_FACTOR times the larger of the model's first gain and the
    configured default (at least a tenth of the bound), within the bound. Random gains over the
    whole bounds almost all fall; scaled so, the search suits a 3 kg robot and a 33 kg one."""
    model = first_gains(config)
    space = {}
    for g in config.groups:
        m = model[g.key]
        space[f"{g.key}.kp"] = (0.0, min(g.kp_max, max(SPACE_FACTOR * max(m.kp, g.kp_default), 0.1 * g.kp_max)))
        space[f"{g.key}.kd"] = (0.0, min(g.kd_max, max(SPACE_FACTOR * max(m.kd, g.kd_default), 0.1 * g.kd_max)))
    return space


def _sample(trial: Any, config: RobotConfig) -> Gains:
    space = search_space(config)
    values = {g.key: {"kp": trial.suggest_float(f"{g.key}.kp", *space[f"{g.key}.kp"]),
                      "kd": trial.suggest_float(f"{g.key}.kd", *space[f"{g.key}.kd"])} for g in config.groups}
    return Gains(config, values)


STUDY_ATTEMPTS = 6


def open_study(storage: str, study: str, seed: int | None = None) -> Any:
    """Create or load the study. Machines that start at once race to create the storage's
    tables (PostgreSQL refuses the second ``CREATE TYPE``, SQLite the second schema version
    row): the loser waits and tries again."""
    optuna = _optuna()
    sampler = optuna.samplers.TPESampler(seed=seed) if seed is not None else None
    attempt = 0
    while True:
        try:
            return optuna.create_study(study_name=study, storage=storage, direction="maximize", load_if_exists=True,
                                       sampler=sampler)
        except Exception as exc:  # sqlalchemy's IntegrityError/ProgrammingError, by the driver's name
            attempt += 1
            raced = any(m in str(exc) for m in ("already exists", "duplicate", "UNIQUE constraint failed"))
            if attempt == STUDY_ATTEMPTS or not raced:
                raise
            time.sleep(0.5 * attempt)


def worker(job: TuneJob) -> int:
    """Run trials of a shared study until it holds ``job.trials`` finished ones."""
    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(job.storage, job.study, seed=job.seed + os.getpid())
    limits = limit_impulses(job.config, job.plan.directions) if job.pushes is None else None

    def objective(trial: Any) -> float:
        trial.set_user_attr("worker_pid", os.getpid())
        gains = _sample(trial, job.config)
        if job.pushes is not None:
            return score(job.config, gains, job.pushes, seed=job.seed, seconds=job.seconds, plant=job.plant)
        return ladder_score(job.config, gains, job.plan, seed=job.seed, seconds=job.seconds, limits=limits,
                            plant=job.plant)

    done = optuna.study.MaxTrialsCallback(job.trials, states=(optuna.trial.TrialState.COMPLETE,))
    if len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) < job.trials:
        study.optimize(objective, n_trials=job.trials, callbacks=[done])
    return os.getpid()


def tune(config: RobotConfig, *, storage: str, study: str, trials: int, workers: int = 1,
         pushes: tuple[tuple[float, float], ...] | None = None, seed: int = 0, seconds: float = 3.0,
         progress: Callable[[int, int], None] | None = None, plant: Plant | None = None,
         rescore: int = 0) -> dict:
    """Run the study with ``workers`` processes; return the best trial and its gains. The trials
    climb the :data:`TRAINING` limit ladder, or score fixed ``pushes`` when given.
    ``progress(done, trials)`` is called as trials finish (polled from the study).

    ``rescore`` > 1: the best trial is the best of the study's ``rescore`` highest on fresh
    pushes (:func:`rescored`), not the highest itself: each trial is one draw of the
    simulation's noise on pushes near its threshold, and the highest of many draws is the
    luckiest as often as the best."""
    optuna = _optuna()
    s = open_study(storage, study)
    job = TuneJob(config, storage, study, trials, pushes, seed, seconds, plant=plant)
    if not s.trials:  # start from the configuration's defaults: the tuner only has to beat them
        space = search_space(config)
        for n, (kp_scale, kd_scale) in enumerate(STARTS[:max(1, min(len(STARTS), trials // 4))]):
            s.enqueue_trial({f"{g.key}.{f}": min(getattr(g, f"{f}_default") * (kp_scale if f == "kp" else kd_scale),
                                                 space[f"{g.key}.{f}"][1])
                             for g in config.groups for f in ("kp", "kd")})
            # Scored here, before any worker starts: with SQLite two workers can pop the same
            # waiting trial (no row locks) and the second one's result is refused.
            worker(dataclasses.replace(job, trials=n + 1))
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
    complete = s.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    best, extra = s.best_trial, {}
    if rescore > 1:
        top = sorted(complete, key=lambda t: t.value, reverse=True)[:rescore]
        jobs = [(config, _trial_gains(config, t.params).to_dict(), seconds, plant, pushes) for t in top]
        with ctx.Pool(workers) as pool:
            scores = pool.map(rescored, jobs)
        k = max(range(len(top)), key=lambda i: (scores[i], top[i].value))
        best = top[k]
        extra = {"rescored": [{"trial": t.number, "value": round(t.value, 4), "rescored": round(v, 4)}
                              for t, v in zip(top, scores, strict=True)], "rescored_value": round(scores[k], 4)}
    gains = _trial_gains(config, best.params)
    return {"study": study, "storage": storage, "trials": len(complete), "best_value": best.value,
            "best_trial": best.number, "workers": sorted({t.user_attrs.get("worker_pid") for t in complete}),
            **extra, "gains": gains.to_dict()}


def _trial_gains(config: RobotConfig, params: dict[str, float]) -> Gains:
    return Gains(config, {g.key: {"kp": params[f"{g.key}.kp"], "kd": params[f"{g.key}.kd"]} for g in config.groups})


RESCORE_SEEDS = (2000, 3000)
"""The fresh draws a rescored trial climbs the training ladder with (``--holdout`` keeps 1000)."""


def rescored(job: tuple[RobotConfig, dict, float, Plant | None, tuple[tuple[float, float], ...] | None]) -> float:
    """A trial's gains (as a dict: the pool pickles it) on the study's pushes again (the
    :data:`TRAINING` ladder, or its fixed pushes), a fresh draw of the realism per seed of
    :data:`RESCORE_SEEDS`, averaged."""
    config, values, seconds, plant, pushes = job
    gains = Gains.from_dict(config, values)
    if pushes is not None:
        return sum(score(config, gains, pushes, seed=seed, seconds=seconds, plant=plant)
                   for seed in RESCORE_SEEDS) / len(RESCORE_SEEDS)
    limits = limit_impulses(config, TRAINING.directions)
    return sum(ladder_score(config, gains, TRAINING, seed=seed, seconds=seconds, limits=limits, plant=plant)
               for seed in RESCORE_SEEDS) / len(RESCORE_SEEDS)
