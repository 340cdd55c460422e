"""Benchmarks that print numbers (``pushlab bench ...``).

``server``: start ``pushlab serve`` headless in its own process, connect WebSocket
clients and send HTTP requests at a fixed rate for a while, then report the control
loop's period p50/p99, its late ticks during the load, and each client's frame rate.
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import tempfile
import time

import httpx


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(robot_args: list[str]) -> tuple[subprocess.Popen, str, int]:
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-browser-ui", "--port", str(port),
                             "--data-dir", tempfile.mkdtemp(prefix="pushlab-bench-"), *robot_args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(base + "/api/health", timeout=1).json()["status"] == "ok":
                return proc, base, port
        except (httpx.HTTPError, ValueError):
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the server did not start")


async def _load(base: str, port: int, seconds: float, clients: int, rate: float) -> dict:
    import websockets

    stop_at = time.monotonic() + seconds
    counts = [0] * clients
    ticks: list[set] = [set() for _ in range(clients)]

    async def ws_client(i: int) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry", max_queue=None) as ws:
            while time.monotonic() < stop_at:
                frame = json.loads(await ws.recv())
                counts[i] += 1
                ticks[i].add(frame["tick"])

    status_codes: dict[int, int] = {}
    latencies: list[float] = []

    async def http_load() -> None:
        async with httpx.AsyncClient(base_url=base, timeout=5) as c:
            period = 1.0 / rate
            k = 0
            next_t = time.monotonic()
            while time.monotonic() < stop_at:
                t0 = time.monotonic()
                if k % 10 == 9:
                    r = await c.patch("/api/gains", json={"sagittal.ankle": {"kd": 0.25 + 0.01 * (k % 3)}})
                elif k % 10 == 4:
                    r = await c.get("/api/telemetry", params={"seconds": 1})
                else:
                    r = await c.get("/api/state")
                latencies.append(time.monotonic() - t0)
                status_codes[r.status_code] = status_codes.get(r.status_code, 0) + 1
                k += 1
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    await asyncio.gather(*(ws_client(i) for i in range(clients)), http_load())
    lat = sorted(latencies) or [0.0]
    return {"ws_frames_per_s": [round(c / seconds, 1) for c in counts],
            "ws_distinct_ticks_per_s": [round(len(t) / seconds, 1) for t in ticks],
            "http_requests": sum(status_codes.values()), "http_status": status_codes,
            "http_rate_per_s": round(sum(status_codes.values()) / seconds, 1),
            "http_latency_p50_ms": round(1000 * lat[len(lat) // 2], 2),
            "http_latency_p99_ms": round(1000 * lat[min(len(lat) - 1, int(0.99 * len(lat)))], 2)}


def bench_server(*, seconds: float = 20.0, clients: int = 5, rate: float = 50.0,
                 robot_args: list[str] | None = None) -> dict:
    proc, base, port = _start_server(robot_args or [])
    try:
        time.sleep(1.0)  # let the loop settle
        idle = httpx.get(base + "/api/state").json()["loop"]
        before = idle["late_ticks"], idle["ticks"]
        load = asyncio.run(_load(base, port, seconds, clients, rate))
        loop = httpx.get(base + "/api/state").json()["loop"]
        return {
            "seconds": seconds, "clients": clients, "request_rate_per_s": rate,
            "loop_period_p50_ms": loop["period_p50_ms"], "loop_period_p99_ms": loop["period_p99_ms"],
            "loop_period_max_ms": loop["period_max_ms"], "loop_step_p99_us": loop["step_p99_us"],
            "late_ticks": loop["late_ticks"] - before[0], "ticks": loop["ticks"] - before[1],
            **load,
        }
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def format_server(r: dict) -> str:
    lines = [
        f"server under load: {r['clients']} WebSocket clients + {r['http_rate_per_s']} HTTP requests/s "
        f"for {r['seconds']:g} s",
        f"  control loop period p50 {r['loop_period_p50_ms']:.3f} ms, p99 {r['loop_period_p99_ms']:.3f} ms, "
        f"max {r['loop_period_max_ms']:.3f} ms (target 10 ms)",
        f"  late ticks {r['late_ticks']} of {r['ticks']}",
        f"  HTTP latency p50 {r['http_latency_p50_ms']} ms, p99 {r['http_latency_p99_ms']} ms, status {r['http_status']}",
    ]
    for i, (fps, tps) in enumerate(zip(r["ws_frames_per_s"], r["ws_distinct_ticks_per_s"], strict=True)):
        lines.append(f"  WebSocket client {i}: {fps} frames/s ({tps} distinct ticks/s)")
    return "\n".join(lines)
