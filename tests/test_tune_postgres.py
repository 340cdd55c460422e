"""Tuning across machines: two ``pushlab tune`` processes share one study on a real PostgreSQL
server, started here (Debian's ``postgresql``; never assumed running), and finish the trials
together; the best gains become a preset."""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")
pytest.importorskip("psycopg")

from app.server.presets import PresetStore  # noqa: E402
from robots import resolve_robot  # noqa: E402


def _pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def postgres_server() -> Iterator[str]:
    """A throwaway PostgreSQL server on 127.0.0.1; yields its SQLAlchemy URL."""
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("PostgreSQL is not installed (apt-get install postgresql)")
    root = Path(tempfile.mkdtemp(prefix="pushlab-pg-", dir="/tmp"))
    root.chmod(0o755)
    data = root / "data"
    as_user: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root: run it as the postgres user
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser to start PostgreSQL as another user")
        as_user = ["runuser", "-u", "postgres", "--"]
        shutil.chown(root, user="postgres")
    port = _free_port()
    try:
        subprocess.run([*as_user, initdb, "-D", str(data), "-U", "pushlab", "--auth=trust", "-E", "UTF8"],
                       check=True, capture_output=True, timeout=120)
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-l", str(root / "log"), "-w", "-t", "60", "-o",
                        f"-p {port} -k {root} -c listen_addresses=127.0.0.1", "start"],
                       check=True, capture_output=True, timeout=120)
        yield f"postgresql+psycopg://pushlab@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "fast", "-w", "stop"], capture_output=True,
                       timeout=60)
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
def test_two_tune_processes_share_one_study_on_postgresql(tmp_path):
    with postgres_server() as url:
        data_dirs = [tmp_path / "machine-a", tmp_path / "machine-b"]
        cmd = [sys.executable, "-m", "app.cli", "tune", "--trials", "6", "--workers", "1", "--storage", url,
               "--study", "shared", "--seconds", "1.5", "--no-envelope", "--preset", "best"]
        procs = []
        for k, d in enumerate(data_dirs):
            procs.append(subprocess.Popen([*cmd, "--data-dir", str(d), "--seed", str(k)], stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
            time.sleep(0.5)
        outs = [p.communicate(timeout=900) for p in procs]
        assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
        study = optuna.load_study(study_name="shared", storage=url)
        complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        # Together they hold the six trials (each stops once the study has them), not six each.
        assert 6 <= len(complete) < 12
        workers = {t.user_attrs["worker_pid"] for t in complete}
        assert len(workers) >= 2  # trials from both machines' workers
        surena = resolve_robot(None)
        for d in data_dirs:
            preset = PresetStore(d, surena).load("best")
            assert preset is not None
            best = study.best_trial
            assert preset.to_dict()["sagittal.ankle"]["kp"] == pytest.approx(best.params["sagittal.ankle.kp"])
