"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright.

The server runs as a user runs it (``pushlab serve`` with the viser dashboard); the
page at / embeds the viser view. Screenshots land in ``artifacts/``.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from support import REPO, start_server, stop, wait_until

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
    viser.get_by_role("button", name="switch backend").wait_for(timeout=60_000)
    page.get_by_role("slider", name="sagittal hip kp", exact=True).wait_for(timeout=30_000)
    page.wait_for_timeout(1500)
    # Headless Chromium renders WebGL in software; viser says so in a notification. Close it.
    # Close the first one while any is left: the list shrinks as each closes (closing the i-th
    # of a list counted once waited 30 s for an index that was gone), and one may close itself.
    close = viser.locator(".mantine-Notification-closeButton")
    for _ in range(10):
        if close.count() == 0:
            break
        with contextlib.suppress(playwright_api.Error):
            close.first.click(timeout=5_000)
    page.errors = errors
    return page


def _pixels(png: bytes):
    img = Image.open(io.BytesIO(png)).convert("RGB")
    return img, len(set(img.get_flattened_data()))


def _roles(page, role: str, name: str) -> int:
    """How many controls of this role and accessible name the page has, its viser frame included."""
    return (page.get_by_role(role, name=name, exact=True).count()
            + page.frame_locator("#viser").get_by_role(role, name=name, exact=True).count())


def _status(page) -> str:
    return page.get_by_role("status", name="robot status").inner_text()


def test_page_loads_without_console_errors(page):
    assert page.title() == "pushlab"
    page.wait_for_timeout(2000)
    assert page.errors == []
    assert _status(page) in ("standing", "recovering")
    assert page.locator("a[href='/docs']").count() == 1


def test_each_control_is_on_the_page_once(page):
    """One UI: the page's controls and the viser panel's together hold each control once."""
    for role, name in (("button", "E-STOP"), ("button", "push forward"), ("button", "reset"),
                       ("button", "push back"), ("button", "start a 4 s trial"),
                       ("slider", "sagittal ankle kp"), ("slider", "lateral hip kd")):
        assert _roles(page, role, name) == 1, (role, name)
    assert page.frame_locator("#viser").get_by_role("button", name="switch backend").count() == 1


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


def test_software_webgl_caps_the_3d_view_and_says_so(page):
    """Headless Chromium draws WebGL with SwiftShader: the page says so, caps the 3D view's frames
    (they share its main thread with the sliders), and lets the user lift the cap."""
    assert "SwiftShader" in page.evaluate("() => window.pushlab.webglRenderer")
    box = page.get_by_role("checkbox", name="3D view at 5 frames/s (WebGL in software)")
    assert box.is_visible() and box.is_checked()
    assert page.evaluate("() => window.pushlab.view3dFps") == 5
    assert page.evaluate("() => !!document.getElementById('viser').contentWindow.__pushlabRaf")
    box.uncheck()
    assert page.evaluate("() => window.pushlab.view3dFps") is None
    box.check()
    assert page.evaluate("() => window.pushlab.view3dFps") == 5


def _gain(server: str, key: str, field: str) -> float:
    return httpx.get(server + "/api/gains").json()["gains"][key][field]


def test_a_slider_move_reaches_the_api(page, server):
    """Found by its accessible name, moved with the keyboard as a user would; the change is at
    ``GET /api/gains`` soon after (the latency is printed: the target is 200 ms)."""
    slider = page.get_by_role("slider", name="sagittal hip kp", exact=True)
    before = _gain(server, "sagittal.hip", "kp")
    slider.focus()
    for _ in range(4):
        page.keyboard.press("ArrowRight")  # warm: the first presses of a fresh page are slow
    page.wait_for_timeout(500)
    before = _gain(server, "sagittal.hip", "kp")
    with httpx.Client(base_url=server) as c:  # one connection: a new client per poll costs 30 ms
        t0 = time.monotonic()
        page.keyboard.press("PageUp")  # one move of a tenth of the range
        after = before
        while time.monotonic() - t0 < 5.0 and after <= before:
            after = c.get("/api/gains").json()["gains"]["sagittal.hip"]["kp"]
            time.sleep(0.005)
    page.wait_for_timeout(300)
    in_page = page.evaluate("() => window.pushlab.gainLatencyMs")
    print(f"slider -> GET /api/gains: {1000 * (time.monotonic() - t0):.0f} ms from the test's key press; "
          f"in the page, from the input event to the PATCH answered: {[round(v) for v in in_page[-5:]]} ms")
    assert after > before and in_page
    page.wait_for_timeout(300)  # the last key press's request
    assert float(slider.input_value()) == pytest.approx(_gain(server, "sagittal.hip", "kp"), rel=1e-6)


def test_an_api_change_moves_the_slider(page, server):
    slider = page.get_by_role("slider", name="sagittal hip kd", exact=True)
    handle = slider.element_handle()
    t_start = page.evaluate("() => performance.now()")
    page.evaluate("""(el) => { window.__moved = null;
        const watch = () => { if (Math.abs(Number(el.value) - 2.5) < 1e-9) window.__moved = performance.now();
                              else requestAnimationFrame(watch); };
        watch(); }""", handle)
    assert httpx.patch(server + "/api/gains", json={"sagittal.hip": {"kd": 2.5}}).status_code == 200
    page.wait_for_function("() => window.__moved !== null", timeout=10_000)
    print(f"PATCH /api/gains -> slider moved after {page.evaluate('() => window.__moved') - t_start:.0f} ms")
    assert float(slider.input_value()) == pytest.approx(2.5)
    httpx.patch(server + "/api/gains", json={"sagittal.hip": {"kd": 0.75}})


def _drawn(page, axis: str) -> dict:
    return page.evaluate(f"() => window.pushlab.plots['{axis}'].drawn")


def test_after_a_minute_a_push_draws_inside_the_plot(page, server):
    """At any simulation time: past 60 s, a push draws curves whose points (read from what the
    page drew) lie in the plot's x-range, and the CP curve moves forward with the push."""
    t = httpx.get(server + "/api/state").json()["time"]
    deadline = time.monotonic() + 180
    while t < 60.0 and time.monotonic() < deadline:
        time.sleep(1.0)
        t = httpx.get(server + "/api/state").json()["time"]
    assert t >= 60.0, f"the simulation reached only {t} s"
    before = _drawn(page, "x")
    x0 = max(v for _, v in before["series"]["cp_est"][-20:])
    page.get_by_role("spinbutton", name="push impulse [N·s]").fill("1.0")
    page.get_by_role("button", name="push forward", exact=True).click()
    page.wait_for_function(f"() => {{ const d = window.pushlab.plots.x.drawn;"
                           f" return d && d.series.cp_est.some(([t, v]) => v > {x0} + 0.01); }}", timeout=15_000)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-mid-recovery.png"))
    for axis in ("x", "y"):
        d = _drawn(page, axis)
        assert d["xmin"] >= t - 10 and d["xmax"] - d["xmin"] == pytest.approx(5.0)
        for key, points in d["series"].items():
            if key == "cp_true" and not points:
                continue
            assert len(points) > 50, (axis, key)
            assert all(d["xmin"] <= pt <= d["xmax"] for pt, _ in points), (axis, key)
    legend = page.locator("#legend-x").inner_text()
    assert "CP est" in legend and "CoP" in legend and "CMP est" in legend and "–" not in legend.split("CP est")[1][:12]
    assert (ARTIFACTS / "dashboard-mid-recovery.png").stat().st_size > 10_000


def test_plots_draw_again_after_a_reset(page, server):
    httpx.post(server + "/api/reset").raise_for_status()
    page.wait_for_function("() => { const d = window.pushlab.plots.x.drawn;"
                           " return d && d.xmax < 5 && d.series.cp_est.length > 20; }", timeout=15_000)
    d = _drawn(page, "x")
    assert all(d["xmin"] <= pt <= d["xmax"] for pt, _ in d["series"]["cp_est"])


def _in_view(camera: dict, point: list[float]) -> bool:
    """Whether a point is inside a camera's vertical field of view (a cone around its axis)."""
    import numpy as np

    pos, look = np.array(camera["position"]), np.array(camera["look_at"])
    axis, to = look - pos, np.array(point) - pos
    cos = float(axis @ to / (np.linalg.norm(axis) * np.linalg.norm(to)))
    return cos > np.cos(0.5 * camera["fov_rad"])


def test_a_fall_shows_fell_its_message_and_the_robot_stays_in_view(page, server):
    httpx.post(server + "/api/reset").raise_for_status()
    page.wait_for_timeout(1000)
    standing_com_height = httpx.get(server + "/api/state").json()["com"][2]
    assert httpx.post(server + "/api/push", json={"impulse_Ns": 8.0, "direction_deg": 0}).status_code == 200
    page.wait_for_function("() => document.querySelector('#status').dataset.state === 'fell'", timeout=15_000)
    page.wait_for_function("() => document.querySelector('#status').innerText.includes('fell: the robot fell')",
                           timeout=5_000)
    assert "recovery stopped" in _status(page)
    # The robot lies where it fell; the camera follows it (within 0.2 s when the browser has the
    # CPU; the camera is what the browser reports, so a browser starved beside two CPU-bound
    # processes takes longer). The robot must come into view and stay there.
    deadline = time.monotonic() + 20.0
    while True:
        com = httpx.get(server + "/api/state").json()["com"]
        cameras = httpx.get(server + "/api/ui").json()["cameras"]
        if cameras and all(_in_view(c, com) for c in cameras):
            break
        assert time.monotonic() < deadline, (cameras, com)
        page.wait_for_timeout(200)
    page.wait_for_timeout(1000)
    com = httpx.get(server + "/api/state").json()["com"]
    cameras = httpx.get(server + "/api/ui").json()["cameras"]
    assert cameras and all(_in_view(c, com) for c in cameras), (cameras, com)
    # and each looks at the robot, not past it: the follow keeps the CoM within 0.4 of the standing
    # CoM height of where a camera looks (0.5 here: the CoM is read a moment after the camera)
    assert all(math.dist(c["look_at"][:2], com[:2]) < 0.5 * standing_com_height for c in cameras), (cameras, com)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-fell.png"))
    httpx.post(server + "/api/reset").raise_for_status()
    page.wait_for_function("() => document.querySelector('#status').dataset.state !== 'fell'", timeout=10_000)


def test_an_engaged_e_stop_survives_a_backend_switch(page, server):
    page.get_by_role("button", name="E-STOP", exact=True).click()
    page.wait_for_function("() => document.querySelector('#status').dataset.state === 'estop'", timeout=10_000)
    assert page.get_by_role("button", name="release e-stop", exact=True).count() == 1
    try:
        r = httpx.post(server + "/api/backend", json={"backend": "mujoco"}, timeout=30)
        assert r.status_code == 200, r.text
        page.wait_for_timeout(1500)
        assert httpx.get(server + "/api/state").json()["estop"]
        assert page.locator("#status").get_attribute("data-state") == "estop"
        assert "e-stop" in page.locator("#events").inner_text()
    finally:
        page.get_by_role("button", name="release e-stop", exact=True).click()
    page.wait_for_function("() => document.querySelector('#status').dataset.state !== 'estop'", timeout=10_000)


def test_a_failed_action_shows_its_error(page, server):
    page.get_by_role("spinbutton", name="push impulse [N·s]").fill("-3")
    page.get_by_role("button", name="push back", exact=True).click()
    alert = page.get_by_role("alert")
    alert.filter(has_text="422").wait_for(timeout=10_000)
    assert "impulse" in alert.inner_text()
    page.get_by_role("spinbutton", name="push impulse [N·s]").fill("1.0")
    # Chromium logs the refused request itself; that one is expected, and nothing else.
    assert all("422" in e for e in page.errors), page.errors
    page.errors.clear()


def test_a_lost_bus_shows_halted_with_its_error(page, server):
    """The virtual Dynamixel robot, then its bus gone: the page says "halted" and why (the time
    from the loss to the page is printed: the target is 1 s)."""
    vr = subprocess.Popen([sys.executable, "-m", "app.cli", "virtual-robot"], stdin=subprocess.PIPE, start_new_session=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    try:
        vr.stdout.readline()
        device = vr.stdout.readline().strip()
        assert device.startswith("/dev/"), device
        r = httpx.post(server + "/api/backend", json={"backend": "dynamixel", "device": device}, timeout=60)
        assert r.status_code == 200, r.text
        page.wait_for_function("() => document.querySelector('#status').dataset.state === 'disarmed'",
                               timeout=15_000)
        page.evaluate("""() => { window.__halted = null; const st = document.querySelector('#status');
            const watch = () => { if (st.dataset.state === 'halted') window.__halted = performance.now();
                                  else requestAnimationFrame(watch); };
            window.__lost = performance.now(); watch(); }""")
        vr.kill()
        try:
            page.wait_for_function("() => window.__halted !== null", timeout=20_000)
        except Exception:
            raise AssertionError(f"page: {_status(page)!r}; server: "
                                 f"{ {k: v for k, v in httpx.get(server + '/api/state').json().items() if k in ('status', 'error', 'backend', 'armed', 'estop', 'fallen', 'time')} }") from None
        print(f"bus lost -> 'halted' on the page after {page.evaluate('() => window.__halted - window.__lost'):.0f} ms")
        text = _status(page)
        assert text.startswith("halted: ") and len(text) > len("halted: ") + 5, text
    finally:
        if vr.poll() is None:
            vr.kill()
        vr.wait(timeout=10)
        httpx.post(server + "/api/backend", json={"backend": "mujoco"}, timeout=60)
    page.wait_for_function("() => ['standing', 'recovering'].includes(document.querySelector('#status').dataset.state)",
                           timeout=20_000)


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


def test_the_plant_panel_shows_the_identified_plant_and_switches_the_simulation(page, server):
    """An identified plant, as ``pushlab identify --json`` prints it, appears beside the robot:
    each fitted value against the model's and its fit's error. The panel's switch runs the
    live simulation on it (the API sees it), and a switch back over the API moves the panel."""
    from backends.mujoco_backend import build_model
    from backends.plant import random_plant
    from controller.config import load_robot_config

    config = load_robot_config(REPO / "robots" / "surena_mini" / "robot.toml")
    drawn = random_plant(config, build_model(config, shared=True), 3)
    k = drawn.servo["sagittal.ankle"].stiffness_Nm_per_rad
    b = drawn.servo["sagittal.ankle"].damping_Nms_per_rad
    body = {"plant": drawn.to_dict(), "identified": ["servo.*.stiffness_Nm_per_rad", "servo.*.damping_Nms_per_rad",
                                                      "torso.mass_kg"],
            "fit": {"step sagittal.ankle": {"stiffness_Nm_per_rad": k, "rms_error_deg": 0.123},
                    "sway sagittal.ankle": {"damping_Nms_per_rad": b, "wire_rate_Nms_per_rad": 0.5,
                                            "replay_rate_Nms_per_rad": 0.51},
                    "lean": {"torso_mass_kg": drawn.torso_mass_kg, "rms_error_Nm": 0.0042}}}
    assert httpx.put(server + "/api/plant", json=body, timeout=10).status_code == 200
    viser = page.frame_locator("#viser")
    table = viser.get_by_text("simulation runs", exact=False)
    table.wait_for(timeout=10_000)
    panel = viser.locator("table").filter(has_text="sagittal.ankle k")
    panel.wait_for(timeout=10_000)
    text = panel.inner_text()
    assert f"{k:.3g} (" in text and "0.12°" in text and "0.004 N·m" in text, text
    assert "sagittal.ankle b" in text and f"{b:.3g} (" in text and "2.0% of its rate" in text, text  # its damping
    assert "torso mass" in text and "head_pan" not in text  # only what was fitted
    try:
        viser.get_by_role("combobox", name="simulate").click()
        viser.get_by_role("option", name="identified").click()
        viser.get_by_role("button", name="switch simulation").click()
        wait_until(lambda: httpx.get(server + "/api/plant", timeout=5).json()["simulation"] == "identified",
                   timeout=20)
        page.wait_for_function("() => document.querySelector('#status').dataset.state !== 'halted'", timeout=10_000)
        viser.get_by_text("identified simulation runs", exact=False).wait_for(timeout=10_000)
        viser.get_by_text("Plant (simulation)").scroll_into_view_if_needed()
        page.screenshot(path=str(ARTIFACTS / "dashboard-plant.png"))
        assert httpx.post(server + "/api/simulation", json={"plant": "nominal"}, timeout=30).status_code == 200
        combo = viser.get_by_role("combobox", name="simulate")
        wait_until(lambda: combo.input_value() == "nominal", timeout=10)
        viser.get_by_text("nominal simulation runs", exact=False).wait_for(timeout=10_000)
    finally:
        httpx.post(server + "/api/simulation", json={"plant": "nominal"}, timeout=30)


def test_a_backend_picked_in_the_panel_stays_picked_until_switched(page, server):
    """The dropdown follows a switch made elsewhere, and leaves a user's pick alone (it used to
    put the running backend back on the next frame, so no other could be picked)."""
    viser = page.frame_locator("#viser")
    combo = viser.get_by_role("combobox", name="backend")
    try:
        combo.click()
        viser.get_by_role("option", name="dynamixel").click()
        page.wait_for_timeout(1000)  # some thirty frames of the dashboard's update thread
        assert combo.input_value() == "dynamixel"
        assert httpx.get(server + "/api/backend", timeout=5).json()["backend"] == "mujoco"  # picked, not switched
    finally:
        combo.click()
        viser.get_by_role("option", name="mujoco").click()
