"""Benchmarks that print numbers (``pushlab bench ...``).

``server``: start ``pushlab serve`` headless in its own process, connect WebSocket
clients and send HTTP requests at a fixed rate for a while, then report the control
loop's period p50/p99, its late ticks during the load, and each client's frame rate.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import httpx
import numpy as np
import websockets

from app.lab.serving import start_server
from backends.dynamixel.backend import DynamixelBackend
from backends.dynamixel.config import dynamixel_config
from controller.config import RobotConfig
from controller.types import Command

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--use-gl=angle",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def dashboard_available() -> str | None:
    """None when a headless browser can open the dashboard, else why not."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install '.[test]')"
    if not Path(CHROMIUM).exists():
        return f"{CHROMIUM} is missing (apt-get install chromium)"
    return None


def _start_server(robot_args: list[str], dashboard: bool = False) -> tuple[subprocess.Popen, str, int]:
    proc, base = start_server(tempfile.mkdtemp(prefix="pushlab-bench-"), *robot_args, ui=dashboard)
    return proc, base, int(base.rsplit(":", 1)[1])


async def _load(base: str, port: int, seconds: float, clients: int, rate: float, slow_client: bool = False) -> dict:
    stop_at = time.monotonic() + seconds
    slow: dict = {}

    async def stalled_client() -> None:
        """Connects, then stops reading for 10 s (a frozen browser tab)."""
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry", max_queue=1) as ws:
            await ws.recv()
            slow["stalled_from"] = time.monotonic()
            await asyncio.sleep(min(10.0, max(0.0, stop_at - time.monotonic() - 1.0)))
            slow["stalled_to"] = time.monotonic()
            try:
                async with asyncio.timeout(3.0):
                    while True:
                        await ws.recv()
            except websockets.exceptions.ConnectionClosed:
                slow["dropped_by_server"] = True
            except TimeoutError:
                slow["dropped_by_server"] = False
    counts = [0] * clients
    ticks: list[set] = [set() for _ in range(clients)]
    arrivals: list[list[tuple[float, int]]] = [[] for _ in range(clients)]

    async def ws_client(i: int) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry", max_queue=None) as ws:
            while time.monotonic() < stop_at:
                frame = json.loads(await ws.recv())
                counts[i] += 1
                ticks[i].add(frame["tick"])
                arrivals[i].append((time.monotonic(), frame["tick"]))

    status_codes: dict[int, int] = {}
    latencies: list[float] = []

    async def http_load() -> None:
        if rate <= 0:
            await asyncio.sleep(seconds)
            return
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

    tasks = [*(ws_client(i) for i in range(clients)), http_load()]
    if slow_client:
        tasks.append(stalled_client())
    await asyncio.gather(*tasks)
    lat = sorted(latencies) or [0.0]
    stall = (slow.get("stalled_from", 0.0), slow.get("stalled_to", 0.0))
    during = [{tick for at, tick in a if stall[0] <= at <= stall[1]} for a in arrivals]
    for key in ("stalled_from", "stalled_to"):
        slow.pop(key, None)
    return {"ws_distinct_ticks_during_stall": [len(d) for d in during] if slow_client else None,"ws_frames_per_s": [round(c / seconds, 1) for c in counts],
            "ws_distinct_ticks_per_s": [round(len(t) / seconds, 1) for t in ticks],
            "http_requests": sum(status_codes.values()), "http_status": status_codes,
            "http_rate_per_s": round(sum(status_codes.values()) / seconds, 1),
            "http_latency_p50_ms": round(1000 * lat[len(lat) // 2], 2),
            "http_latency_p99_ms": round(1000 * lat[min(len(lat) - 1, int(0.99 * len(lat)))], 2),
            "slow_client": slow or None}


def _rss_mb(pid: int) -> float | None:
    return _status_mb(pid, "VmRSS:")


def _peak_rss_mb(pid: int) -> float | None:
    return _status_mb(pid, "VmHWM:")


def _status_mb(pid: int, key: str) -> float | None:
    """A memory figure of a process [MB] from /proc (VmRSS: now, VmHWM: peak)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(key):
            return round(int(line.split()[1]) / 1024, 1)
    return None


class _Browser:
    """Headless Chromium showing the page (and so the viser dashboard) for the whole run.

    Playwright's sync API owns an event loop, so it lives on its own thread here.
    """

    def __init__(self, url: str) -> None:
        self._ready = threading.Event()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(url,), name="bench-browser", daemon=True)
        self._thread.start()
        if not self._ready.wait(90) or self.error is not None:
            raise RuntimeError(f"the dashboard did not open in headless Chromium: {self.error}")

    def _run(self, url: str) -> None:
        from playwright.sync_api import sync_playwright

        # The browser runs at the lowest CPU priority: on a robot the dashboard is watched from
        # another computer; here it shares two cores with the server and renders WebGL in
        # software, and the benchmark is of the server, not of SwiftShader.
        wrapper = Path(tempfile.mkdtemp(prefix="pushlab-bench-")) / "chromium-nice"
        # SCHED_IDLE where chrt exists (as root Chromium renices itself back up otherwise), and
        # its session's group at nice 19: Playwright starts it in a session of its own, and with
        # autogroup scheduling a session competes with the server's as a whole (backends.priority).
        idle = "chrt --idle 0 " if shutil.which("chrt") else ""
        wrapper.write_text(f'#!/bin/sh\necho 19 > /proc/self/autogroup 2>/dev/null\nexec {idle}nice -n 19 {CHROMIUM} "$@"\n')
        wrapper.chmod(0o755)
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=str(wrapper), headless=True, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 850})
                page.goto(url)
                page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=60_000)
                self._ready.set()
                while not self._stop.wait(0.2):
                    page.wait_for_timeout(50)  # keep Playwright's loop turning
                browser.close()
        except BaseException as exc:  # reported to the caller
            self.error = exc
            self._ready.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


def _cpu_times() -> list[int] | None:
    """The machine's CPU time by kind (``/proc/stat``: user nice system idle iowait irq softirq
    steal), None where there is none."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None


QUIET_STEAL_PERCENT = 1.0
"""A soak window counts as quiet when the hypervisor took less than this share of the CPU [%]."""


def _steal_percent(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of the CPU the hypervisor gave to other machines between two readings [%]: on
    a virtual machine a loop that is not run for 30 ms may be the host's, not this code's."""
    if before is None or after is None or len(before) < 8 or len(after) < 8:
        return None
    d = [b - a for a, b in zip(before, after, strict=True)]
    return round(100.0 * d[7] / max(sum(d), 1), 2)


async def _soak(base: str, seconds: float, pid: int | None = None) -> dict:
    """What a long session does to the server, over and over: a push every 2 s (alternating
    directions), a gain change and a trial every 10 s, the telemetry and the live recording
    downloaded every 16 s; and the loop sampled every 10 s."""
    stop_at = time.monotonic() + seconds
    errors: list[str] = []
    windows: list[dict] = []
    start_cpu = window_cpu = _cpu_times()
    async with httpx.AsyncClient(base_url=base, timeout=30) as c:
        k = 0
        while time.monotonic() < stop_at:
            calls = [c.post("/api/push", json={"impulse_Ns": 0.6, "direction_deg": 90.0 * (k % 4)})]
            if k % 5 == 2:
                calls.append(c.patch("/api/gains", json={"sagittal.ankle": {"kd": 0.25 + 0.01 * (k % 3)}}))
            if k % 5 == 0:
                calls.append(c.post("/api/trials", json={"seconds": 4.0, "label": "soak"}))
            if k % 8 == 7:
                calls.append(c.get("/api/telemetry", params={"seconds": 10, "format": "csv"}))
                names = (await c.get("/api/recordings")).json()
                if names:
                    calls.append(c.get(f"/api/recordings/{names[-1]['name']}"))
            if k % 5 == 4:
                calls.append(c.get("/api/loop", params={"seconds": 10}))
            for r in await asyncio.gather(*calls, return_exceptions=True):
                if isinstance(r, BaseException):
                    errors.append(f"{type(r).__name__}: {r}")
                elif r.status_code >= 400 and not (r.status_code == 409 and r.url.path == "/api/trials"):
                    errors.append(f"{r.request.method} {r.url.path}: {r.status_code} {r.text[:120]}")
                elif r.url.path == "/api/loop":
                    now_cpu = _cpu_times()
                    windows.append({**r.json(), "steal_percent": _steal_percent(window_cpu, now_cpu),
                                    "rss_MB": _rss_mb(pid) if pid is not None else None})
                    window_cpu = now_cpu
            k += 1
            await asyncio.sleep(max(0.0, 2.0 - (time.monotonic() % 2.0)))
        final = (await c.get("/api/state")).json()["loop"]
        stalls = (await c.get("/api/loop/stalls")).json()
    steals = [w["steal_percent"] for w in windows if w.get("steal_percent") is not None]
    worst = max(windows, key=lambda w: w["period_p99_ms"], default=None)
    # Each 10 s window: its steal, p99, max and ticks over 20 ms (the loop's count is cumulative).
    rows, last = [], None
    for w in windows:
        over = w.get("ticks_over_20ms")
        rows.append({"steal_percent": w.get("steal_percent"), "p99_ms": w["period_p99_ms"], "max_ms": w["period_max_ms"],
                     "over_20ms": None if over is None or last is None else over - last, "rss_MB": w.get("rss_MB")})
        last = over
    quiet = [q for q in rows[1:] if q["steal_percent"] is not None and q["steal_percent"] < QUIET_STEAL_PERCENT]
    return {"soak_steal_percent": _steal_percent(start_cpu, _cpu_times()),
            "soak_window_rows": rows,
            "soak_rss_MB_after_60s": rows[5]["rss_MB"] if len(rows) > 6 else None,
            "soak_quiet_windows": len(quiet),
            "soak_quiet_ticks_over_20ms": sum(q["over_20ms"] or 0 for q in quiet),
            "soak_quiet_period_max_ms": max((q["max_ms"] for q in quiet), default=None),
            "soak_steal_percent_max_window": max(steals, default=None),
            "soak_worst_window": None if worst is None else {key: worst.get(key) for key in (
                "period_p99_ms", "period_max_ms", "steal_percent")},
            "soak_stall_causes": stalls["causes"], "soak_stalls": stalls["stalls"][-40:],
            "soak_loop_scheduling": stalls.get("scheduling"), "soak_windows": len(windows),
            "soak_errors": errors[:20], "soak_error_count": len(errors),
            "soak_period_p50_ms": float(np.median([w["period_p50_ms"] for w in windows])) if windows else None,
            "soak_period_p99_ms": max((w["period_p99_ms"] for w in windows), default=None),
            "soak_period_max_ms": max((w["period_max_ms"] for w in windows), default=None),
            "soak_ticks_over_20ms": final.get("ticks_over_20ms")}


def bench_server(*, seconds: float = 20.0, clients: int = 5, rate: float = 50.0,
                 robot_args: list[str] | None = None, slow_client: bool = False, dashboard: bool = False,
                 soak: bool = False) -> dict:
    """The live loop under load: ``clients`` WebSocket streams and ``rate`` HTTP requests a second
    for ``seconds``; with ``soak`` also the pushes, gain changes, trials and downloads of a long
    session (:func:`_soak`), reported with the loop's worst periods and the memory at both ends."""
    proc, base, port = _start_server(robot_args or [], dashboard=dashboard)
    browser = None
    try:
        if dashboard:
            browser = _Browser(base + "/")
        time.sleep(1.0)  # let the loop settle
        idle = httpx.get(base + "/api/state").json()["loop"]
        before = idle["late_ticks"], idle["ticks"]
        rss_before = _rss_mb(proc.pid)

        async def run() -> dict:
            tasks = [_load(base, port, seconds, clients, rate, slow_client), *([_soak(base, seconds, proc.pid)] if soak else [])]
            done = await asyncio.gather(*tasks)
            return {**done[0], **(done[1] if soak else {})}

        load = asyncio.run(run())
        load["server_rss_before_MB"], load["server_rss_after_MB"] = rss_before, _rss_mb(proc.pid)
        loop = httpx.get(base + "/api/loop", params={"seconds": min(seconds, 20.0)}).json()  # the load window
        ui = httpx.get(base + "/api/ui").json()
        peak_rss_mb = _peak_rss_mb(proc.pid)
        return {
            "seconds": seconds, "clients": clients, "request_rate_per_s": rate,
            "dashboard_browser": dashboard, "viser_scene_updates_per_s": ui.get("dashboard_fps"),
            "loop_period_p50_ms": loop["period_p50_ms"], "loop_period_p99_ms": loop["period_p99_ms"],
            "loop_period_max_ms": loop["period_max_ms"], "loop_step_p99_us": loop["step_p99_us"],
            "late_ticks": loop["late_ticks"] - before[0], "ticks": loop["ticks"] - before[1],
            "server_peak_rss_MB": peak_rss_mb,
            **load,
        }
    finally:
        if browser is not None:
            browser.close()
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
        f"  late ticks {r['late_ticks']} of {r['ticks']}; server peak memory {r['server_peak_rss_MB']} MB",
        f"  HTTP latency p50 {r['http_latency_p50_ms']} ms, p99 {r['http_latency_p99_ms']} ms, status {r['http_status']}",
    ]
    fps = r["ws_frames_per_s"]
    if len(fps) > 6:
        lines.append(f"  WebSocket clients: {len(fps)}, frames/s min {min(fps)}, max {max(fps)}")
    else:
        for i, (f, tps) in enumerate(zip(fps, r["ws_distinct_ticks_per_s"], strict=True)):
            lines.append(f"  WebSocket client {i}: {f} frames/s ({tps} distinct ticks/s)")
    if r.get("slow_client"):
        lines.append(f"  a client that stopped reading for 10 s: dropped by the server: "
                     f"{r['slow_client'].get('dropped_by_server')}")
    lines.append(f"  server memory {r.get('server_rss_before_MB')} MB before, {r.get('server_rss_after_MB')} MB after")
    if r.get("dashboard_browser"):
        lines.append(f"  dashboard open in headless Chromium: viser scene updates {r['viser_scene_updates_per_s']}/s")
    if r.get("soak_windows") is not None:
        lines.append(f"  soak: loop period p50 {r['soak_period_p50_ms']} ms, worst 10 s p99 {r['soak_period_p99_ms']} ms, "
                     f"max {r['soak_period_max_ms']} ms; ticks over 20 ms {r['soak_ticks_over_20ms']}; "
                     f"memory {r['server_rss_before_MB']} -> {r['server_rss_after_MB']} MB; "
                     f"errors {r['soak_error_count']}{': ' + '; '.join(r['soak_errors']) if r['soak_errors'] else ''}")
        lines.append(f"  CPU time the hypervisor gave elsewhere (steal): {r['soak_steal_percent']} % over the soak, "
                     f"{r['soak_steal_percent_max_window']} % in its worst 10 s; the window with the worst p99: "
                     f"{r['soak_worst_window']}")
        lines.append(f"  server memory after the first minute {r['soak_rss_MB_after_60s']} MB, at the end "
                     f"{r['server_rss_after_MB']} MB")
        lines.append(f"  in the {r['soak_quiet_windows']} quiet 10 s windows (steal under {QUIET_STEAL_PERCENT:g} %): "
                     f"{r['soak_quiet_ticks_over_20ms']} ticks over 20 ms, max period {r['soak_quiet_period_max_ms']} ms")
        causes = ", ".join(f"{k} {v}" for k, v in sorted(r["soak_stall_causes"].items(), key=lambda kv: -kv[1]))
        lines.append(f"  the control thread's scheduling: {r.get('soak_loop_scheduling')}")
        lines.append(f"  periods over 15 ms by cause: {causes or 'none'}")
        for s in sorted(r["soak_stalls"], key=lambda s: -s["period_ms"])[:5]:
            lines.append(f"    {s['period_ms']} ms: {s['cause']} (step {s['step_ms']}, publish {s['publish_ms']}, "
                         f"wake-up {s['wake_late_ms']} late, commands {s['drain_ms']}, gc {s['gc_ms']} "
                         f"gen {list(s['gc_generations'])}, faults {s['minor_faults']}/{s['major_faults']}, "
                         f"preempted {s['involuntary_switches']}, waited {s.get('voluntary_switches')})")
            for other in s.get("others", [])[:6]:
                lines.append(f"      {other}")
        imports = [s for s in r["soak_stalls"] if s.get("modules")]
        for s in imports[:5]:
            lines.append(f"    {s['period_ms']} ms with {s['modules_imported']} module(s) imported: {', '.join(s['modules'])}")
    return "\n".join(lines)


def wire_time_ms(n_bytes: int, baudrate: int) -> float:
    """The least time ``n_bytes`` take on the wire: 10 bits a byte (start, 8 data, stop)."""
    return n_bytes * 10 / baudrate * 1000.0


def bench_bus(config: RobotConfig, *, cycles: int = 500, latency_timer_ms: float = 4.0) -> dict:
    """Bus cycle time (sync write + fast sync read + IMU read) on the virtual robot, in its own process."""
    cmd = [sys.executable, "-m", "app.cli", "virtual-robot", "--robot-config", str(config.config_path),
           "--model", str(config.model_path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stdin is not None and proc.stdout is not None
    try:
        proc.stdout.readline()
        device = proc.stdout.readline().strip()
        dx = replace(dynamixel_config(config, port=device), latency_timer_ms=latency_timer_ms)
        backend = DynamixelBackend(config, dx)
        try:
            obs = backend.reset()
            backend.arm()
            times = []
            for _ in range(cycles):
                t0 = time.perf_counter()
                obs = backend.step(Command(q_target=obs.q))
                times.append((time.perf_counter() - t0) * 1000)
                time.sleep(max(0.0, config.control_period_s - (time.perf_counter() - t0)))
            stats = backend.status()
        finally:
            backend.close()
    finally:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        proc.wait(timeout=10)
    n_bytes = stats["bytes_per_cycle"]
    return {
        "robot": config.name, "servos": len(dx.servos), "imu": dx.imu is not None, "cycles": cycles,
        "bytes_per_cycle": n_bytes, "cycle_p50_ms": round(float(np.percentile(times, 50)), 3),
        "cycle_p99_ms": round(float(np.percentile(times, 99)), 3), "failed_cycles": stats["failed_cycles"],
        "retries": stats["retries"],
        "wire_minimum_ms": {f"{b // 1_000_000} Mbps": round(wire_time_ms(n_bytes, b), 3)
                            for b in (1_000_000, 2_000_000, 4_000_000)},
    }


def format_bus(r: dict) -> str:
    wire = ", ".join(f"{k}: {v} ms" for k, v in r["wire_minimum_ms"].items())
    return (f"{r['robot']} on the virtual bus: {r['servos']} servos{' + IMU' if r['imu'] else ''}, "
            f"{r['bytes_per_cycle']} bytes per cycle (sync write + fast sync read + IMU read)\n"
            f"  cycle p50 {r['cycle_p50_ms']} ms, p99 {r['cycle_p99_ms']} ms over {r['cycles']} cycles "
            f"({r['failed_cycles']} failed, {r['retries']} retries)\n"
            f"  wire-time minimum: {wire}")
