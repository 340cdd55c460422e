"""The HTTP API with FastAPI's TestClient, over a real runtime on the MuJoCo backend."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from support import may_run_real_time, wait_until

from app.server.app import create_app
from app.server.runtime import Runtime
from app.server.settings import Settings
from app.server.timing import RateLimiter
from app.server.trials import TrialBook
from backends.mujoco_backend import MuJoCoBackend


def make_runtime(config, data_dir=None) -> Runtime:
    return Runtime(config, lambda: MuJoCoBackend(config), trials=TrialBook(data_dir))


@pytest.fixture(scope="module")
def server(surena, tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    runtime = make_runtime(surena, data / "trials")
    runtime.start()
    app = create_app(Settings(data_dir=data), runtime)
    with TestClient(app) as client:
        yield client, runtime
    runtime.stop()


def test_rate_limiter_does_not_burst_after_a_late_tick():
    now = [0.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    lim = RateLimiter(0.01, clock=lambda: now[0], sleep=sleep)
    lim.sleep()
    assert now[0] == pytest.approx(0.01)
    now[0] += 0.035  # a tick that took 35 ms
    assert lim.sleep() == pytest.approx(0.025)
    assert lim.late_ticks == 1 and slept == [pytest.approx(0.01)]
    # The next tick is a full period after the late one, not a burst of catch-up ticks.
    lim.sleep()
    assert slept[-1] == pytest.approx(0.01)


def test_rate_limiter_with_a_lock_reserve_never_starts_a_tick_early():
    """With a reserve the limiter wakes early and waits out the rest holding the interpreter
    lock: on its own clock (injected, with sleeps that overrun as a busy machine's do) every
    tick starts at or after its deadline, on time ones one period apart, and a late one starts
    the schedule afresh instead of bursting."""
    import random

    rng = random.Random(1)
    now = [0.0]

    def sleep(dt: float) -> None:  # wakes up to 3 ms late
        now[0] += dt + rng.uniform(0.0, 0.003)

    def sleep_until(t: float) -> None:  # holds the lock: wakes on time, or at once if past
        now[0] = max(now[0], t)

    lim = RateLimiter(0.01, clock=lambda: now[0], sleep=sleep, reserve=0.002, sleep_until=sleep_until)
    assert lim.reserve == 0.002
    starts = []
    for k in range(200):
        if k % 50 == 49:
            now[0] += 0.015  # a tick whose work overran the period
        deadline = lim._next
        lateness = lim.sleep()
        starts.append(now[0])
        assert now[0] >= deadline - 1e-12, k  # never early
        assert lateness == pytest.approx(max(0.0, now[0] - deadline), abs=1e-12)  # and says how late
    # The four overruns are late ticks; the sleeps' jitter (under 1 ms past the 2 ms reserve) is not.
    assert lim.late_ticks == 4
    assert min(b - a for a, b in zip(starts, starts[1:], strict=False)) >= 0.01 - 0.001 - 1e-12  # no burst


def test_the_stall_recorder_names_what_filled_a_long_period():
    """Ticks on an injected clock: a period filled by publishing, one by a collection in another
    thread (the loop waits for the interpreter lock inside its wake-up), and on-time ones that
    are not kept."""
    from app.server.stalls import StallRecorder

    now = [0.0]
    rec = StallRecorder(threshold=0.015, clock=lambda: now[0])
    rec._thread_usage = lambda: (0, 0, 0, 0)  # the kernel's counters are not under test here

    def tick(step=0.001, publish=0.0005, wake_late=0.0, gc_at=None, gc_s=0.0, period=0.010):
        start = now[0]
        rec.tick_started(start, 0.0001)
        if gc_at is not None:
            now[0] = start + gc_at
            rec._on_gc("start", {"generation": 2})
            now[0] += gc_s
            rec._on_gc("stop", {"generation": 2, "collected": 0})
        rec.tick_done(step, publish, wake_late)
        now[0] = start + period

    for _ in range(5):
        tick()
    tick(publish=0.040, wake_late=0.031, period=0.045)  # a 40 ms publish
    for _ in range(3):
        tick()
    tick(wake_late=0.060, gc_at=0.004, gc_s=0.058, period=0.070)  # a gen-2 collection meanwhile
    tick()
    tick()
    # a module imported during a long control step (another thread held the interpreter lock)
    import importlib
    import sys

    fresh = next(m for m in ("colorsys", "netrc", "tabnanny", "sched", "shelve") if m not in sys.modules)
    rec.tick_started(now[0], 0.0001)
    importlib.import_module(fresh)
    rec.tick_done(0.030, 0.0005, 0.0)
    now[0] += 0.032
    tick()
    report = rec.report()
    assert report["causes"] == {"publishing": 1, "garbage collection": 1, "an import in another thread": 1}
    assert report["stalls"][-1]["modules_imported"] >= 1 and fresh in report["stalls"][-1]["modules"]
    first, second = report["stalls"][:2]
    assert first["period_ms"] == pytest.approx(45.0) and first["publish_ms"] == pytest.approx(40.0)
    assert list(second["gc_generations"]) == [2]
    assert second["gc_ms"] == pytest.approx(58.0)


def test_the_loop_collects_garbage_in_its_spare_time_only():
    """While the loop runs automatic collection is off; a due collection runs when a tick has
    spare time, waits when it has none, and runs anyway once far too much has piled up."""
    import gc

    from app.server.collector import LoopCollector

    enabled = gc.isenabled()
    collector = LoopCollector(min_slack=0.003)
    collector.start()
    try:
        assert not gc.isenabled()
        threshold = gc.get_threshold()[0]
        junk = [[] for _ in range(2 * threshold)]  # tracked containers: counts toward generation 0
        assert collector.due() is not None
        collector.spare_time(0.001)  # no spare time: it waits
        assert sum(collector.collections) == 0 and collector.due() is not None
        collector.spare_time(0.005)
        assert sum(collector.collections) == 1 and collector.due() is None
        junk += [[] for _ in range(11 * threshold)]
        collector.spare_time(0.0)  # ten thresholds piled up: it runs anyway
        assert sum(collector.collections) == 2
        del junk
    finally:
        collector.stop()
    assert gc.isenabled() == enabled



def test_the_control_thread_is_real_time_on_a_simulation_and_its_children_are_not(surena):
    """On the simulation the loop thread runs in SCHED_FIFO; a thread it starts (as it starts
    the trials' writer) runs in the ordinary class; a backend that busy-waits gets a nice value instead, and
    a runtime that is not paced in real time (tests, benchmarks) never gets the class."""
    import os
    import threading

    from app.server.timing import raise_thread_priority

    if not may_run_real_time():
        pytest.skip("this process may not use SCHED_FIFO (needs root or CAP_SYS_NICE)")
    seen: dict[str, object] = {}

    def loop() -> None:
        tid = threading.get_native_id()
        seen["got"] = raise_thread_priority(None, 10)  # no nice value: it would raise pytest's session too
        seen["policy"] = os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK
        child = threading.Thread(target=lambda: seen.update(child=os.sched_getscheduler(threading.get_native_id())))
        child.start()
        child.join()
        seen["busy"] = raise_thread_priority(None, 10, busy_waits=True)
        seen["policy_busy"] = os.sched_getscheduler(tid)

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    assert seen["got"] == "fifo 10" and seen["policy"] == os.SCHED_FIFO
    assert seen["child"] == os.SCHED_OTHER
    assert seen["busy"] == "as it was" and seen["policy_busy"] == os.SCHED_OTHER

    for realtime, expected in ((True, "fifo 10"), (False, "as it was")):
        runtime = Runtime(surena, lambda: MuJoCoBackend(surena), realtime=realtime, loop_rt_priority=10)
        runtime.start()  # returns once the loop thread has opened its backend and been scheduled
        try:
            assert runtime.timer.scheduling == expected
        finally:
            runtime.stop()

def test_health_robot_state(server):
    client, runtime = server
    assert client.get("/api/health").json()["status"] == "ok"
    robot = client.get("/api/robot").json()
    assert robot["name"] == "surena_mini" and len(robot["joints"]) == 23
    assert {g["key"] for g in robot["groups"]} >= {"sagittal.ankle", "sagittal.hip", "lateral.ankle"}
    assert len(robot["foot_polygon"]) == 4
    assert robot["capture_limits"]["directions"][0]["ankle_Ns"] == pytest.approx(1.43, rel=0.05)
    # The shipped profile steps forward only, and no --stepping file is loaded.
    assert robot["stepping"]["max_backward_m"] == 0.0 and robot["stepping"]["max_forward_m"] > 0.1
    assert robot["stepping"]["file"] is None and not robot["stepping"]["backward_profile"]
    assert robot["stepping"]["keyframed"] == {"forward": False, "backward": False}
    state = client.get("/api/state").json()
    for key in ("time", "com", "cp_est", "cp_true", "cp_ref", "cop", "cmp_est", "cmp_true", "support_polygon",
                "fallen", "controller_enabled", "strategies", "gains_version", "loop"):
        assert key in state
    assert state["loop"]["ticks"] > 0
    t0 = state["time"]
    wait_until(lambda: client.get("/api/state").json()["time"] > t0 + 0.05)


def test_gains_put_patch_versions_and_errors(server):
    client, runtime = server
    g = client.get("/api/gains").json()
    v0 = g["version"]
    assert g["bounds"]["sagittal.hip"]["kp"] == [0.0, 40.0]
    r = client.patch("/api/gains", json={"sagittal.hip": {"kp": 4.0}})
    assert r.status_code == 200 and r.json()["version"] == v0 + 1
    assert r.json()["gains"]["sagittal.hip"]["kp"] == 4.0
    # Out of bounds, unknown group, non-finite, wrong type: 422 naming the field; nothing changes.
    for body, loc in (({"sagittal.hip": {"kp": 1000}}, ["body", "sagittal.hip", "kp"]),
                      ({"sagittal.knee": {"kp": 1}}, ["body", "sagittal.knee"]),
                      ({"sagittal.hip": {"kd": "fast"}}, ["body", "sagittal.hip", "kd"]),
                      ({"sagittal.hip": {"kp": 2.0}, "lateral.hip": {"kp": -1}}, ["body", "lateral.hip", "kp"])):
        r = client.patch("/api/gains", json=body)
        assert r.status_code == 422, body
        assert any(d["loc"] == loc for d in r.json()["detail"]), r.json()
    r = client.request("PATCH", "/api/gains", content=b'{"sagittal.hip": {"kp": NaN}}',
                       headers={"content-type": "application/json"})
    assert r.status_code == 422
    after = client.get("/api/gains").json()
    assert after["version"] == v0 + 1 and after["gains"]["sagittal.hip"]["kp"] == 4.0
    # PUT needs the whole set.
    r = client.put("/api/gains", json={"sagittal.hip": {"kp": 1.0, "kd": 0.1}})
    assert r.status_code == 422
    whole = {k: {"kp": 1.0, "kd": 0.1} for k in after["gains"]}
    r = client.put("/api/gains", json=whole)
    assert r.status_code == 200 and r.json()["gains"] == whole
    log = client.get("/api/gains/log").json()
    assert [c["version"] for c in log][-2:] == [v0 + 1, v0 + 2]
    assert all("time" in c and "source" in c for c in log)
    wait_until(lambda: client.get("/api/state").json()["gains_version"] == v0 + 2)
    client.put("/api/gains", json=g["gains"])  # leave the defaults for the other tests


def test_push_moves_the_cp_and_bad_pushes_are_refused(server):
    client, runtime = server
    assert client.post("/api/reset").status_code == 200
    time.sleep(0.5)
    for body in ({}, {"impulse_Ns": 1, "force_N": 2}, {"impulse_Ns": -1}, {"impulse_Ns": 1, "duration_s": 0},
                 {"impulse_Ns": 1, "colour": "red"}, {"impulse_Ns": 1, "body": "tail"}):
        r = client.post("/api/push", json=body)
        assert r.status_code == 422, body
    x0 = client.get("/api/state").json()["cp_est"][0]
    r = client.post("/api/push", json={"impulse_Ns": 1.2, "direction_deg": 0})
    assert r.status_code == 200
    seen = []
    wait_until(lambda: seen.append(client.get("/api/state").json()["cp_est"][0]) or max(seen) > x0 + 0.01,
             timeout=2.0)


def test_controller_and_estop(server):
    client, runtime = server
    r = client.post("/api/controller", json={"enabled": True, "strategies": ["ankle"]})
    assert r.json() == {"enabled": True, "strategies": ["ankle"]}
    assert client.post("/api/controller", json={"strategies": ["knee"]}).status_code == 422
    wait_until(lambda: client.get("/api/state").json()["strategies"] == ["ankle"])
    client.post("/api/controller", json={"strategies": ["ankle", "hip", "arm"]})
    assert client.post("/api/estop").json() == {"estop": True}
    wait_until(lambda: client.get("/api/state").json()["estop"])
    assert client.post("/api/push", json={"impulse_Ns": 0.5}).status_code == 409
    assert client.post("/api/estop/release").json() == {"estop": False}
    wait_until(lambda: not client.get("/api/state").json()["estop"])


def test_an_engaged_estop_holds_through_a_reset_and_a_backend_switch(server):
    """The e-stop is the user's to release: a reset, or a switch to another backend, keeps it
    engaged (and the robot held); each of them, and the release, is an event."""
    client, runtime = server
    assert client.post("/api/estop").status_code == 200
    assert client.post("/api/reset").status_code == 200
    wait_until(lambda: client.get("/api/state").json()["estop"])
    assert client.post("/api/push", json={"impulse_Ns": 0.5}).status_code == 409
    assert client.post("/api/backend", json={"backend": "mujoco"}).status_code == 200
    state = wait_until(lambda: (s := client.get("/api/state").json())["backend"] == "mujoco" and s)
    assert state["estop"] and state["status"] == "e-stop"
    assert client.post("/api/estop/release").status_code == 200
    wait_until(lambda: not client.get("/api/state").json()["estop"])
    kinds = [e["kind"] for e in client.get("/api/events").json()]
    assert [k for k in kinds if k in ("estop", "reset", "backend", "estop_release")][-4:] == [
        "estop", "reset", "backend", "estop_release"], kinds
    messages = [e["message"] for e in client.get("/api/events").json()]
    assert sum("the e-stop stays engaged" in m for m in messages) >= 2


def test_strategy_priority_over_http(server):
    client, runtime = server
    assert client.get("/api/priority").json() == {"enabled": False, "start_m": 0.04, "full_m": 0.01}
    r = client.patch("/api/priority", json={"enabled": True, "start_m": 0.05})
    assert r.status_code == 200 and r.json()["enabled"] is True and r.json()["start_m"] == 0.05
    assert client.patch("/api/priority", json={"full_m": 0.06}).status_code == 422  # full must be < start
    assert client.request("PATCH", "/api/priority", content=b'{"start_m": Infinity}',
                          headers={"content-type": "application/json"}).status_code == 422
    assert client.get("/api/priority").json()["start_m"] == 0.05
    wait_until(lambda: "blend" in client.get("/api/state").json())
    assert client.patch("/api/priority", json={"enabled": False, "start_m": 0.04}).status_code == 200


def test_hardware_only_calls_are_refused_in_simulation(server):
    client, _ = server
    assert client.post("/api/arm").status_code == 409
    assert client.post("/api/disarm").status_code == 409
    assert client.put("/api/servo-gains", json={"sagittal.hip": {"p": 900}}).status_code == 409
    assert client.put("/api/servo-gains", json={"sagittal.knee": {"p": 900}}).status_code == 422
    assert client.put("/api/servo-gains", json={"sagittal.hip": {"p": 99999}}).status_code == 422
    assert client.post("/api/backend", json={"backend": "ros"}).status_code == 422
    assert client.get("/api/backend").json()["backend"] == "mujoco"


def test_telemetry_exports(server):
    client, runtime = server
    wait_until(lambda: runtime.telemetry.total >= 100)  # a second of ticks since the last reset
    j = client.get("/api/telemetry", params={"seconds": 1}).json()
    assert j["columns"][0] == "t" and 50 <= len(j["rows"]) <= 101
    csv = client.get("/api/telemetry", params={"seconds": 1, "format": "csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("t,com_x")
    mc = client.get("/api/telemetry", params={"seconds": 1, "format": "mcap"})
    from mcap.reader import make_reader

    reader = make_reader(io.BytesIO(mc.content))
    messages = list(reader.iter_messages(topics=["/pushlab/telemetry"]))
    assert len(messages) >= 50
    first = json.loads(messages[0][2].data)
    assert "cp_est_x" in first and messages[0][1].message_encoding == "json"
    assert client.get("/api/telemetry", params={"seconds": -1}).status_code == 422
    assert client.get("/api/telemetry", params={"format": "xml"}).status_code == 422


def test_presets(server):
    client, runtime = server
    assert client.get("/api/presets/nothing").status_code == 404
    assert client.put("/api/presets/..%2Fescape").status_code in (404, 422)
    assert client.put("/api/presets/.hidden").status_code == 422
    r = client.put("/api/presets/soft", json={"gains": {k: {"kp": 0.5, "kd": 0.05}
                                                         for k in runtime.config.group_keys}})
    assert r.status_code == 200
    assert "soft" in client.get("/api/presets").json()
    assert client.get("/api/presets/soft").json()["gains"]["sagittal.hip"] == {"kp": 0.5, "kd": 0.05}
    v = client.get("/api/gains").json()["version"]
    r = client.post("/api/presets/soft/load")
    assert r.status_code == 200 and r.json()["version"] == v + 1
    assert client.get("/api/gains").json()["gains"]["sagittal.hip"] == {"kp": 0.5, "kd": 0.05}
    assert client.delete("/api/presets/soft").status_code == 204
    assert client.delete("/api/presets/soft").status_code == 404
    client.put("/api/gains", json={g.key: {"kp": g.kp_default, "kd": g.kd_default} for g in runtime.config.groups})


def test_body_size_limit(server):
    client, _ = server
    r = client.patch("/api/gains", content=b"{" + b" " * 100_000 + b"}", headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_websocket_frames(server):
    client, runtime = server
    with client.websocket_connect("/ws/telemetry") as ws:
        frames = [json.loads(ws.receive_text()) for _ in range(10)]
    ticks = [f["tick"] for f in frames]
    assert ticks == sorted(ticks) and len(set(ticks)) == 10
    assert "cp_est" in frames[0]


@pytest.mark.slow
@pytest.mark.parametrize("impulse", [1.0, 2.5])
def test_trial_verdict_matches_the_headless_push_test(server, surena, impulse):
    """A trial over HTTP while a push is sent over HTTP gives the headless push test's verdict."""
    from app.lab.pushtest import PushTestSpec, run_push_test
    from backends.base import PushRequest

    client, runtime = server
    client.post("/api/reset")
    time.sleep(0.6)
    r = client.post("/api/trials", json={"seconds": 3.5, "label": f"push {impulse}"})
    assert r.status_code == 201
    trial_id = r.json()["id"]
    assert client.post("/api/trials", json={"seconds": 1}).status_code == 409  # one at a time
    time.sleep(0.3)
    assert client.post("/api/push", json={"impulse_Ns": impulse}).status_code == 200
    done = wait_until(lambda: (t := client.get(f"/api/trials/{trial_id}").json())["status"] == "done" and t,
                    timeout=10)
    headless = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=impulse), seconds=3.8, settle_s=0.3))
    assert done["recovered"] == headless.recovered
    assert done["push_detected"]
    # The onset found from the CP error is within a few ticks of when the push was sent.
    assert abs(done["onset_s"] - done["pushes"][0]["time"]) < 0.08
    assert len(done["trace"]["rows"]) == 350
    # Written by the trials' writer thread, then served from disk: not held in memory.
    runtime.trials.flush()
    assert runtime.trials.get(trial_id).trace is None
    again = client.get(f"/api/trials/{trial_id}").json()["trace"]
    assert len(again["rows"]) == 350 and again["columns"] == done["trace"]["columns"]
    assert again["rows"][-1][0] == pytest.approx(done["trace"]["rows"][-1][0], rel=1e-5)
    assert any(t["id"] == trial_id for t in client.get("/api/trials").json())
    assert client.get("/api/trials/9999").status_code == 404


@pytest.mark.slow
def test_a_trial_that_steps_is_scored_on_the_new_feet(server, surena):
    """With the step strategy on, a 1.9 N*s push over HTTP during a trial: the robot steps and
    stands, and the trial, like the headless push test, counts it recovered (settled on the
    feet where they now are, in the estimate's frame the step has moved)."""
    from app.lab.pushtest import PushTestSpec, run_push_test
    from backends.base import PushRequest

    client, runtime = server
    step = ["ankle", "hip", "arm", "step"]
    assert client.post("/api/controller", json={"strategies": step}).status_code == 200
    try:
        client.post("/api/reset")
        time.sleep(0.6)
        trial_id = client.post("/api/trials", json={"seconds": 4.0, "label": "step"}).json()["id"]
        time.sleep(0.3)
        assert client.post("/api/push", json={"impulse_Ns": 1.9}).status_code == 200
        done = wait_until(lambda: (t := client.get(f"/api/trials/{trial_id}").json())["status"] == "done" and t,
                          timeout=12)
    finally:
        client.post("/api/controller", json={"strategies": ["ankle", "hip", "arm"]})
        client.post("/api/reset")
    headless = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=1.9), strategies=frozenset(step)))
    assert headless.recovered and headless.steps == 1
    assert done["recovered"] and done["fell_at_s"] is None and done["feet_displacement_m"] > 0.1, done


def test_experiment_runs_apart_from_the_live_robot(server):
    client, runtime = server
    t0 = client.get("/api/state").json()["time"]
    r = client.post("/api/experiments", json={"push": {"impulse_Ns": 0.5}, "seconds": 1.5})
    assert r.status_code == 200, r.text
    result = r.json()
    assert result["recovered"] is True and result["impulse_Ns"] == 0.5
    assert client.get("/api/state").json()["time"] > t0  # the live loop kept running
    assert client.post("/api/experiments", json={"seconds": 1.5}).status_code == 422


def test_the_live_simulation_switches_to_an_identified_plant_and_back(surena, tmp_path):
    """``PUT /api/plant`` takes a plant as ``pushlab identify --json`` prints it (a bad one is a
    422 naming its key, and nothing changes); ``POST /api/simulation`` runs the live simulation
    and the headless experiments on it, keeping the gains, and back on the model; the plant and
    the choice are kept for the next server."""
    from app.server.plants import Plants
    from backends.mujoco_backend import build_model
    from backends.plant import nominal_plant

    model = build_model(surena, shared=True)
    plants = Plants(surena, model, data_dir=tmp_path)
    runtime = Runtime(surena, plants.factory(), trials=TrialBook(tmp_path / "trials"))
    runtime.start()
    nominal = nominal_plant(surena, model)
    torso = model.body(surena.push_body).id
    # 30 ms from a reading to its goals acting: what a slow bus does; the same push then rocks the robot.
    plant = {"source": "a test's robot", "bus": {"command_latency_s": 0.03},
             "torso": {"mass_kg": round(nominal.torso_mass_kg * 1.08, 4)}}
    try:
        with TestClient(create_app(Settings(data_dir=tmp_path), runtime, plants=plants)) as client:
            assert client.get("/api/plant").json()["loaded"] is False
            r = client.post("/api/simulation", json={"plant": "identified"})
            assert r.status_code == 409 and "no identified plant" in r.json()["detail"]
            bad = {"plant": {**plant, "servo": {"l_knee": {"stiffness_Nm_per_rad": -1}}}}
            r = client.put("/api/plant", json=bad)
            assert r.status_code == 422 and r.json()["detail"][0]["loc"] == [
                "body", "plant.servo.l_knee.stiffness_Nm_per_rad"], r.text
            assert client.get("/api/plant").json()["loaded"] is False
            assert client.put("/api/plant", json={"plant": plant, "identified": ["torso.mass_kg"],
                                                  "fit": {"lean": {"torso_mass_kg": 1.7, "rms_error_Nm": 0.004}},
                                                  }).status_code == 200
            shown = client.get("/api/plant").json()
            assert shown["loaded"] and shown["simulation"] == "nominal" and shown["fit"]["lean"]["rms_error_Nm"] == 0.004
            assert shown["plant"]["bus"]["command_latency_s"] == 0.03 and shown["model"]["bus"]["command_latency_s"] == 0
            gains = client.get("/api/gains").json()["gains"]
            push = {"push": {"impulse_Ns": 0.8}, "seconds": 3.0}
            on_model = client.post("/api/experiments", json=push).json()

            r = client.post("/api/simulation", json={"plant": "identified"})
            assert r.status_code == 200 and r.json() == {"simulation": "identified", "backend": "mujoco"}, r.text
            assert client.get("/api/plant").json()["simulation"] == "identified"
            assert runtime.backend.model.body_mass[torso] == pytest.approx(1.08 * model.body_mass[torso], rel=1e-3)
            assert client.get("/api/gains").json()["gains"] == gains
            t0 = client.get("/api/state").json()["time"]  # the identified simulation runs, standing
            wait_until(lambda: (st := client.get("/api/state").json())["time"] > t0 + 0.5 and not st["fallen"],
                       timeout=10)
            on_plant = client.post("/api/experiments", json=push).json()
            print("max CP error of a 0.8 N*s push, model / identified plant [m]:",
                  on_model["max_cp_error_m"], on_plant["max_cp_error_m"])
            assert on_plant["max_cp_error_m"] > 2 * on_model["max_cp_error_m"]  # measured 3.7x

            assert client.post("/api/simulation", json={"plant": "nominal"}).status_code == 200
            assert runtime.backend.model.body_mass[torso] == pytest.approx(model.body_mass[torso])
            assert client.post("/api/simulation", json={"plant": "identified"}).status_code == 200
    finally:
        runtime.stop()
    kept = Plants(surena, model, data_dir=tmp_path)
    assert kept.restore() and kept.simulation == "identified"
    assert kept.to_dict()["plant"] == shown["plant"] and kept.report["fit"] == shown["fit"]


def test_token_rule_on_a_non_loopback_bind(surena, tmp_path):
    runtime = make_runtime(surena)
    runtime.start()
    try:
        settings = Settings(host="0.0.0.0", data_dir=tmp_path)
        token = settings.ensure_token()
        assert token and settings.require_token()
        client = TestClient(create_app(settings, runtime))
        assert client.get("/api/state").status_code == 401  # reading needs it too
        assert client.get("/api/state", headers={"Authorization": f"Bearer {token}"}).status_code == 200
        assert client.get("/api/health").status_code == 200  # the one open route
        for method, url, body in (("post", "/api/push", {"impulse_Ns": 0.1}), ("patch", "/api/gains", {}),
                                  ("post", "/api/estop", None), ("put", "/api/presets/x", None)):
            r = getattr(client, method)(url, **({"json": body} if body is not None else {}))
            assert r.status_code == 401, url
            r = getattr(client, method)(url, headers={"Authorization": "Bearer wrong"},
                                        **({"json": body} if body is not None else {}))
            assert r.status_code == 401, url
        r = client.post("/api/estop", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200
        with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect("/ws/telemetry") as ws:
            ws.receive_text()
        assert closed.value.code == 4401
        with client.websocket_connect("/ws/telemetry", headers={"Authorization": f"Bearer {token}"}) as ws:
            assert "tick" in json.loads(ws.receive_text())
    finally:
        runtime.stop()


def test_snapshot_arrays_are_finite_json(server):
    client, _ = server
    state = client.get("/api/state").json()
    assert np.all(np.isfinite(state["cp_est"]))


def test_recovery_map_runs_the_live_gains_on_a_grid(server):
    client, runtime = server
    r = client.post("/api/recovery-map", json={"directions_deg": [0, 180], "impulses_Ns": [0.5, 3.5],
                                               "seconds": 2.0})
    assert r.status_code == 200, r.text
    m = r.json()
    assert m["gains_version"] == runtime.gains_version and len(m["cells"]) == 4
    by = {(c["direction_deg"], c["impulse_Ns"]): c["recovered"] for c in m["cells"]}
    assert by[(0, 0.5)] and by[(180, 0.5)]  # a small push is recovered
    assert not by[(0, 3.5)] and not by[(180, 3.5)]  # far beyond the capture limit it is not
    # Bad grids are refused, naming the field.
    too_big = client.post("/api/recovery-map", json={"directions_deg": list(range(12)), "impulses_Ns": [0.1] * 11})
    assert too_big.status_code == 422 and "cells" in too_big.text
    neg = client.post("/api/recovery-map", json={"impulses_Ns": [-1]})
    assert neg.status_code == 422 and "impulses_Ns" in neg.text


def test_tuning_progress_reads_the_tuners_study(surena, tmp_path):
    from app.lab.tune import tune

    runtime = make_runtime(surena)
    runtime.start()
    try:
        client = TestClient(create_app(Settings(data_dir=tmp_path), runtime))
        assert client.get("/api/tuning").json()["studies"] == []  # no storage yet: nothing, and none created
        assert not (tmp_path / "tune.db").exists()
        # A storage the tuner has opened but not yet filled (SQLite creates the file first) reads
        # as no studies, and the server leaves it as it is: were it to create the tables, it would
        # race the tuner doing the same (seen: UNIQUE constraint failed: alembic_version).
        (tmp_path / "tune.db").touch()
        assert client.get("/api/tuning").json()["studies"] == []
        assert (tmp_path / "tune.db").stat().st_size == 0
        tune(surena, storage=f"sqlite:///{tmp_path / 'tune.db'}", study="s1", trials=3,
             pushes=((0.0, 0.8), (180.0, 0.8)), seconds=2.0)
        body = client.get("/api/tuning").json()
        (s,) = body["studies"]
        assert s["study"] == "s1" and s["complete"] == 3 and len(s["best_so_far"]) == 3
        assert s["best_so_far"] == sorted(s["best_so_far"]) and s["best_value"] == max(s["values"])
        assert s["preset"] == "tuned-s1" and "sagittal.ankle.kp" in s["best_params"]
        assert client.get("/api/tuning", params={"study": "nope"}).status_code == 404
    finally:
        runtime.stop()


def test_capture_region_and_planned_footstep_in_the_state(surena):
    runtime = make_runtime(surena)
    runtime.start()
    try:
        client = TestClient(create_app(Settings(), runtime))
        state = client.get("/api/state").json()
        region, polygon = np.array(state["capture_region"]), np.array(state["support_polygon"])
        assert state["step"] is None and len(region) >= 4
        # Grown ahead by the sagittal hip and arm flywheel margins of ``pushlab limits``.
        from controller.limits import capture_limits

        lim = capture_limits(surena)
        margin = sum(f.margin_m for k, f in {**lim.hip, **lim.arm}.items() if k.startswith("sagittal"))
        assert margin > 0.01
        # (to a millimetre: the state's polygon is the estimated contacts', the region grows the
        # controller's standing polygon)
        assert region[:, 0].max() == pytest.approx(polygon[:, 0].max() + margin, abs=1e-3)
        r = client.post("/api/controller", json={"strategies": ["ankle", "hip", "arm", "step"]})
        assert r.status_code == 200 and "step" in client.get("/api/state").json()["strategies"]
        assert client.post("/api/push", json={"impulse_Ns": 2.0, "direction_deg": 0}).status_code == 200
        plans = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not plans:
            s = client.get("/api/state").json()
            if s["step"] is not None:
                plans.append(s["step"])
            time.sleep(0.01)
        assert plans, "no step was planned for a push beyond the 0-step capture region"
        plan = plans[0]
        assert plan["phase"] in ("swing", "landing") and len(plan["foot_polygon"]) == 4
        assert plan["target_xy"][0] > 0.0  # forward push: the step goes forward
        assert client.post("/api/controller", json={"strategies": ["ankle", "leap"]}).status_code == 422
    finally:
        runtime.stop()


def test_streamed_telemetry_json_is_the_same_document():
    """The JSON export is streamed a few rows at a time (one json.dumps of it would hold the
    interpreter lock, and the control loop, for milliseconds); it must be the same document."""
    import json

    import numpy as np

    from app.server.telemetry import iter_json, to_json

    rows = np.random.default_rng(0).normal(size=(23, 4))
    rows[3, 2], rows[7, 0] = np.nan, np.inf
    cols = ("t", "a", "b", "c")
    for n in (0, 1, 10, 23):
        assert json.loads("".join(iter_json(cols, rows[:n]))) == to_json(cols, rows[:n])
