"""The hardware path: the real dynamixel-sdk against our virtual robot over a pseudo-terminal."""

from __future__ import annotations

import math
import os
import struct
import time

import httpx
import numpy as np
import pytest
from support import REPO, may_run_real_time, start_server, start_virtual_robot, stop, stop_virtual_robot, wait_until

dynamixel_sdk = pytest.importorskip("dynamixel_sdk")

from backends.base import BackendError, PushRequest  # noqa: E402
from backends.dynamixel.backend import PTY_LATENCY_TIMER_MS, DynamixelBackend  # noqa: E402
from backends.dynamixel.config import dynamixel_config  # noqa: E402
from backends.dynamixel.control_table import MODELS, rad_to_ticks, ticks_to_rad  # noqa: E402
from backends.dynamixel.protocol2 import crc16, status_packet, stuff, unstuff  # noqa: E402
from backends.dynamixel.virtual import VirtualRobot  # noqa: E402
from controller.errors import ConfigError, SafetyError  # noqa: E402
from controller.types import Command  # noqa: E402


def test_crc_and_stuffing():
    # The protocol's own example: PING to id 1 is FF FF FD 00 01 03 00 01, CRC 0x4E19.
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19
    payload = bytes.fromhex("01FFFFFD0203")
    assert stuff(payload) == bytes.fromhex("01FFFFFDFD0203")
    assert unstuff(stuff(payload)) == payload
    assert status_packet(1, 0, b"\x00")[-2:] != b"\x00\x00"


def test_control_table_conversions():
    xm = MODELS["XM430-W350"]
    assert rad_to_ticks(0.0, xm, 1, 0.0) == 2048
    assert rad_to_ticks(math.pi / 2, xm, 1, 0.0) == 3072
    assert rad_to_ticks(math.pi / 2, xm, -1, 0.0) == 1024
    for q in (-1.0, 0.3, 2.0):
        assert ticks_to_rad(rad_to_ticks(q, xm, -1, 0.2), xm, -1, 0.2) == pytest.approx(q, abs=xm.rad_per_tick)
    ax = MODELS["AX-12A"]
    assert rad_to_ticks(0.0, ax, 1, 0.0) == 512 and rad_to_ticks(10.0, ax, 1, 0.0) == 1023
    assert ax.protocol == 1.0 and MODELS["MX-28"].item("goal_position").address == 30


def test_dynamixel_config_is_checked(surena):
    dx = dynamixel_config(surena)
    assert len(dx.servos) == 23 and dx.imu.id == 200 and dx.baudrate == 2_000_000
    from dataclasses import replace

    bad = replace(surena, extra={"dynamixel": {**surena.extra["dynamixel"], "baudrate": 1234}})
    with pytest.raises(ConfigError, match="baudrate"):
        dynamixel_config(bad)
    servos = dict(surena.extra["dynamixel"]["servos"])
    servos["l_knee"] = {"id": 1, "model": "MX-28-2.0"}
    with pytest.raises(ConfigError, match="used twice"):
        dynamixel_config(replace(surena, extra={"dynamixel": {**surena.extra["dynamixel"], "servos": servos}}))


@pytest.fixture()
def robot(surena):
    vr = VirtualRobot(surena)
    vr.start()
    yield vr
    vr.stop()


@pytest.fixture()
def sdk_port(robot):
    dynamixel_sdk.port_handler.LATENCY_TIMER = PTY_LATENCY_TIMER_MS  # as the backend sets it on a pty
    port = dynamixel_sdk.PortHandler(robot.device)
    assert port.openPort() and port.setBaudRate(2_000_000)
    yield port, dynamixel_sdk.PacketHandler(2.0)
    port.closePort()


def test_sdk_ping_read_write(robot, sdk_port, surena):
    port, ph = sdk_port
    for s in robot.dx.servos:
        number, result, error = ph.ping(port, s.id)
        assert (number, result, error) == (30, 0, 0), s.joint
    assert ph.ping(port, 200)[0] == 29760
    assert ph.ping(port, 99)[1] != 0  # nobody there
    knee = robot.dx.servo("l_knee")
    pos, result, _ = ph.read4ByteTxRx(port, knee.id, 132)
    assert result == 0
    q = ticks_to_rad(pos, knee.model, knee.direction, knee.offset)
    assert q == pytest.approx(surena.nominal["l_knee"], abs=0.01)
    assert ph.write1ByteTxRx(port, knee.id, 64, 1) == (0, 0)
    assert ph.read1ByteTxRx(port, knee.id, 64)[0] == 1
    # Sync write goals, then sync read and fast sync read them back.
    sw = dynamixel_sdk.GroupSyncWrite(port, ph, 116, 4)
    for s in robot.dx.servos:
        sw.addParam(s.id, list(struct.pack("<i", 2000 + s.id)))
    assert sw.txPacket() == 0
    time.sleep(0.02)
    for fast in (False, True):
        sr = dynamixel_sdk.GroupSyncRead(port, ph, 116, 4)
        for s in robot.dx.servos:
            sr.addParam(s.id)
        assert (sr.fastSyncRead() if fast else sr.txRxPacket()) == 0
        assert all(sr.getData(s.id, 116, 4) == 2000 + s.id for s in robot.dx.servos)
    # The IMU registers: gravity along +z while the robot hangs on its stand.
    data, result, _ = ph.readTxRx(port, 200, 72, 12)
    assert result == 0
    accel = np.array(struct.unpack("<3i", bytes(data))) * 1e-6
    assert accel[2] == pytest.approx(9.81, abs=0.3)


def _backend(surena, robot, **kw) -> DynamixelBackend:
    dx = dynamixel_config(surena, port=robot.device)
    from dataclasses import replace

    b = DynamixelBackend(surena, replace(dx, **kw))
    assert b.latency_timer_ms == PTY_LATENCY_TIMER_MS  # a pty, whatever the robot's configuration says
    return b


def _torque(robot) -> list[int]:
    return [dev.mem[64] for _, dev in robot.servos.values()]


def test_backend_starts_disarmed_and_arms_explicitly(surena, robot):
    b = _backend(surena, robot)
    try:
        assert not b.armed and _torque(robot) == [0] * 23
        obs = b.reset()
        assert np.allclose(obs.q, b.config.nominal_vector(), atol=0.01)
        assert np.allclose(obs.imu_quat, [1, 0, 0, 0], atol=1e-3)
        b.step(Command(obs.q))
        assert _torque(robot) == [0] * 23  # stepping does not arm
        b.arm()
        assert b.armed and _torque(robot) == [1] * 23
        b.set_servo_gains("sagittal.hip", {"p": 1200, "d": 40})
        for joint in ("l_hip_pitch", "r_hip_pitch"):
            mem = robot.servos[robot.dx.servo(joint).id][1].mem
            assert struct.unpack("<H", mem[84:86])[0] == 1200 and struct.unpack("<H", mem[80:82])[0] == 40
        b.stop()  # e-stop
        wait_until(lambda: _torque(robot) == [0] * 23, timeout=1.0)
        b.arm()
    finally:
        b.close()
    wait_until(lambda: _torque(robot) == [0] * 23, timeout=1.0)  # torque off on exit
    assert b.stats.bytes_per_cycle > 0


def test_read_only_never_writes(surena, robot):
    before = [bytes(dev.mem) for _, dev in robot.servos.values()]

    b = DynamixelBackend(surena, dynamixel_config(surena, port=robot.device),
                         read_only=True)
    try:
        obs = b.reset()
        b.step(Command(obs.q + 0.1))
        with pytest.raises(SafetyError):
            b.arm()
    finally:
        b.close()
    after = [bytes(dev.mem) for _, dev in robot.servos.values()]
    # Only what the simulation writes (present values) may change: no goal, no torque.
    for a, z in zip(before, after, strict=True):
        assert a[64] == z[64] == 0 and a[9] == z[9]


def test_faults_corrupted_replies_error_bit_and_stalled_tick(surena, robot):
    b = _backend(surena, robot, max_failed_cycles=5)
    try:
        obs = b.reset()
        b.arm()
        robot.faults.corrupt_next = 1
        obs = b.step(Command(obs.q))
        assert b.stats.retries >= 1 and b.stats.consecutive_failures == 0
        robot.set_hardware_error(robot.dx.servo("l_knee").id, 5)  # overload
        for _ in range(12):
            obs = b.step(Command(obs.q))
            time.sleep(0.004)
        assert b.status()["hardware_errors"] == {"l_knee": ["overload"]}
        # A stalled tick: the watchdog holds the pose instead of sending a late target.
        goal = struct.unpack("<i", robot.servos[robot.dx.servo("l_hip_pitch").id][1].mem[116:120])[0]
        trips = b.stats.watchdog_trips
        time.sleep(0.05)
        b.step(Command(obs.q + 0.2))
        assert b.stats.watchdog_trips == trips + 1 and "watchdog" in b.stats.last_error
        assert struct.unpack("<i", robot.servos[robot.dx.servo("l_hip_pitch").id][1].mem[116:120])[0] == goal
    finally:
        b.close()


def test_the_port_disappearing_ends_in_a_safe_stop(surena, robot):
    b = _backend(surena, robot, max_failed_cycles=3)
    obs = b.reset()
    b.arm()
    robot.disappear()
    with pytest.raises(BackendError, match="bus lost: 3 consecutive failed cycles"):
        for _ in range(10):
            obs = b.step(Command(obs.q))
    assert not b.armed
    b.close()


def test_an_os_error_on_the_port_is_a_backend_error(surena, robot):
    """The adapter gone under pyserial (here: its file descriptor closed, so the SDK's flush
    before each packet fails in termios, as it does with EIO when the virtual robot's process
    dies): a BackendError, which the runtime turns into a halt with the torque off, not an
    exception that ends the control thread."""
    b = _backend(surena, robot)
    obs = b.reset()
    os.close(b.port.ser.fd)
    with pytest.raises(BackendError, match="bus lost"):
        b.step(Command(obs.q))
    b.close()  # closing a vanished port is quiet


def test_a_tick_reads_then_writes_what_it_computed_from_that_reading(surena, robot):
    """On hardware the runtime senses at the start of a tick and the step only writes: the
    command built from a reading reaches the servos within the tick, not one period later
    (the order that kept a 10 Hz oscillation going on the wire; docs/hardware.md)."""
    b = _backend(surena, robot, watchdog_margin_s=30.0)  # this test waits between its ticks
    try:
        b.reset()
        b.arm()
        knee = robot.dx.servo("l_knee")
        j = surena.joints.index("l_knee")
        for _ in range(3):
            before = robot.packets
            obs = b.sense()
            read = robot.packets - before
            assert read >= 2  # the servos' sync read and the IMU
            q = obs.q.copy()
            q[j] += 0.01
            before = robot.packets
            b.step(Command(q))
            # A sync write has no reply: wait for the virtual robot to take it, then for nothing more.
            wait_until(lambda: robot.packets - before >= 1, timeout=2)  # noqa: B023
            time.sleep(0.05)
            assert robot.packets - before == 1  # one sync write, no second reading
            goal = struct.unpack("<i", robot.servos[knee.id][1].mem[116:120])[0]
            assert ticks_to_rad(goal, knee.model, knee.direction, knee.offset) == pytest.approx(q[j], abs=2e-3)
        # A caller that only steps still gets a fresh reading from each step.
        before = robot.packets
        b.step(Command(obs.q))
        assert robot.packets - before >= 3
    finally:
        b.close()


def test_a_pushed_robot_recovers_over_the_wire(surena, robot):
    """The controller, unchanged, balancing the virtual robot through the SDK (reading the
    servos' currents too)."""
    from app.server.timing import RateLimiter
    from controller.balance import BalanceController

    b = _backend(surena, robot, read_current=True)
    try:
        obs = b.reset()
        import tomllib

        from controller.gains import Gains

        hardware = tomllib.loads((REPO / "robots" / "surena_mini" / "gains-hardware.toml").read_text())
        ctrl = BalanceController(surena, gains=Gains.from_dict(surena, hardware))
        ctrl.reset(obs.q)
        b.arm()
        limiter = RateLimiter(surena.control_period_s)
        for k in range(250):
            if k == 100:
                robot.push(PushRequest(impulse=1.0))
            obs = b.sense()  # as the runtime ticks: read, compute, write
            b.step(ctrl.step(obs).command)
            limiter.sleep()
        truth = robot.ground_truth()
        assert not truth.fallen and math.degrees(truth.tilt) < 5
        assert 0.0 < b.status()["current_max_A"] < 3.0  # holding a standing robot takes some current
    finally:
        b.close()


# -- the processes a user runs ---------------------------------------------------------------------


@pytest.fixture()
def virtual_robot_process():
    proc, device = start_virtual_robot()
    yield proc, device
    stop_virtual_robot(proc)


def _serve(tmp_path, *args, ui=False):
    return start_server(tmp_path, *args, ui=ui)  # no timing flag: the defaults work on a pty


@pytest.mark.slow
def test_end_to_end_serve_on_the_virtual_robot(virtual_robot_process, tmp_path):
    vr, device = virtual_robot_process
    server, base = _serve(tmp_path, "--backend", "dynamixel", "--device", device,
                          "--gains", str(REPO / "robots" / "surena_mini" / "gains-hardware.toml"))
    try:
        c = httpx.Client(base_url=base, timeout=10)
        state = c.get("/api/state").json()
        assert state["backend"] == "dynamixel" and state["armed"] is False and state["status"] == "disarmed"
        assert c.post("/api/push", json={"impulse_Ns": 1}).status_code == 409  # pushes on hardware are physical
        assert c.post("/api/arm").json() == {"armed": True}
        time.sleep(1.0)
        # The gains tuned with the simulation's realism on (latency, quantisation, noise).
        trial = c.post("/api/trials", json={"seconds": 6.0}).json()
        time.sleep(0.4)
        vr.stdin.write("push 0.8 0\n")
        vr.stdin.flush()
        done = wait_until(lambda: (t := c.get(f"/api/trials/{trial['id']}").json())["status"] == "done" and t, timeout=15)
        summary = {k: v for k, v in done.items() if k not in ("trace", "gains")}
        print(summary)
        # The robot stays up through the push and the trial finds the push from the CP alone.
        # Measured (research/wire_push_spread.py and this test, 2026-12-18): peak CP error 16-22 mm
        # and tilt 0.085-0.096 rad alone or beside two CPU hogs (the simulation: 19 mm); when the
        # hypervisor takes the CPU away (steal, a virtual machine's), up to 66 mm and 0.12 rad, and
        # the CP may not settle within 2 cm by the end, so the settle is not asserted. The bounds
        # are 1.5x and 2.5x the worst of those; 0.8 N*s is under half of what these gains recover.
        assert done["push_detected"] and done["fell_at_s"] is None, (summary, c.get("/api/events").json())
        assert done["max_tilt_rad"] < 0.3 and done["max_cp_error_m"] < 0.1, summary
        # Faults end in a safe state with a clear message, and the server keeps serving.
        vr.stdin.write("disappear\n")
        vr.stdin.flush()
        halted = wait_until(lambda: (s := c.get("/api/state").json())["status"] == "halted" and s)
        assert "bus lost" in halted["error"] and "torque off" in halted["error"]
        assert c.get("/api/health").status_code == 200
        # The e-stop still answers on a halted backend (and holds); a release needs a backend.
        assert c.post("/api/estop").json() == {"estop": True}
        release = c.post("/api/estop/release")
        assert release.status_code == 409 and "halted" in release.json()["detail"], release.text
    finally:
        stop(server)


@pytest.mark.slow
def test_live_switch_mujoco_dynamixel_mujoco_keeps_the_gains(virtual_robot_process, tmp_path):
    vr, device = virtual_robot_process
    server, base = _serve(tmp_path, ui=True)
    try:
        c = httpx.Client(base_url=base, timeout=20)
        assert c.patch("/api/gains", json={"sagittal.hip": {"kp": 6.5}}).status_code == 200
        gains = c.get("/api/gains").json()["gains"]
        r = c.post("/api/backend", json={"backend": "dynamixel", "device": device})
        assert r.status_code == 200, r.text
        assert r.json()["armed"] is False  # hardware starts disarmed
        state = wait_until(lambda: (s := c.get("/api/state").json())["backend"] == "dynamixel" and s)
        assert state["armed"] is False
        assert c.get("/api/gains").json()["gains"] == gains
        assert httpx.get(f"{base}/viser/", timeout=5).status_code == 200  # the dashboard serves
        # the SDK busy-waits: its loop thread must not hold a core in the real-time class
        assert not c.get("/api/loop/stalls").json()["scheduling"].startswith("fifo")
        r = c.post("/api/backend", json={"backend": "mujoco"})
        assert r.status_code == 200
        wait_until(lambda: c.get("/api/state").json()["backend"] == "mujoco")
        assert c.get("/api/gains").json()["gains"] == gains
        if may_run_real_time():
            assert c.get("/api/loop/stalls").json()["scheduling"] == "fifo 10"
        assert httpx.get(f"{base}/viser/", timeout=5).status_code == 200
        assert c.post("/api/backend", json={"backend": "dynamixel", "device": "/dev/nonexistent"}).status_code == 409
        assert c.get("/api/health").status_code == 200
    finally:
        stop(server)


@pytest.mark.slow
def test_the_virtual_accelerometer_reads_the_torsos_motion_not_the_contacts_chatter(surena):
    """A MEMS accelerometer filters before it is read (``ACCEL_FILTER_S``). Sampled bare each
    tick, the simulated one aliased the feet's contact chatter into the sway it measured:
    with the thighs swung as ``robot calibrate`` swings them (random:7, through the wire), its
    lock-in along the torso read 11.6 mm/s^2 off what the encoders' kinematics say, where a
    degree of a leg's offset split moves it by a few (research/zero_sway.py); filtered, 0.3 in
    phase and 0.9 in quadrature. The lock-in's noise over these 10 cycles is about 0.6 mm/s^2."""
    from app.lab.calibrate_zero import RAMP_S, SWING_HZ, FootKinematics, lock_in, swing_plan, swing_vector
    from backends.mujoco_backend import build_model
    from backends.plant import mount_quat, random_plant
    from controller.estimator import quat_to_mat
    from controller.model import RobotModel

    seed, cycles = 7, 10
    model = build_model(surena)
    plant = random_plant(surena, model, seed)
    rm = RobotModel(surena, model)
    at, _ = swing_plan(rm.q_nominal.copy(), swing_vector(rm, "thigh"), np.ones(len(surena.joints)))
    vr = VirtualRobot(surena, plant=f"random:{seed}")
    vr.start()
    b = _backend(surena, vr)
    rows = []
    try:
        obs = b.reset()
        b.arm()
        t0, t = obs.time, 0.0
        next_t = time.perf_counter()
        while t < RAMP_S + (cycles + 0.5) / SWING_HZ:
            next_t += surena.control_period_s
            time.sleep(max(0.0, next_t - time.perf_counter()))
            obs = b.step(Command(at(t)))
            t = obs.time - t0
            rows.append((t, obs.q, obs.accel))
    finally:
        b.close()
        vr.stop()
    ts = np.array([r[0] for r in rows])
    keep = (ts >= RAMP_S) & (ts < RAMP_S + cycles / SWING_HZ)  # whole cycles after the ramp
    q = np.array([r[1] for r in rows])[keep]
    accel = np.array([r[2] for r in rows])[keep] @ quat_to_mat(mount_quat(*plant.tilt_bias_rad)).T
    zero = np.array([plant.zero_offset_rad.get(j, 0.0) for j in surena.joints])
    measured = lock_in(accel, ts[keep])[:, 2]  # along the torso, in phase and in quadrature
    kinematic = FootKinematics(rm, 0).swing(q - zero, ts[keep])[1][:, 2]
    print(f"along the torso: accelerometer {1e3 * measured} mm/s^2, kinematics {1e3 * kinematic}")
    assert np.all(np.abs(measured - kinematic) < 0.005), (measured, kinematic)
