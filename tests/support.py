"""Helpers the test files share: free ports, waiting, a `pushlab serve` process, a push test."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from app.lab import serving
from app.lab.pushtest import PushTestResult, PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from controller.config import RobotConfig

REPO = Path(__file__).resolve().parents[1]


PAPER = "ankle,hip,arm"
"""The paper's strategies."""
STEP = "ankle,hip,arm,step"
"""The paper's strategies and a step."""


def push(config: RobotConfig, impulse: float, direction_deg: float = 0.0, strategies: str = PAPER, *,
         duration: float = 0.1, realism: Realism | None = None, **spec) -> PushTestResult:
    """One headless push test, as ``pushlab push-test`` runs it: ``impulse`` [N*s] over
    ``duration`` [s] at the torso, ``strategies`` a comma list; ``spec`` more
    :class:`PushTestSpec` fields (``gains``, ``seconds``, ``controller``)."""
    return run_push_test(config, PushTestSpec(
        push=PushRequest(impulse=impulse, duration=duration, direction_deg=direction_deg),
        strategies=frozenset(strategies.split(",")), realism=realism or Realism(), **spec))


def wait_until(predicate, timeout: float = 5.0, interval: float = 0.02):
    """The first truthy value of ``predicate()`` within ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("condition not met in time")


def start_server(data_dir: Path, *args: str, ui: bool = False, port: int | None = None,
                 output: int | None = subprocess.DEVNULL) -> tuple[subprocess.Popen, str]:
    """``pushlab serve`` in its own process (from this checkout), waited on until healthy."""
    try:
        return serving.start_server(data_dir, *args, ui=ui, port=port, output=output, cwd=REPO)
    except RuntimeError as exc:
        raise AssertionError(str(exc)) from exc


free_port = serving.free_port
healthy = serving.healthy
stop = serving.stop_server


def start_virtual_robot(*args: str) -> tuple[subprocess.Popen, str]:
    """``pushlab virtual-robot`` in its own process and session; returns it and its device."""
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "virtual-robot", *args], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
                            start_new_session=True)
    proc.stdout.readline()
    device = proc.stdout.readline().strip()
    assert device.startswith("/dev/"), device
    return proc, device


def stop_virtual_robot(proc: subprocess.Popen) -> None:
    """Ask it to quit on its console, then kill it."""
    if proc.poll() is None:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def may_run_real_time() -> bool:
    """Whether this process may put a thread in SCHED_FIFO (root, CAP_SYS_NICE, an RTPRIO limit)."""
    ok: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(1))
            ok.append(True)
        except (AttributeError, OSError):
            ok.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return ok[0]
