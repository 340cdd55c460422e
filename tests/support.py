"""Helpers the test files share: free ports, waiting, a `pushlab serve` process."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float = 5.0, interval: float = 0.02):  # noqa: ANN001, ANN201
    """The first truthy value of ``predicate()`` within ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("condition not met in time")


def healthy(base: str) -> bool:
    try:
        return httpx.get(base + "/api/health", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


def start_server(data_dir: Path, *args: str, ui: bool = False, port: int | None = None,
                 output: int | None = subprocess.DEVNULL) -> tuple[subprocess.Popen, str]:
    """``pushlab serve`` in its own process, waited on until healthy."""
    port = port or free_port()
    cmd = [sys.executable, "-m", "app.cli", "serve", *([] if ui else ["--no-browser-ui"]), "--port", str(port),
           "--data-dir", str(data_dir), *args]
    proc = subprocess.Popen(cmd, stdout=output, stderr=subprocess.STDOUT if output is not None else None,
                            text=True, cwd=REPO)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_until(lambda: proc.poll() is not None or healthy(base), timeout=60, interval=0.1)
    except AssertionError:
        proc.kill()
        raise
    if proc.poll() is not None:
        raise AssertionError(f"pushlab serve exited with {proc.returncode}")
    return proc, base


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
