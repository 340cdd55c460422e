"""Bad sensor data, blow-ups, falls, crashes: the robot stays safe and nothing is lost."""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import replace

import httpx
import numpy as np
import pytest
from support import REPO, start_server, stop, wait_until

from app.server.presets import PresetStore, atomic_write_text
from app.server.recording import read_recording
from app.server.runtime import Runtime
from backends.base import PushRequest
from backends.mujoco_backend import MuJoCoBackend
from controller.balance import BalanceController
from controller.errors import SafetyError
from controller.gains import Gains
from controller.types import Command


def _obs_stream(config, n=30):
    backend = MuJoCoBackend(config)
    obs = backend.reset()
    out = []
    for _ in range(n):
        obs = backend.step(Command(backend.rm.q_nominal))
        out.append(obs)
    return out


@pytest.mark.parametrize("fault", ["nan_joint", "inf_gyro", "bad_quat", "encoder_jump", "frozen_imu"])
def test_bad_sensor_data_holds_the_last_safe_command(surena, fault):
    ctrl = BalanceController(surena)
    stream = _obs_stream(surena, 60)
    ctrl.reset(stream[0].q)
    good = None
    for obs in stream[:10]:
        good = ctrl.step(obs)
    assert good.fault is None
    bad = stream[10]
    if fault == "nan_joint":
        bad = replace(bad, q=np.where(np.arange(len(bad.q)) == 3, np.nan, bad.q))
    elif fault == "inf_gyro":
        bad = replace(bad, gyro=np.array([0.0, np.inf, 0.0]))
    elif fault == "bad_quat":
        bad = replace(bad, imu_quat=np.array([2.0, 0.0, 0.0, 0.0]))
    elif fault == "encoder_jump":
        q = bad.q.copy()
        q[5] += 0.8
        bad = replace(bad, q=q)
    steps = []
    if fault == "frozen_imu":
        frozen = stream[10]
        for obs in stream[10:45]:
            steps.append(ctrl.step(replace(obs, imu_quat=frozen.imu_quat, gyro=frozen.gyro)))
    else:
        steps.append(ctrl.step(bad))
    step = steps[-1]
    assert step.fault is not None
    assert np.all(np.isfinite(step.command.q_target))
    assert np.allclose(step.command.q_target, good.command.q_target, atol=0.06 * 3)  # held (rate-limited)
    # Good data again: the controller goes on.
    assert ctrl.step(stream[50]).fault is None or fault == "encoder_jump"


def test_a_persistent_fault_returns_to_the_nominal_pose(surena):
    ctrl = BalanceController(surena)
    stream = _obs_stream(surena, 10)
    ctrl.reset(stream[0].q)
    ctrl.step(stream[1])
    bad = replace(stream[2], q=np.full(len(stream[2].q), np.nan))
    for _ in range(100):  # 1 s
        step = ctrl.step(bad)
    assert np.allclose(step.command.q_target, ctrl.rm.q_nominal, atol=1e-9)


@pytest.fixture()
def runtime(surena):
    rt = Runtime(surena, lambda: MuJoCoBackend(surena))
    rt.start()
    yield rt
    rt.stop()


def _blow_up(runtime) -> dict:
    """Throw the simulation's velocities out of range; the sim_reset event once it has started
    over and run on 0.1 s."""

    def blow_up():
        runtime.backend.data.qvel[:] = 1e7

    runtime.submit(blow_up).result(timeout=2)
    event = wait_until(lambda: next((e for e in runtime.events if e["kind"] == "sim_reset"), None))
    t = runtime.snapshot.time
    wait_until(lambda: runtime.snapshot.time > t + 0.1)  # still running
    return event


def test_a_simulation_blow_up_resets_and_is_recorded(runtime):
    event = _blow_up(runtime)
    assert "unstable" in event["message"]
    assert not runtime.snapshot.fallen


def test_a_blow_up_under_e_stop_leaves_the_e_stop_engaged(runtime):
    """The simulation starting over is no release: the e-stop is the user's to release."""
    runtime.estop().result(timeout=2)
    assert "e-stop stays engaged" in _blow_up(runtime)["message"]
    assert runtime.snapshot.estop
    with pytest.raises(SafetyError):
        runtime.push(PushRequest(impulse=0.5)).result(timeout=2)
    runtime.estop_release().result(timeout=2)
    wait_until(lambda: not runtime.snapshot.estop)


def test_a_lasting_sensor_fault_is_one_event(surena):
    """A frozen IMU reads as a fault every tick, with a count that grows: one sensor_fault
    event for it, not one a tick (the log keeps 500 and would lose the rest in seconds), and
    one sensor_ok when it is over."""
    freeze = {"on": False, "imu": None}

    class FreezingBackend(MuJoCoBackend):
        def step(self, command):
            obs = super().step(command)
            if not freeze["on"]:
                freeze["imu"] = (obs.imu_quat.copy(), obs.gyro.copy())
                return obs
            return replace(obs, imu_quat=freeze["imu"][0], gyro=freeze["imu"][1])

    rt = Runtime(surena, lambda: FreezingBackend(surena))
    rt.start()
    try:
        t = rt.snapshot.time
        wait_until(lambda: rt.snapshot.time > t + 0.2)
        freeze["on"] = True
        wait_until(lambda: rt.snapshot.status == "sensor fault")
        t = rt.snapshot.time
        wait_until(lambda: rt.snapshot.time > t + 0.5)  # 50 more ticks of it
        freeze["on"] = False
        wait_until(lambda: any(e["kind"] == "sensor_ok" for e in rt.events))
        kinds = [e["kind"] for e in rt.events]
        assert kinds.count("sensor_fault") == 1 and kinds.count("sensor_ok") == 1, kinds
        assert "IMU frozen" in next(e["message"] for e in rt.events if e["kind"] == "sensor_fault")
    finally:
        rt.stop()


def test_a_fall_stops_recovery_and_says_so(runtime):
    runtime.push(PushRequest(impulse=4.0)).result(timeout=2)
    wait_until(lambda: runtime.snapshot.status == "fell")
    event = wait_until(lambda: next((e for e in runtime.events if e["kind"] == "fall"), None))
    assert "nominal pose" in event["message"]
    assert runtime.controller.enabled is False
    wait_until(lambda: np.allclose(runtime.snapshot.group_output and list(runtime.snapshot.group_output.values()), 0))
    runtime.reset().result(timeout=2)
    assert runtime.controller.enabled is True
    wait_until(lambda: runtime.snapshot.status == "standing")


def test_a_sensor_fault_is_logged_and_shown(runtime):
    backend_step = None

    def corrupt():
        nonlocal backend_step
        backend = runtime.backend
        backend_step = backend.step

        def bad_step(command):
            obs = backend_step(command)
            return replace(obs, q=np.full(len(obs.q), np.nan))

        backend.step = bad_step

    runtime.submit(corrupt).result(timeout=2)
    wait_until(lambda: runtime.snapshot.status == "sensor fault")
    assert "not finite" in runtime.snapshot.error
    assert any(e["kind"] == "sensor_fault" for e in runtime.events)
    runtime.submit(lambda: setattr(runtime.backend, "step", backend_step)).result(timeout=2)
    wait_until(lambda: runtime.snapshot.status in ("standing", "recovering"))
    assert any(e["kind"] == "sensor_ok" for e in runtime.events)


def test_an_interrupted_preset_write_leaves_the_old_preset(surena, tmp_path, monkeypatch):
    store = PresetStore(tmp_path, surena)
    old = Gains.defaults(surena)
    store.save("mine", old)
    new = old.replace({"sagittal.hip": {"kp": 1.0}})

    def crash(fd):
        raise OSError("power cut")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="power cut"):
        store.save("mine", new)
    monkeypatch.undo()
    assert store.load("mine") == old
    assert [p.name for p in store.dir.iterdir()] == ["mine.json"]  # no temporary file left behind
    atomic_write_text(store.dir / "x.json", "{}")
    assert json.loads((store.dir / "x.json").read_text()) == {}


@pytest.mark.slow
def test_sigkill_loses_nothing_and_a_restart_comes_back(tmp_path):
    """Recordings and trials written as they happen survive SIGKILL; the restarted server
    has the last active preset, the trial history and the identified plant it simulated
    (``serve --plant FILE``, a plant file as ``pushlab identify -o`` writes it)."""
    from backends.mujoco_backend import build_model
    from backends.plant import plant_to_toml, random_plant
    from controller.config import load_robot_config

    config = load_robot_config(REPO / "robots" / "surena_mini" / "robot.toml")
    drawn = random_plant(config, build_model(config, shared=True), 11)
    plant_file = tmp_path / "identified.toml"
    plant_file.write_text(plant_to_toml(drawn, {"identified": ["torso.mass_kg"],
                                                "fit": {"lean": {"torso_mass_kg": 1.6, "rms_error_Nm": 0.003}}}))
    proc, base = start_server(tmp_path / "data", "--plant", str(plant_file))
    try:
        c = httpx.Client(base_url=base, timeout=10)
        shown = c.get("/api/plant").json()
        assert shown["simulation"] == "identified" and shown["origin"] == str(plant_file)
        assert shown["plant"] == drawn.to_dict() and shown["fit"]["lean"]["rms_error_Nm"] == 0.003
        gains = {k: {"kp": 0.5, "kd": 0.05} for k in c.get("/api/gains").json()["gains"]}
        gains["sagittal.ankle"] = {"kp": 3.0, "kd": 0.1}
        assert c.put("/api/presets/field-test", json={"gains": gains}).status_code == 200
        assert c.post("/api/presets/field-test/load").status_code == 200
        trial = c.post("/api/trials", json={"seconds": 0.5}).json()
        wait_until(lambda: c.get(f"/api/trials/{trial['id']}").json()["status"] == "done")
        time.sleep(1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    recordings = sorted((tmp_path / "data" / "recordings").glob("*.csv"))
    assert recordings
    columns, rows = read_recording(recordings[-1])
    assert columns[0] == "t" and len(rows) > 100
    assert np.all(np.diff(rows[:, 0]) > 0)  # complete, ordered records
    proc, base = start_server(tmp_path / "data")
    try:
        c = httpx.Client(base_url=base, timeout=10)
        kept = c.get("/api/plant").json()
        assert kept["simulation"] == "identified" and kept["plant"] == drawn.to_dict() and kept["fit"] == shown["fit"]
        assert c.get("/api/gains").json()["gains"] == gains
        assert [t["id"] for t in c.get("/api/trials").json()] == [trial["id"]]
        assert c.get(f"/api/trials/{trial['id']}").json()["trace"]["rows"]
        listed = c.get("/api/recordings").json()
        assert any(r["name"] == recordings[-1].name for r in listed)
        assert c.get(f"/api/recordings/{recordings[-1].name}").text.startswith("t,")
        assert c.get("/api/recordings/..%2Fsecret.csv").status_code == 404
    finally:
        stop(proc)


def test_the_live_recording_downloads_whole_while_it_is_written(tmp_path):
    """Ten downloads of the recording the server is appending to: each body is whole rows of
    the header's columns, exactly as long as its Content-Length says, and later ones are longer."""
    proc, base = start_server(tmp_path)
    try:
        c = httpx.Client(base_url=base, timeout=10)
        name = wait_until(lambda: (r := c.get("/api/recordings").json()) and r[-1]["bytes"] > 0 and r[-1]["name"])
        sizes = []
        for _ in range(10):
            r = c.get(f"/api/recordings/{name}")
            assert r.status_code == 200
            body = r.content
            assert int(r.headers["content-length"]) == len(body)
            assert body.endswith(b"\n")
            lines = body.decode().splitlines()
            width = len(lines[0].split(","))
            assert lines[0].startswith("t,") and all(len(ln.split(",")) == width for ln in lines[1:])
            assert all(np.isfinite(float(ln.split(",")[0])) for ln in lines[1:])
            sizes.append(len(body))
            time.sleep(0.25)  # the recorder appends every 0.1 s
        assert sizes == sorted(sizes) and sizes[-1] > sizes[0]
    finally:
        stop(proc)


def test_a_second_server_on_one_data_directory_is_refused(tmp_path):
    """Two servers on one data directory would append to each other's files: the second one
    is refused with a message that names the first one's process, and exits with code 2."""
    import subprocess
    import sys

    proc, _ = start_server(tmp_path)
    try:
        second = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--no-browser-ui", "--port", "0",
                                 "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=REPO)
        assert second.returncode == 2, second.stderr
        assert f"is in use by pushlab serve (pid {proc.pid})" in second.stderr
    finally:
        stop(proc)
