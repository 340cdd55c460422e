"""``pushlab serve`` in a process of its own, for benchmarks, CI scripts and tests."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def healthy(base: str) -> bool:
    """Whether the server at ``base`` answers ``/api/health``."""
    try:
        return httpx.get(base + "/api/health", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


def start_server(data_dir: str | Path, *args: str, ui: bool = False, port: int | None = None,
                 command: list[str] | None = None, output: int | None = subprocess.DEVNULL,
                 cwd: str | Path | None = None, timeout_s: float = 60.0) -> tuple[subprocess.Popen, str]:
    """Start ``pushlab serve`` (``command``, default this Python's ``-m app.cli``) on a free
    port of 127.0.0.1 with its data in ``data_dir``, and wait until it is healthy.

    Returns the process and the base URL. Raises ``RuntimeError`` when it exits or is not
    healthy within ``timeout_s``.
    """
    port = port or free_port()
    cmd = [*(command or [sys.executable, "-m", "app.cli"]), "serve", *([] if ui else ["--no-browser-ui"]),
           "--port", str(port), "--data-dir", str(data_dir), *args]
    # In a session of its own, so that it may raise its session's CPU share (backends.priority)
    # without raising the caller's.
    proc = subprocess.Popen(cmd, stdout=output, stderr=subprocess.STDOUT if output is not None else None,
                            text=True, cwd=cwd, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"pushlab serve exited with {proc.returncode}")
        if healthy(base):
            return proc, base
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"pushlab serve was not healthy within {timeout_s:g} s")


def stop_server(proc: subprocess.Popen) -> None:
    """Ask the server to stop (SIGTERM: it turns the torque off and closes its files), then kill it."""
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
