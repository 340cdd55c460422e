"""The hidden plant of the virtual robot: drawn in its documented ranges, applied behind the bus."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess
import sys
import time

import numpy as np
import pytest
from support import REPO

pytest.importorskip("dynamixel_sdk")

from backends.dynamixel.backend import DynamixelBackend  # noqa: E402
from backends.dynamixel.config import dynamixel_config  # noqa: E402
from backends.dynamixel.virtual import VirtualRobot  # noqa: E402
from backends.mujoco_backend import build_model  # noqa: E402
from backends.plant import RANGES, nominal_plant, plant_from_dict, random_plant  # noqa: E402
from controller.errors import ConfigError  # noqa: E402
from controller.estimator import quat_to_mat  # noqa: E402
from controller.types import Command  # noqa: E402


def _print_plant(spec: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "app.cli", "virtual-robot", "--plant", spec, "--print-plant"],
                         capture_output=True, text=True, cwd=REPO, timeout=120, check=True)
    return json.loads(out.stdout)


def _within(value: float, key: str, nominal: float = 1.0, unit: float = 1.0) -> bool:
    lo, hi, _ = RANGES[key]
    return nominal * lo * unit - 1e-9 <= value <= nominal * hi * unit + 1e-9


def test_a_random_plant_is_drawn_in_its_ranges_and_printed_as_the_file_keys(surena):
    seeds = random.Random().sample(range(10_000), 2)
    printed = _print_plant(f"random:{seeds[0]}")
    assert printed == _print_plant(f"random:{seeds[0]}")  # a seed is a plant
    assert printed != _print_plant(f"random:{seeds[1]}")
    model = build_model(surena)
    nominal = nominal_plant(surena, model)
    assert set(printed["servo"]) == set(nominal.servo) and {"sagittal.ankle", "l_knee"} <= set(printed["servo"])
    for group, s in printed["servo"].items():
        n = nominal.servo[group]
        assert _within(s["stiffness_Nm_per_rad"], "stiffness", n.stiffness_Nm_per_rad), group
        assert _within(s["damping_Nms_per_rad"], "damping", n.damping_Nms_per_rad), group
        assert _within(s["torque_limit_Nm"], "torque_limit", n.torque_limit_Nm), group
        assert _within(s["backlash_rad"], "backlash_deg", unit=math.pi / 180), group
    assert _within(printed["bus"]["response_delay_s"], "response_delay_us", unit=1e-6)
    assert all(_within(v, "tilt_bias_deg", unit=math.pi / 180) for v in printed["imu"]["tilt_bias_rad"])
    assert set(printed["joints"]["zero_offset_rad"]) == set(surena.joints) and printed["joints"]["reversed"] == []
    assert _within(printed["torso"]["mass_kg"], "torso_mass", nominal.torso_mass_kg)
    # The printed keys are a plant file's: read back, the same plant.
    assert plant_from_dict(printed, surena, model).to_dict() == printed


def test_a_plant_file_with_a_wrong_key_or_joint_is_refused_by_name(surena):
    model = build_model(surena)
    with pytest.raises(ConfigError, match="stiffnes"):
        plant_from_dict({"servo": {"sagittal.ankle": {"stiffnes": 3.0}}}, surena, model)
    with pytest.raises(ConfigError, match="l_kneee"):
        plant_from_dict({"joints": {"reversed": ["l_kneee"]}}, surena, model)
    with pytest.raises(ConfigError, match="response_delay_s"):
        plant_from_dict({"bus": {"response_delay_s": 0.5}}, surena, model)


def test_a_plant_file_carries_how_it_was_found_and_reads_it_back(surena, tmp_path):
    """``identify -o`` writes the fit's report after the plant (experiment names with spaces and
    dots quoted); ``--plant FILE`` reads the plant as before, the server the report too; a
    broken report is refused by its key."""
    from backends.plant import load_plant_with_report, plant_to_toml

    model = build_model(surena, shared=True)
    drawn = random_plant(surena, model, 4)
    report = {"identified": ["servo.*.stiffness_Nm_per_rad", "torso.mass_kg"], "not_identified": ["imu.tilt_bias_rad"],
              "fit": {"step sagittal.ankle": {"stiffness_Nm_per_rad": 25.1, "rms_error_deg": 0.08},
                      "step head_pan": {"rms_error_deg": 0.2}, "lean": {"torso_mass_kg": 1.62, "rms_error_Nm": 0.004}}}
    path = tmp_path / "plant.toml"
    path.write_text(plant_to_toml(drawn, report))
    plant, read = load_plant_with_report(str(path), surena, model)
    assert plant.to_dict() == drawn.to_dict() and read == report
    assert load_plant_with_report("random:4", surena, model) == (drawn, {"identified": [], "not_identified": [],
                                                                         "fit": {}})
    with pytest.raises(ConfigError, match="fit.lean"):
        plant_from_dict({"fit": {"lean": {"rms_error_Nm": "small"}}}, surena, model)
    with pytest.raises(ConfigError, match="identified"):
        plant_from_dict({"identified": "torso"}, surena, model)


def _stand_reading(robot: VirtualRobot, surena) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles and IMU orientation as the host reads them, the robot on its stand."""
    b = DynamixelBackend(surena, dynamixel_config(surena, port=robot.device))
    try:
        obs = b.reset()
        return obs.q, obs.imu_quat
    finally:
        b.close()


def test_the_host_reads_through_the_hidden_offsets_reversals_and_imu_mount(surena):
    knee, elbow = surena.joints.index("l_knee"), surena.joints.index("r_elbow")
    plant = {"joints": {"zero_offset_rad": {"l_knee": 0.03}, "reversed": ["r_elbow"]},
             "imu": {"tilt_bias_rad": [0.02, -0.015]}}
    readings = []
    for spec in (None, plant):
        robot = VirtualRobot(surena, plant=None if spec is None else plant_from_dict(spec, surena, build_model(surena)))
        robot.start()
        try:
            readings.append(_stand_reading(robot, surena))
        finally:
            robot.stop()
    (q0, quat0), (q1, quat1) = readings
    assert q1[knee] - q0[knee] == pytest.approx(0.03, abs=0.003)  # encoder ticks are 1.5 mrad
    assert q1[elbow] == pytest.approx(-q0[elbow], abs=0.003) and abs(q0[elbow]) > 0.1
    others = [k for k in range(len(surena.joints)) if k not in (knee, elbow)]
    assert np.allclose(q1[others], q0[others], atol=0.003)
    # The board is mounted 0.02 rad about x, then -0.015 about y: the reading turns by that.
    turn = quat_to_mat(quat0).T @ quat_to_mat(quat1)
    assert turn[2, 1] == pytest.approx(0.02, abs=0.003) and turn[0, 2] == pytest.approx(-0.015, abs=0.003)
    # A configuration that knows the mount (`[dynamixel.imu] mount_rad`, what calibrate writes)
    # turns the reading back: the body's orientation, as without the tilt.
    robot = VirtualRobot(surena, plant=plant_from_dict(plant, surena, build_model(surena)))
    robot.start()
    try:
        dx = dynamixel_config(surena, port=robot.device)
        assert dx.imu is not None
        dx = dataclasses.replace(dx, imu=dataclasses.replace(dx.imu, mount_rad=(0.02, -0.015)))
        b = DynamixelBackend(surena, dx)
        try:
            quat2 = b.reset().imu_quat
        finally:
            b.close()
    finally:
        robot.stop()
    back = quat_to_mat(quat0).T @ quat_to_mat(quat2)
    assert abs(back[2, 1]) < 0.001 and abs(back[0, 2]) < 0.001, back


def test_softer_servos_sag_more_under_the_robots_weight(surena):
    """A standing robot's knees hold its weight: at half the stiffness they sag from their goal
    more than twice as far (the knee bends further and its load grows), read over the bus as a
    host would."""
    sag = []
    for factor in (1.0, 0.5):
        model = build_model(surena)
        n = nominal_plant(surena, model).servo
        spec = {"servo": {k: {"stiffness_Nm_per_rad": n[k].stiffness_Nm_per_rad * factor} for k in ("l_knee", "r_knee")}}
        robot = VirtualRobot(surena, plant=plant_from_dict(spec, surena, model))
        robot.start()
        b = DynamixelBackend(surena, dynamixel_config(surena, port=robot.device))
        try:
            obs = b.reset()
            b.arm()
            goal = np.array(surena.nominal_vector())
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                obs = b.step(Command(goal))
                time.sleep(0.01)
            knees = [surena.joints.index(j) for j in ("l_knee", "r_knee")]
            sag.append(float(np.mean(np.abs(obs.q[knees] - goal[knees]))))
        finally:
            b.close()
            robot.stop()
    assert sag[0] > 0.002  # the nominal knee holds its load a few mrad off its goal
    print("knee sag at full and half stiffness [rad]:", sag)
    assert 1.5 < sag[1] / sag[0] < 4.0, sag  # measured 2.7 (the knee bends, its load grows)


def test_random_plants_differ_from_each_other_and_from_the_model(surena):
    model = build_model(surena)
    a, b = (random_plant(surena, model, s).to_dict() for s in (1, 2))
    n = nominal_plant(surena, model).to_dict()
    assert a["servo"] != b["servo"] and a["servo"] != n["servo"] and a["torso"] != n["torso"]


def test_a_model_without_torque_limits_prints_null_and_reads_back_unlimited(surena):
    model = build_model(surena)
    model.actuator_forcelimited[:] = 0
    printed = json.loads(json.dumps(nominal_plant(surena, model).to_dict(), allow_nan=False))  # strict JSON
    assert printed["servo"]["l_knee"]["torque_limit_Nm"] is None
    knee = plant_from_dict({"servo": {"l_knee": {"stiffness_Nm_per_rad": 10.0}}}, surena, model).servo["l_knee"]
    assert knee.torque_limit_Nm == math.inf and knee.stiffness_Nm_per_rad == 10.0
    assert plant_from_dict(printed, surena, model).servo["l_knee"].torque_limit_Nm == math.inf


def test_the_simulation_runs_on_an_identified_plant_and_the_controller_keeps_the_model(surena, tmp_path):
    """``--plant FILE`` on the simulation: the model's servos and torso are the plant's (the
    shared model untouched), a standing robot's knees sag under softer servos as on the wire,
    and the controller's own model stays the configuration's (on the robot it knows no
    identified mass)."""
    from app.lab.pushtest import PushTestSpec, _build
    from backends.base import PushRequest
    from backends.mujoco_backend import MuJoCoBackend
    from backends.plant import plant_to_toml

    model = build_model(surena, shared=True)
    kp_before, mass_before = model.actuator_gainprm[:, 0].copy(), model.body_mass.copy()
    n = nominal_plant(surena, model)
    torso = model.body(surena.push_body).id
    spec = {"servo": {k: {"stiffness_Nm_per_rad": n.servo[k].stiffness_Nm_per_rad * 0.5} for k in ("l_knee", "r_knee")},
            "torso": {"mass_kg": n.torso_mass_kg * 1.1}}
    plant = plant_from_dict(spec, surena, model)
    sag = []
    for p in (None, plant):
        b = MuJoCoBackend(surena, plant=p)
        goal = np.array(surena.nominal_vector())
        for _ in range(150):
            obs = b.step(Command(goal))
        knees = [surena.joints.index(j) for j in ("l_knee", "r_knee")]
        sag.append(float(np.mean(np.abs(obs.q[knees] - goal[knees]))))
        if p is not None:
            act = b.rm.actuator_ids[knees]
            assert b.model.actuator_gainprm[act, 0] == pytest.approx(0.5 * model.actuator_gainprm[act, 0])
            assert b.model.body_mass[torso] == pytest.approx(1.1 * model.body_mass[torso])
        b.close()
    print("simulated knee sag, model and half-stiffness plant [rad]:", sag)
    assert 1.5 < sag[1] / sag[0] < 4.0, sag  # the wire's test above measured 2.7
    # The process's shared model is not the plant's.
    assert np.array_equal(model.actuator_gainprm[:, 0], kp_before) and np.array_equal(model.body_mass, mass_before)
    backend, ctrl, _ = _build(surena, PushTestSpec(push=PushRequest(impulse=0.3), plant=plant))
    assert backend.model.body_mass[torso] == pytest.approx(1.1 * mass_before[torso])
    assert ctrl.rm.model.body_mass[torso] == pytest.approx(mass_before[torso])
    backend.close()
    # The command line: a plant file as identify writes it, and what the simulation leaves out said.
    drawn = random_plant(surena, model, 7)
    path = tmp_path / "plant.toml"
    path.write_text(plant_to_toml(drawn))
    out = subprocess.run([sys.executable, "-m", "app.cli", "push-test", "--impulse", "0.4", "--plant", str(path),
                          "--json", "--seconds", "2"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["recovered"] is True  # 0.4 N*s: a fifth of the 0.1 s limit
    assert "not the bus's timing" in out.stderr  # the drawn plant has a response delay, no measured latency
    bad = subprocess.run([sys.executable, "-m", "app.cli", "push-test", "--impulse", "0.4", "--plant",
                          str(tmp_path / "none.toml")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode != 0 and "no file" in bad.stderr


def test_gears_hold_a_goal_inside_the_deadband_and_follow_within_the_play():
    from backends.plant_effects import Gears

    g = Gears(sign=np.array([1.0, -1.0]), zero=np.array([0.01, 0.0]), deadband=np.array([0.002, 0.0]),
              backlash=np.array([0.0, 0.004]))
    assert g.target(np.array([0.5, 0.3])) == pytest.approx([0.49, -0.3])  # through the zero and the mounting
    assert g.target(np.array([0.501, 0.3]))[0] == pytest.approx(0.49)  # 1 mrad: inside the 2 mrad deadband
    assert g.target(np.array([0.503, 0.3]))[0] == pytest.approx(0.493)  # 3 mrad: acted on
    # The output follows a goal only once the play (4 mrad, 2 either side) is taken up.
    assert g.target(np.array([0.5, 0.301]))[1] == pytest.approx(-0.3)
    assert g.target(np.array([0.5, 0.31]))[1] == pytest.approx(-0.31 + 0.002)
    assert g.reading(np.array([0.49, -0.3])) == pytest.approx([0.5, 0.3])
    assert g.rate(np.array([1.0, 1.0])) == pytest.approx([1.0, -1.0])


def test_an_imu_board_reads_its_samples_late_by_a_fraction_and_turned_by_its_mount():
    from backends.plant_effects import ImuBoard

    board = ImuBoard((0.0, 0.0), (0.01, 0.0, 0.0), latency=1.5)
    level = np.array([1.0, 0.0, 0.0, 0.0])
    out = [board.sense(np.array([float(k), 0.0, 0.0]), np.zeros(3), level)[0][0] for k in range(5)]
    # Samples 0, 1, 2, 3, 4 read 1.5 samples late (the first ones as the oldest there is), plus the bias.
    assert out == pytest.approx([0.01, 0.01, 0.51, 1.51, 2.51])
    mounted = ImuBoard((0.02, -0.015), (0.0, 0.0, 0.0), latency=0.0)
    turn = quat_to_mat(mounted.sense(np.zeros(3), np.zeros(3), level)[2])
    assert turn[2, 1] == pytest.approx(0.02, abs=1e-4) and turn[0, 2] == pytest.approx(-0.015, abs=1e-4)


def test_the_simulation_on_a_plant_reads_and_acts_through_its_gears_board_and_latency(surena):
    """The simulation given a plant is the robot the virtual robot hides: its encoders read
    through the zero offsets and a reversed mounting, its goals act through them, its IMU reads
    through the board's mount, and its goals act a command latency late."""
    from app.lab.pushtest import PushTestSpec, compilable
    from backends.base import PushRequest
    from backends.mujoco_backend import MuJoCoBackend

    model = build_model(surena, shared=True)
    knee, elbow = surena.joints.index("l_knee"), surena.joints.index("r_elbow")
    spec = {"joints": {"zero_offset_rad": {"l_knee": 0.03}, "reversed": ["r_elbow"]},
            "imu": {"tilt_bias_rad": [0.02, -0.015]}}
    plant = plant_from_dict(spec, surena, model)
    plain, planted = MuJoCoBackend(surena), MuJoCoBackend(surena, plant=plant)
    o0, o1 = plain.reset(), planted.reset()  # the same true standing pose
    assert o1.q[knee] - o0.q[knee] == pytest.approx(0.03, abs=1e-9)
    assert o1.q[elbow] == pytest.approx(-o0.q[elbow]) and abs(o0.q[elbow]) > 0.1
    turn = quat_to_mat(o0.imu_quat).T @ quat_to_mat(o1.imu_quat)
    assert turn[2, 1] == pytest.approx(0.02, abs=1e-3) and turn[0, 2] == pytest.approx(-0.015, abs=1e-3)
    goal = Command(np.array(surena.nominal_vector()))
    for _ in range(100):
        plain.step(goal)
        planted.step(goal)
    true0, true1 = (b.data.qpos[b.rm.qpos_adr] for b in (plain, planted))
    assert true1[knee] - true0[knee] == pytest.approx(-0.03, abs=0.005)  # the knee stands where its goal less its zero is
    assert true1[elbow] > true0[elbow] + 0.3  # a reversed elbow bends the other way (to its limit: 0.1 rad)
    plain.close()
    planted.close()
    # 15 ms of command latency at 10 ms ticks of 2 ms substeps: a goal acts from 3 substeps into the next tick.
    late = MuJoCoBackend(surena, plant=plant_from_dict({"bus": {"command_latency_s": 0.015}}, surena, model))
    late.reset()
    act = late.rm.actuator_ids[knee]
    before = float(late.data.ctrl[act])
    moved = goal.q_target.copy()
    moved[knee] += 0.05
    late.step(Command(moved))
    assert late.data.ctrl[act] == pytest.approx(before)
    late.step(Command(moved))
    assert late.data.ctrl[act] == pytest.approx(before + 0.05)
    late.close()
    # Such a plant runs in the Python loop; one whose values all live in the model stays compiled.
    push = PushRequest(impulse=0.3)
    assert not compilable(PushTestSpec(push=push, plant=plant))
    servo_only = plant_from_dict({"torso": {"mass_kg": nominal_plant(surena, model).torso_mass_kg}}, surena, model)
    assert compilable(PushTestSpec(push=push, plant=servo_only))
