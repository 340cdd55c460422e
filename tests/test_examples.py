"""Every script in examples/ runs as a user runs it, and says what its docstring promises."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from support import REPO, start_server, stop

EXAMPLES = REPO / "examples"


def run(name: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                          timeout=600, cwd=REPO, env=env)


def test_every_example_is_numbered_and_tested():
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert scripts == ["01_push_test.py", "02_http_api.py", "03_push_regression.py", "04_custom_robot.py"]
    text = (REPO / "tests" / "test_examples.py").read_text()
    assert all(f'"{s}"' in text for s in scripts)


def test_01_push_test_pushes_with_and_without_the_controller():
    out = run("01_push_test.py", "--impulse", "1.5")
    assert out.returncode == 0, out.stderr
    assert "controller off: fell" in out.stdout and "controller on : recovered" in out.stdout, out.stdout


def test_02_http_api_scores_a_trial_on_a_running_server(tmp_path):
    proc, base = start_server(tmp_path)
    try:
        out = run("02_http_api.py", "--url", base, "--impulse", "0.8")
    finally:
        stop(proc)
    assert out.returncode == 0, out.stderr
    assert "standing at t =" in out.stdout and "recovered, max CP error" in out.stdout, out.stdout


@pytest.mark.slow
@pytest.mark.parametrize(("gains", "code"), [(None, 0), ("examples/bad_gains.toml", 1)])
def test_03_push_regression_passes_the_defaults_and_fails_bad_gains(gains, code):
    env = {**os.environ, "PUSHLAB": f"{sys.executable} -m app.cli"}
    out = run("03_push_regression.py", *(["--gains", str(REPO / gains)] if gains else []), env=env)
    assert out.returncode == code, out.stdout + out.stderr
    assert "pushes recovered" in out.stdout


def test_04_custom_robot_reads_its_limits_and_stands_pushes_below_them():
    out = run("04_custom_robot.py", "--share", "0.5")
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if " deg: limit " in ln]
    assert len(lines) == 4 and all(ln.endswith("recovered") for ln in lines), out.stdout
