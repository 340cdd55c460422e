"""Automatic tuning: worker processes share one Optuna study and finish the trials together."""

from __future__ import annotations

import os

import pytest

optuna = pytest.importorskip("optuna")

from app.lab.tune import search_space, tune  # noqa: E402
from app.server.presets import PresetStore  # noqa: E402


def test_two_workers_share_one_study(surena, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    result = tune(surena, storage=storage, study="ci", trials=4, workers=2, pushes=((0.0, 0.8), (180.0, 0.8)),
                  seconds=1.5)
    study = optuna.load_study(study_name="ci", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert 4 <= len(complete) <= 5  # together, not 4 each (one may finish while the other stops)
    # The defaults are scored in this process first; the rest by the two worker processes.
    assert len({t.user_attrs["worker_pid"] for t in complete} - {os.getpid()}) == 2
    assert result["trials"] == len(complete) and 0.0 <= result["best_value"] <= 1.0
    # The first trial is the configuration's defaults: the tuner only has to beat them.
    first = min(complete, key=lambda t: t.number)
    assert first.params["sagittal.hip.kp"] == surena.group("sagittal.hip").kp_default
    for key, (lo, hi) in search_space(surena).items():
        group, field = key.rsplit(".", 1)
        bound = getattr(surena.group(group), f"{field}_max")
        assert lo == 0.0 and 0 < hi <= bound


def test_rescoring_takes_the_best_of_the_top_trials_on_fresh_draws(surena, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    result = tune(surena, storage=storage, study="ci", trials=4, workers=2, pushes=((0.0, 0.8), (90.0, 0.5)),
                  seconds=1.5, rescore=3)
    study = optuna.load_study(study_name="ci", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    top = sorted(complete, key=lambda t: t.value, reverse=True)[:3]
    rows = result["rescored"]
    assert [r["trial"] for r in rows] == [t.number for t in top]
    chosen = max(rows, key=lambda r: (r["rescored"], r["value"]))
    assert result["best_trial"] == chosen["trial"] and result["rescored_value"] == chosen["rescored"]
    params = next(t for t in complete if t.number == chosen["trial"]).params
    assert result["gains"]["sagittal.hip"]["kp"] == pytest.approx(params["sagittal.hip.kp"])


def test_the_cli_saves_the_best_gains_as_a_preset(surena, tmp_path):
    from app.cli import main

    code = main(["tune", "--trials", "2", "--storage", f"sqlite:///{tmp_path / 's.db'}", "--seconds", "1.5",
                 "--data-dir", str(tmp_path), "--preset", "best", "--no-envelope"])
    assert code == 0
    assert PresetStore(tmp_path, surena).load("best") is not None
