"""``pushlab identify`` against the virtual robot with a hidden plant, each in its own process
(the virtual robot keeps its own clock and CPU share, as a robot does): the plant it reports
against the one the virtual robot drew (``--print-plant``), key by key."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
from support import REPO, start_virtual_robot, stop_virtual_robot

from backends.plant import found_for

pytest.importorskip("dynamixel_sdk")


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=timeout)


def test_identify_refuses_to_move_the_robot_without_arm():
    r = _cli("identify", "--port", "/dev/null")
    assert r.returncode != 0 and "--arm" in r.stderr, r.stderr


def test_experiments_refuse_a_robot_that_is_not_standing(surena):
    """Every experiment's fall check is from where it starts, so a robot lying on the floor
    must be refused before the first one (seen: identify fitted a lying robot's torso as
    -0.94 kg after a transfer left it fallen)."""
    from app.lab.identify import Experimenter, IdentifyError
    from backends.base import PushRequest
    from backends.dynamixel.backend import DynamixelBackend
    from backends.dynamixel.config import dynamixel_config
    from backends.dynamixel.push_rig import PushRig
    from backends.dynamixel.virtual import VirtualRobot
    from controller.model import RobotModel
    from controller.types import Command

    robot = VirtualRobot(surena)
    robot.start()
    b = DynamixelBackend(surena, dynamixel_config(surena, port=robot.device))
    try:
        b.reset()
        b.arm()
        rm = RobotModel(surena)
        Experimenter(b, surena, rm)  # standing: taken
        PushRig.find(b).push(PushRequest(impulse=3.0, duration=0.1, direction_deg=0.0))  # far past the limit
        # 2 s of the robot's own time, however fast this loop runs: the virtual robot keeps to
        # the wall clock, and 150 unpaced ticks were 1.5 s of it on one machine, the robot still
        # falling (32 deg)
        pushed_at, give_up = robot.ground_truth().time, time.monotonic() + 60.0
        while robot.ground_truth().time < pushed_at + 2.0 and time.monotonic() < give_up:
            b.step(Command(surena.nominal_vector()))
            time.sleep(surena.control_period_s)
        assert robot.ground_truth().tilt > math.radians(45)
        with pytest.raises(IdentifyError, match="not standing"):
            Experimenter(b, surena, rm)
        assert not b.armed  # and the torque went off
    finally:
        b.close()
        robot.stop()


def test_the_lean_leaves_a_soft_robot_standing_and_its_fall_check_allows_the_lean_asked(surena):
    """random:58446 has sagittal ankles at 0.65 of the model's stiffness (the range's floor):
    leaning the torso 9 deg on the hips (8 and the dither) tilted its IMU 17.5 deg, the fall
    check (20 deg) stopped identify there, and with that check out of the way the robot went
    over backwards within 2 s of the lean's end (2026-12-24). The lean is now 6 deg (16 deg on
    the IMU from where identify started, 11 beyond the lean asked, with the levels; a slow
    sinusoid since 2026-12-25), and the fall check counts only the tilt beyond the lean asked
    for: checked last, on a reading turned 25 deg."""
    import mujoco

    from app.lab.identify import Experimenter, IdentifyError, _tilt
    from backends.dynamixel.backend import DynamixelBackend
    from backends.dynamixel.config import dynamixel_config
    from backends.dynamixel.virtual import VirtualRobot
    from controller.model import RobotModel

    robot = VirtualRobot(surena, plant="random:58446")
    robot.start()
    b = DynamixelBackend(surena, dataclasses.replace(dynamixel_config(surena, port=robot.device), read_current=True))
    try:
        b.reset()
        b.arm()
        ex = Experimenter(b, surena, RobotModel(surena))
        ex.to_nominal()
        up0, tilt0 = _tilt(b.sense().imu_quat), robot.ground_truth().tilt
        trace = ex.lean(*ex.hip_pitch())
        leaned = max(math.degrees(math.acos(min(1.0, float(_tilt(q) @ up0)))) for q in trace.quat)
        ex.run("back to nominal", lambda t: ex.q_nominal, 2.0)  # where the robot fell before
        assert b.armed
        tilt = robot.ground_truth().tilt
        print(f"tilt {math.degrees(tilt0):.1f} deg before the lean, {math.degrees(tilt):.1f} after")
        assert abs(tilt - tilt0) < math.radians(3), (math.degrees(tilt0), math.degrees(tilt))
        obs = b.sense()
        turned = np.zeros(4)
        mujoco.mju_mulQuat(turned, np.array([math.cos(math.radians(12.5)), math.sin(math.radians(12.5)), 0, 0]),
                           obs.imu_quat)
        reading = dataclasses.replace(obs, imu_quat=turned)
        ex._check(reading, "lean", math.radians(10))  # 25 deg, 10 of them asked: 15 beyond, under 20
        assert b.armed
        with pytest.raises(IdentifyError, match="tilted 2[4-6] deg"):
            ex._check(reading, "lean")
        assert not b.armed  # and the torque went off
    finally:
        b.close()
        robot.stop()
    print(f"the IMU leaned up to {leaned:.1f} deg")
    assert leaned > ex.ex.lean_deg  # the torso leaned: the experiment moved the robot


@pytest.mark.slow
def test_identify_finds_a_random_hidden_plant(tmp_path):
    """One plant drawn at random each run (the seed is printed: rerun with it to reproduce).

    Measured (2026-12-21; surena_mini, 16 servo groups per plant): stiffness 0.87-1.05 of the
    hidden one with sharp steps (random:5; the knees worst), but 0.62-1.04 when every step was
    ramped (random:12: a light joint has followed a 50 ms ramp before the current says much,
    so only steps that would tip the robot are ramped now); backlash within 0.15 deg; torso mass
    0.89-0.98; gyro bias within 0.08 deg/s; the bus's response within 0.3 ms. 2026-12-24, four
    more plants (random:4242, 77, 9001, 31337; ``pushlab identify`` on the virtual robot): every
    group's stiffness within 11 % (0.89-1.06, a head or shoulder group the worst), torso mass
    0.895-1.01 (random:77 the one outside 10 %), gyro bias within 0.14 deg/s, the response
    within 0.15 ms. The stiffness bound (20 %) keeps a margin over the worst seen (0.87); the
    mass's (15 %) over 0.895: the issue's 10 % on the mass is not met on every plant.
    2026-12-24, later: random:58446 fell to the lean (the test above); with the lean at 6 deg
    and the mass fitted on the fitted servos (it was on the model's), seven plants (58446, 77,
    5, 4242, 9001, 31337, 12) gave the torso mass 0.95-1.12 (it was 0.87-0.94 on the first
    three) with 5-10x less torque error; stiffness 0.90-1.06. With the lean before the steps
    (58446, 77, 5, 4242, 31337): mass 0.97-1.07, stiffness 0.88-1.05. With the waist's slow
    turn (six plants: 4242, 77, 58446, 5, 31337, 12): the IMU's mounting tilt within 0.06 deg
    of the hidden one, the torso's CoM across the waist's axis within 1.3 mm. The bounds (0.3
    deg: the issue's; 3 mm) keep a margin over those. 2026-12-25: the lean is a slow sinusoid
    with a dither on the legs (the levels' windows had caught the sway each move set off, and
    friction the replay does not know stiffened the legs): nine plants (77, 4242, 31337, 5,
    58446, 9001, 12, 271828, 1585) gave the torso mass 1.001-1.025 of the hidden one (the same
    recordings' levels gave 0.965-1.057), so the bound is now the issue's 10 %.
    """
    seed = random.SystemRandom().randrange(1, 10**6)
    print(f"hidden plant: random:{seed}")
    truth = json.loads(_cli("virtual-robot", "--plant", f"random:{seed}", "--print-plant").stdout)
    vr, device = start_virtual_robot("--plant", f"random:{seed}")
    try:
        out = tmp_path / "plant.toml"
        r = _cli("identify", "--port", device, "--arm", "--json", "-o", str(out), timeout=900)
    finally:
        stop_virtual_robot(vr)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout)
    plant = result["plant"]
    print(json.dumps(result["fit"], indent=1)[:4000])
    # The same keys and units as the virtual robot's --print-plant.
    assert set(plant) == set(truth) and set(plant["servo"]) == set(truth["servo"])
    for g, hidden in truth["servo"].items():
        found = plant["servo"][g]
        assert set(found) == set(hidden)
        ratio = found["stiffness_Nm_per_rad"] / hidden["stiffness_Nm_per_rad"]
        print(f"{g}: stiffness {ratio:.3f} of the hidden plant's")
        assert 0.8 < ratio < 1.2, (g, ratio)
        assert abs(found["backlash_rad"] - hidden["backlash_rad"]) < math.radians(0.3), g
    # Damping and friction from the sways (2026-12-25, ten plants: 5, 77, 4242, 9001, 73246,
    # 486394, 367275, 1585, 208489, 942683): where found (the head, the arms, the waist, mostly
    # the sagittal hips: the groups whose own servos make most of their sway's rate) 0.90-1.26 of
    # the hidden damping, their friction within 0.032 N*m; the knees, hip yaws, ankles and lateral hips keep the model's.
    # The bounds keep a margin over those.
    found = [g for g in truth["servo"] if found_for(result, g, "damping_Nms_per_rad")]
    print("damping found for", found)
    # 8 or 9 groups were found on each plant; at least 6 of the 8 free of the floor, to spare.
    assert "servo.*.damping_Nms_per_rad" in result["identified"] and len(found) >= 6, found
    for g in found:
        ratio = plant["servo"][g]["damping_Nms_per_rad"] / truth["servo"][g]["damping_Nms_per_rad"]
        rubbing = plant["servo"][g]["friction_Nm"] - truth["servo"][g]["friction_Nm"]
        print(f"{g}: damping {ratio:.3f} of the hidden plant's, friction {rubbing:+.4f} N*m off")
        assert 0.7 < ratio < 1.35, (g, ratio)
        assert abs(rubbing) < 0.05, (g, rubbing)
    mass = plant["torso"]["mass_kg"] / truth["torso"]["mass_kg"]
    print(f"torso mass {mass:.3f} of the hidden plant's")
    assert 0.9 < mass < 1.1, mass
    for found, hidden in zip(plant["imu"]["gyro_bias_rad_s"], truth["imu"]["gyro_bias_rad_s"], strict=True):
        assert abs(found - hidden) < math.radians(0.3)
    assert abs(plant["bus"]["response_delay_s"] - truth["bus"]["response_delay_s"]) < 0.01  # one tick
    for found, hidden in zip(plant["imu"]["tilt_bias_rad"], truth["imu"]["tilt_bias_rad"], strict=True):
        print(f"IMU tilt {math.degrees(found):+.2f} deg, hidden {math.degrees(hidden):+.2f}")
        assert abs(found - hidden) < math.radians(0.3)
    com = (plant["torso"]["com_offset_m"][1], truth["torso"]["com_offset_m"][1])
    print(f"torso CoM across the waist: {1e3 * com[0]:+.1f} mm, hidden {1e3 * com[1]:+.1f}")
    assert abs(com[0] - com[1]) < 0.003
    assert {"imu.tilt_bias_rad", "torso.com_offset_m[y]"} <= set(result["identified"])
    assert "servo.*.stiffness_Nm_per_rad" in result["identified"] and "torso.mass_kg" in result["identified"]
    # The plant file it wrote reads back as the same plant.
    written = tomllib.loads(out.read_text())
    assert written["servo"] == {g: {k: v for k, v in s.items() if v is not None} for g, s in plant["servo"].items()}
    assert written["torso"]["mass_kg"] == plant["torso"]["mass_kg"]
    # With how it was found: what the dashboard shows beside the robot (serve --plant FILE).
    assert written["fit"] == result["fit"] and written["identified"] == result["identified"]


def test_the_imu_turns_on_the_joints_of_its_own_body(surena, op3):
    """The turn that finds the IMU's tilt uses a joint of the body the IMU is on: the torso's
    waist yaw on surena_mini; none on the OP3, whose IMU is on the floating base."""
    from app.lab.identify import imu_body_joints
    from controller.model import RobotModel

    assert [surena.joints[j] for j in imu_body_joints(surena, RobotModel(surena))] == ["waist_yaw"]
    assert imu_body_joints(op3, RobotModel(op3)) == []
