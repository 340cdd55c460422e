"""``pushlab serve`` as a user runs it: a real uvicorn server on a free port, httpx and a
WebSocket client, and the CI push-regression example."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import websockets
from support import REPO, free_port, start_server, stop

PUSHLAB = [sys.executable, "-m", "app.cli"]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    port = free_port()
    proc, base = start_server(tmp_path_factory.mktemp("live"), port=port)
    yield base, port, proc.pid
    stop(proc)


def test_endpoints_over_http(live):
    base, _, _ = live
    with httpx.Client(base_url=base, timeout=30) as c:
        assert c.get("/api/robot").json()["name"] == "surena_mini"
        assert c.get("/docs").status_code == 200
        assert "/api/push" in c.get("/openapi.json").json()["paths"]
        assert c.patch("/api/gains", json={"sagittal.ankle": {"kd": 0.3}}).json()["gains"]["sagittal.ankle"]["kd"] == 0.3
        assert c.patch("/api/gains", json={"sagittal.ankle": {"kd": 99}}).status_code == 422
        assert c.post("/api/push", json={"impulse_Ns": 0.5}).status_code == 200
        assert c.post("/api/controller", json={"enabled": False}).json()["enabled"] is False
        assert c.post("/api/controller", json={"enabled": True}).json()["enabled"] is True
        assert c.post("/api/estop").status_code == 200 and c.post("/api/estop/release").status_code == 200
        assert c.post("/api/reset").status_code == 200
        assert c.put("/api/presets/ci").status_code == 200 and c.get("/api/presets/ci").status_code == 200
        assert c.get("/api/telemetry", params={"seconds": 2, "format": "csv"}).text.startswith("t,")
        r = c.post("/api/experiments", json={"push": {"impulse_Ns": 0.6}, "seconds": 1.5})
        assert r.status_code == 200 and r.json()["recovered"]
        r = c.post("/api/trials", json={"seconds": 0.5})
        assert r.status_code == 201


def test_the_websocket_streams_fresh_snapshots(live):
    _, port, _ = live

    async def collect() -> list[dict]:
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry") as ws:
            return [json.loads(await asyncio.wait_for(ws.recv(), timeout=10)) for _ in range(30)]

    frames = asyncio.run(collect())
    # Each frame is the latest snapshot: ticks never go back, and the stream moves on (its rate
    # is pushlab bench server's to measure).
    ticks = [f["tick"] for f in frames]
    assert ticks == sorted(ticks) and len(set(ticks)) >= 10, ticks
    assert {"cp_est", "cop", "cmp_est", "support_polygon"} <= set(frames[-1])


def test_the_server_raises_its_own_session_and_no_other(live):
    """With autogroup scheduling the kernel shares the CPU between sessions before threads, so
    the loop's nice value counts beyond its session only if the session has it too
    (``backends.priority``). A process leading its own session sets it; one that shares its
    caller's session leaves the caller's alone; the server, started in a session of its own,
    has the loop's priority where it may raise it (root)."""
    from app.server.timing import LOOP_NICE
    from backends.priority import autogroup_nice

    mine = autogroup_nice()
    if mine is None:
        pytest.skip("no autogroup scheduling on this kernel")
    code = "from backends.priority import autogroup_nice, set_session_priority as s; print(s(7), autogroup_nice())"
    led = subprocess.run([sys.executable, "-c", code], start_new_session=True, capture_output=True, text=True, cwd=REPO)
    assert led.stdout.split() == ["True", "7"], led.stderr
    shared = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert shared.stdout.split() == ["False", str(mine)], shared.stderr
    assert autogroup_nice() == mine
    server = int(Path(f"/proc/{live[2]}/autogroup").read_text().split("nice")[1])
    if os.geteuid() == 0:
        assert server == LOOP_NICE
    else:  # raising needs the right: the session keeps its nice
        assert server >= 0


def test_token_required_on_a_non_loopback_bind(tmp_path):
    proc, _, port = None, None, free_port()
    proc = subprocess.Popen([*PUSHLAB, "serve", "--no-browser-ui", "--host", "0.0.0.0", "--port", str(port),
                             "--data-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)
    try:
        token = None
        deadline = time.monotonic() + 60
        while token is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if "token: " in line:
                token = line.rsplit("token: ", 1)[1].split()[0]
        assert token, "the server did not print a token"
        base = f"http://127.0.0.1:{port}"
        while time.monotonic() < deadline:
            try:
                httpx.get(base + "/api/health", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.1)
        assert httpx.post(base + "/api/estop").status_code == 401
        assert httpx.post(base + "/api/estop", headers={"Authorization": "Bearer nope"}).status_code == 401
        assert httpx.post(base + "/api/estop", headers={"Authorization": f"Bearer {token}"}).status_code == 200

        async def ws(url: str, headers: dict | None = None) -> str:
            async with websockets.connect(url, additional_headers=headers) as s:
                return await s.recv()

        with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
            asyncio.run(ws(f"ws://127.0.0.1:{port}/ws/telemetry"))
        assert closed.value.rcvd.code == 4401
        bearer = {"Authorization": f"Bearer {token}"}
        assert "tick" in json.loads(asyncio.run(ws(f"ws://127.0.0.1:{port}/ws/telemetry", bearer)))
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_load_with_a_stalled_client():
    """20 WebSocket clients, 100 requests/s and a client that stops reading for 10 s: the loop
    keeps ticking, memory stays bounded, the other clients keep receiving."""
    from app.lab.bench import bench_server

    r = bench_server(seconds=12.0, clients=20, rate=100.0, slow_client=True)
    # While one client stalls the others keep receiving new ticks (how many a second is the
    # benchmark's to print, not this test's to assert), and every request is answered.
    assert all(n >= 2 for n in r["ws_distinct_ticks_during_stall"]), r["ws_distinct_ticks_during_stall"]
    assert r["ticks"] > 0 and r["http_status"] == {200: r["http_requests"]}
    assert r["server_rss_after_MB"] - r["server_rss_before_MB"] < 50
    assert r["slow_client"] is not None
    print(r)
