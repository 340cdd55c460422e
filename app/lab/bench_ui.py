"""``pushlab bench ui``: how soon a slider moved in the dashboard reaches the API.

The server runs as ``pushlab serve`` does, with the dashboard; Debian's Chromium opens the page
headless, as a user's browser would (normal priority). A slider is moved with the keyboard,
``presses`` times, and two times are kept per move:

- **key -> GET**: from the test's key press until ``GET /api/gains`` (one kept-alive connection,
  polled every 5 ms) shows the new value: what a script watching the API sees;
- **input -> answered**: in the page, from the slider's ``input`` event to the answer of its
  ``PATCH``, which comes once the control loop runs the new gains.

Where the browser draws WebGL in software (SwiftShader here) the page caps the 3D view's frames
(``static/app.js``); the moves are measured with the cap and without it, in the same run.
"""

from __future__ import annotations

import tempfile
import time

import httpx
import numpy as np

from app.lab.bench import CHROMIUM, CHROMIUM_ARGS
from app.lab.serving import start_server, stop_server

SLIDER = "sagittal hip kp"
KEY = "sagittal.hip"


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=float)
    return {"p50_ms": round(float(np.median(a)), 1), "p90_ms": round(float(np.percentile(a, 90)), 1),
            "max_ms": round(float(a.max()), 1), "n": len(values)}


def _moves(page, client: httpx.Client, presses: int) -> dict:
    slider = page.get_by_role("slider", name=SLIDER, exact=True)
    slider.focus()
    first = len(page.evaluate("() => window.pushlab.gainLatencyMs"))
    key_to_get = []
    for k in range(presses):
        before = client.get("/api/gains").json()["gains"][KEY]["kp"]
        t0 = time.monotonic()
        page.keyboard.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")
        after = before
        while after == before and time.monotonic() - t0 < 10.0:
            time.sleep(0.005)
            after = client.get("/api/gains").json()["gains"][KEY]["kp"]
        key_to_get.append(1000.0 * (time.monotonic() - t0))
        page.wait_for_timeout(300)
    in_page = page.evaluate("() => window.pushlab.gainLatencyMs")[first:]
    gap = page.evaluate("""async () => { const r = []; let last = performance.now();
        for (let i = 0; i < 60; i++) { await new Promise((res) => setTimeout(res, 0));
          const n = performance.now(); r.push(n - last); last = n; } return r; }""")
    return {"key_to_get": _stats(key_to_get), "input_to_answered": _stats(in_page),
            "main_thread_gap": _stats(gap)}


def bench_ui(robot_args: list[str] | None = None, presses: int = 20) -> dict:
    """Slider moves with the 3D view as the page loads it, then with its frame cap lifted."""
    from playwright.sync_api import sync_playwright

    proc, base = start_server(tempfile.mkdtemp(prefix="pushlab-bench-ui-"), *(robot_args or []), ui=True)
    try:
        with sync_playwright() as pw, httpx.Client(base_url=base) as client:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            page.goto(base + "/")
            page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=60_000)
            page.get_by_role("slider", name=SLIDER, exact=True).wait_for(timeout=30_000)
            page.wait_for_timeout(3000)
            renderer = page.evaluate("() => window.pushlab.webglRenderer || null")
            cap = page.evaluate("() => window.pushlab.view3dFps")
            out: dict = {"webgl_renderer": renderer, "presses": presses, "view_fps_cap": cap}
            if cap:
                out["capped"] = _moves(page, client, presses)
                page.evaluate("() => { window.pushlab.view3dFps = null; }")
                page.wait_for_timeout(2000)
            out["full_rate"] = _moves(page, client, presses)
            browser.close()
            return out
    finally:
        stop_server(proc)


def format_ui(r: dict) -> str:
    lines = [f"dashboard slider -> API, {r['presses']} key presses each (WebGL: {r['webgl_renderer']})"]
    for mode, label in (("capped", f"3D view capped at {r['view_fps_cap']} frames/s"), ("full_rate", "3D view at full rate")):
        if mode not in r:
            continue
        m = r[mode]
        lines.append(f"  {label}: key -> GET p50 {m['key_to_get']['p50_ms']} ms, p90 {m['key_to_get']['p90_ms']} ms, "
                     f"max {m['key_to_get']['max_ms']} ms; input -> PATCH answered p50 "
                     f"{m['input_to_answered']['p50_ms']} ms, p90 {m['input_to_answered']['p90_ms']} ms; "
                     f"page main-thread gap p50 {m['main_thread_gap']['p50_ms']} ms")
    if "capped" in r:
        ratio = r["capped"]["input_to_answered"]["p50_ms"] / max(r["full_rate"]["input_to_answered"]["p50_ms"], 1e-9)
        lines.append(f"  capped / full rate, input -> answered p50: {ratio:.2f}")
    return "\n".join(lines)
