"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright.

The server runs as a user runs it (``pushlab serve`` with the viser dashboard); the
page at / embeds the viser view. Screenshots land in ``artifacts/``.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from support import REPO, start_server, stop

ARTIFACTS = REPO / "artifacts"
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--use-gl=angle",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

pytestmark = pytest.mark.browser

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError(f"{CHROMIUM} is missing: .ci/run installs Debian's chromium for these tests")
    pytest.skip(f"{CHROMIUM} not installed (apt-get install -y chromium)", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")
Image = pytest.importorskip("PIL.Image")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("data")


@pytest.fixture(scope="module")
def server(data_dir):
    proc, base = start_server(data_dir, ui=True)
    yield base
    stop(proc)


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(browser, server):
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server + "/")
    viser = page.frame_locator("#viser")
    viser.get_by_text("hip kp", exact=True).first.wait_for(timeout=30_000)
    page.wait_for_timeout(1500)
    # Headless Chromium renders WebGL in software; viser says so in a notification. Close it.
    close = viser.locator(".mantine-Notification-closeButton")
    for i in range(close.count()):
        close.nth(i).click()
    page.errors = errors
    return page


def _pixels(png: bytes):
    img = Image.open(io.BytesIO(png)).convert("RGB")
    return img, len(set(img.get_flattened_data()))


def _slider(viser, label: str):
    row = viser.locator(f"div:has(> div > p > label:text-is('{label}'))").first
    return row.locator("[role=slider]").first


def test_page_loads_without_console_errors(page):
    assert page.title() == "pushlab"
    page.wait_for_timeout(2000)
    assert page.errors == []
    assert page.locator("#status").inner_text() in ("standing", "recovering")
    assert page.locator("a[href='/docs']").count() == 1


def test_the_dashboard_streams_scene_updates(page, server):
    """The scene keeps updating while a browser is connected. Its rate (30 Hz nominal) is a
    speed target, measured by ``pushlab bench`` (``viser_scene_updates_per_s``), not asserted
    here: under load on 2 cores it dipped below 25 in one run of five."""
    rates = []
    for _ in range(3):
        page.wait_for_timeout(500)
        rates.append(httpx.get(server + "/api/ui").json()["dashboard_fps"])
    print(f"viser scene updates per second: {rates}")
    assert all(r is not None and r > 0 for r in rates), rates


def test_3d_canvas_is_drawn(page):
    canvas = page.frame_locator("#viser").locator("canvas").first
    canvas.wait_for()
    page.wait_for_timeout(1000)
    img, colours = _pixels(canvas.screenshot())
    assert img.width > 200 and img.height > 200
    assert colours > 50, "the 3D view is a flat colour"


def test_dragging_a_slider_changes_the_gains(page, server):
    viser = page.frame_locator("#viser")
    viser.get_by_role("tab", name="Tune").click()
    before = httpx.get(server + "/api/gains").json()["gains"]["sagittal.hip"]["kp"]
    thumb = _slider(viser, "hip kp")
    box = thumb.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] / 2 + 40, box["y"] + box["height"] / 2, steps=5)
    page.mouse.up()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        after = httpx.get(server + "/api/gains").json()["gains"]["sagittal.hip"]["kp"]
        if after != before:
            break
        time.sleep(0.02)
    print(f"slider -> GET /api/gains in {1000 * (time.monotonic() - t0):.0f} ms")
    assert after > before


def test_an_api_change_moves_the_slider(page, server):
    viser = page.frame_locator("#viser")
    thumb = _slider(viser, "hip kd")
    handle = thumb.element_handle()
    frame = handle.owner_frame()
    # Watch the slider from inside the page, so the time measured is the page's, not polling's.
    frame.evaluate("""(el) => { window.__moved = null; const t0 = performance.now();
        new MutationObserver(() => { if (el.getAttribute('aria-valuenow') === '2.5' && window.__moved === null)
            window.__moved = performance.now(); }).observe(el, {attributes: true});
        window.__t0 = t0; }""", handle)
    t_start = frame.evaluate("() => performance.now()")
    r = httpx.patch(server + "/api/gains", json={"sagittal.hip": {"kd": 2.5}})
    assert r.status_code == 200
    frame.wait_for_function("() => window.__moved !== null", timeout=3000)
    print(f"PATCH /api/gains -> slider moved in the page after {frame.evaluate('() => window.__moved') - t_start:.0f} ms")
    assert thumb.get_attribute("aria-valuenow") == "2.5"
    httpx.patch(server + "/api/gains", json={"sagittal.hip": {"kd": 0.75}})


def test_push_button_moves_the_cp_in_state_and_plots(page, server):
    httpx.post(server + "/api/reset")
    viser = page.frame_locator("#viser")
    viser.get_by_role("tab", name="Push").click()
    plot = viser.locator(".uplot").first
    plot.wait_for()
    page.wait_for_timeout(1500)
    plot_before = plot.screenshot()
    x0 = httpx.get(server + "/api/state").json()["cp_est"][0]
    # Poll /api/state from before the click: a software-rendered page can take seconds to
    # deliver the click, and the CP excursion lasts a fraction of a second.
    seen: list[float] = []
    stop = threading.Event()

    def poll() -> None:
        with httpx.Client(base_url=server) as c:
            while not stop.is_set():
                seen.append(c.get("/api/state").json()["cp_est"][0])
                time.sleep(0.02)

    poller = threading.Thread(target=poll)
    poller.start()
    try:
        viser.get_by_role("button", name="forward", exact=True).click()
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline and (not seen or max(seen) < x0 + 0.005):
            time.sleep(0.02)
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard-mid-recovery.png"))
        time.sleep(0.5)
    finally:
        stop.set()
        poller.join()
    assert max(seen) > x0 + 0.01, "the CP did not move forward in /api/state"
    page.wait_for_timeout(500)
    assert plot.screenshot() != plot_before, "the plot did not change"
    assert (ARTIFACTS / "dashboard-mid-recovery.png").stat().st_size > 10_000


def test_recovery_map_and_tuning_progress_on_the_page(page, server, data_dir):
    # A real (tiny) tuning study in the server's data dir, as `pushlab tune` makes it.
    out = subprocess.run([sys.executable, "-m", "app.cli", "tune", "--robot", "surena_mini", "--trials", "3",
                          "--seconds", "2", "--data-dir", str(data_dir)],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr
    study = page.locator("#tuning .study")
    # The panel polls every 5 s: it may first show the study while it was still running.
    page.wait_for_function("(document.querySelector('#tuning .study') || {}).innerText?.includes('3 trials done')",
                           timeout=20_000)
    text = study.first.inner_text()
    assert "surena_mini-gains" in text and "3 trials done" in text and "tuned-surena_mini-gains" in text
    assert study.first.locator("svg polyline").count() == 1  # best-so-far curve
    page.click("#map-run")
    page.wait_for_function("document.querySelectorAll('#recovery-map td.cell').length === 24", timeout=120_000)
    ok = page.locator("#recovery-map td.cell.ok").count()
    bad = page.locator("#recovery-map td.cell.bad").count()
    assert ok + bad == 24 and ok >= 8 and bad >= 4  # small pushes recovered, big ones not
    assert "recovered" in page.locator("#map-note").inner_text()
    assert page.errors == []
