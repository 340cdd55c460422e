"""The stepping strategy's parts: config, leg IK, the commanded step and the estimator's frame.

What these show is that a step can be taken and tracked. Whether stepping recovers
pushes beyond the ankle+hip+arm limit is a separate, measured question (README).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from support import PAPER, STEP, push

from app.lab.metrics import feet_tolerance_m
from app.lab.pushtest import PushTestResult, PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import MuJoCoBackend, Realism
from controller.balance import BalanceController, parse_strategies
from controller.config import load_robot_config, parse_robot_config
from controller.errors import ConfigError
from controller.limits import capture_limits
from controller.model import RobotModel
from controller.stepping import LegIK, Stepper, axis_rotation
from research import single_support as single
from research import step_capability as cap
from robots import resolve_robot


def test_stepping_config_is_validated(surena):
    raw = tomllib.loads(surena.config_path.read_text())
    base = surena.config_path.parent
    bad_leg = {**raw, "stepping": {**raw["stepping"], "legs": [raw["stepping"]["legs"][0][:5],
                                                              raw["stepping"]["legs"][1]]}}
    with pytest.raises(ConfigError, match=r"stepping.legs\[0\]: six joint names"):
        parse_robot_config(bad_leg, base_dir=base)
    shared = {**raw, "stepping": {**raw["stepping"], "legs": [raw["stepping"]["legs"][0]] * 2}}
    with pytest.raises(ConfigError, match="in both legs"):
        parse_robot_config(shared, base_dir=base)
    with pytest.raises(ConfigError, match="swing_time_s"):
        parse_robot_config({**raw, "stepping": {**raw["stepping"], "swing_time_s": 0.0}}, base_dir=base)
    for key, value, message in (("max_steps", 1.5, "not a whole number"), ("yaw_hold", 1.2, "yaw_hold"),
                                ("landing_kp", -1.0, "landing_kp"), ("min_outward_m", 0.2, "more than max_outward_m")):
        with pytest.raises(ConfigError, match=message):
            parse_robot_config({**raw, "stepping": {**raw["stepping"], key: value}}, base_dir=base)
    with pytest.raises(ConfigError, match="unknown strategy"):
        parse_strategies("ankle,leap")
    assert parse_strategies(STEP) == {"ankle", "hip", "arm", "step"}


def test_a_stepping_file_lays_its_values_over_the_robots_own(surena, tmp_path):
    """--stepping FILE: a [stepping] and/or [stepping.backward] table over the robot's own,
    validated as the robot's would be; a bad value or key is an error naming the file."""

    sim = surena.config_path.parent / "stepping-sim.toml"
    tables = tomllib.loads(sim.read_text())["stepping"]
    forward = {k: v for k, v in tables.items() if k != "backward"}
    loaded = load_robot_config(surena.config_path, stepping=sim)
    sc, back = loaded.stepping, loaded.stepping.toward(back=True)
    assert loaded.stepping_path == sim and back is not sc
    assert {k: getattr(sc, k) for k in forward} == forward
    assert {k: getattr(back, k) for k in tables["backward"]} == tables["backward"]
    # A key the file leaves out is the robot's; the backward table's are over the file's [stepping].
    assert sc.max_steps == surena.stepping.max_steps and sc.legs == surena.stepping.legs
    assert back.lateral_steps == surena.stepping.lateral_steps
    assert surena.stepping.backward is None and surena.stepping_path is None

    over = tmp_path / "over.toml"
    over.write_text("[stepping]\nswing_time_s = 0.3\n")
    sc = load_robot_config(surena.config_path, stepping=over).stepping
    assert sc.swing_time_s == 0.3 and sc.max_forward_m == surena.stepping.max_forward_m and sc.backward is None
    for text, message in (("[stepping]\nswing_time_s = 9.0\n", r"over.toml: stepping.swing_time_s = 9.0 is outside"),
                          ("[stepping]\nwobble = 1\n", r"over.toml: stepping: unknown key\(s\) wobble"),
                          ("[stepping.backward]\nmax_backward_m = 0.0\n", r"over.toml: stepping.backward.max_backward_m"),
                          ("[stepping.backward]\nmax_forward_m = 0.2\n", r"over.toml: stepping.backward: unknown key"),
                          ("[gains]\nkp = 1\n", r"over.toml: unknown key\(s\) gains"),
                          ("[stepping\n", r"over.toml: not valid TOML")):
        over.write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_robot_config(surena.config_path, stepping=over)
    with pytest.raises(ConfigError, match="stepping file not found"):
        load_robot_config(surena.config_path, stepping=tmp_path / "none.toml")


def test_a_backward_profile_overrides_the_forward_one_for_steps_back(surena):
    raw = tomllib.loads(surena.config_path.read_text())
    base = surena.config_path.parent
    forward = {k: v for k, v in raw["stepping"].items() if k != "backward"}
    back = {"max_backward_m": 0.14, "swing_time_s": 0.3, "swing_pitch_rad": 0.3, "sink_m": 0.0}
    sc = parse_robot_config({**raw, "stepping": {**forward, "backward": back}}, base_dir=base).stepping
    b = sc.toward(back=True)
    assert (b.max_backward_m, b.swing_time_s, b.swing_pitch_rad, b.sink_m) == (0.14, 0.3, 0.3, 0.0)
    # Every other key is the forward profile's; forward steps do not see the backward one.
    assert b.step_height_m == sc.step_height_m and b.landing_kp == sc.landing_kp and b.legs == sc.legs
    assert sc.toward(back=False) is sc and sc.swing_time_s == forward["swing_time_s"]
    # Without a backward table, one profile serves both ways.
    one = parse_robot_config({**raw, "stepping": forward}, base_dir=base).stepping
    assert one.backward is None and one.toward(back=True) is one
    for table, message in (({**back, "max_forward_m": 0.2}, r"stepping.backward: unknown key"),
                           ({**back, "legs": forward["legs"]}, r"stepping.backward: unknown key"),
                           ({**back, "max_backward_m": 0.0}, r"stepping.backward.max_backward_m"),
                           ({**back, "swing_pitch_rad": 2.0}, r"stepping.backward.swing_pitch_rad"),
                           ({**back, "landing_lean_rad": -1.0}, r"stepping.backward.landing_lean_rad"),
                           ({**back, "trigger_pitch_rad": -0.1}, r"stepping.backward.trigger_pitch_rad")):
        with pytest.raises(ConfigError, match=message):
            parse_robot_config({**raw, "stepping": {**forward, "backward": table}}, base_dir=base)
    with pytest.raises(ConfigError, match=r"stepping.backward: expected dict"):
        parse_robot_config({**raw, "stepping": {**forward, "backward": 1.0}}, base_dir=base)


def test_keyframes_are_validated_row_by_row(surena):
    """A keyframed step's rows: seven numbers each, every one within its bound, and as many
    soft rows as rows; a bad row is an error naming the set, the row and the column."""
    raw = tomllib.loads(surena.config_path.read_text())
    base = surena.config_path.parent
    forward = {k: v for k, v in raw["stepping"].items() if k != "backward"}
    rows = [[0.01, -0.02, 0.1, -0.1, -0.05, 0.02, 0.3], [0.0, 0.0, 0.0, 0.0, -0.12, 0.0, 0.0]]
    back = {"max_backward_m": 0.15, "keyframes": rows, "keyframe_s": 0.06}
    b = parse_robot_config({**raw, "stepping": {**forward, "backward": back}}, base_dir=base).stepping.toward(True)
    assert b.keyframes == tuple(tuple(r) for r in rows) and b.keyframe_s == 0.06 and b.keyframes_soft == ()
    assert parse_robot_config({**raw, "stepping": forward}, base_dir=base).stepping.keyframes == ()
    for table, message in (({**back, "keyframes": [rows[0][:6]]}, r"keyframes\[0\]: 7 numbers, pelvis_in_m"),
                           ({**back, "keyframes": [rows[0], [*rows[1][:4], -0.5, 0.0, 0.0]]},
                            r"keyframes\[1\]: swing_forward_m = -0.5 is outside \[-0.4, 0.4\]"),
                           ({**back, "keyframes": [[True, *rows[0][1:]]]}, r"keyframes\[0\]: 7 numbers"),
                           ({**back, "keyframes": [rows[0]] * 21}, r"keyframes: at most 20 rows"),
                           ({**back, "keyframes": 1.0}, r"stepping.backward.keyframes: expected list"),
                           ({**back, "keyframe_s": 0.0}, r"stepping.backward.keyframe_s"),
                           ({**back, "keyframes_soft": rows[:1]}, r"keyframes_soft: as many rows as keyframes \(2\)"),
                           ({**back, "keyframes_soft": [rows[0], [0.5, *rows[1][1:]]]},
                            r"keyframes_soft\[1\]: pelvis_in_m = 0.5")):
        with pytest.raises(ConfigError, match=message):
            parse_robot_config({**raw, "stepping": {**forward, "backward": table}}, base_dir=base)


def test_leg_ik_reaches_reachable_foot_poses(any_robot):
    rm = RobotModel(any_robot)
    ik = LegIK(rm, any_robot.stepping.legs)
    for foot in (0, 1):
        q0 = rm.q_nominal[ik.joint_index[foot]]
        p0, r0 = ik.foot_pose(foot, q0)
        for dp in ((0.04, 0.0, 0.02), (-0.03, 0.0, 0.02), (0.0, 0.02, 0.03)):
            q, err = ik.solve(foot, q0, p0 + np.array(dp), r0, iterations=30)
            p, r = ik.foot_pose(foot, q)
            assert err < 1e-3 and np.linalg.norm(p - p0 - dp) < 1e-3 and np.allclose(r, r0, atol=5e-3), (foot, dp)
            knee = q[3]
            assert knee * rm.q_nominal[ik.joint_index[foot][3]] >= 0.0  # bent the nominal way, never hyperextended
        # Out of reach: the best it can do, inside the joint limits, without blowing up.
        q, err = ik.solve(foot, q0, p0 + np.array([0.3, 0.0, -0.2]), r0)
        assert err > 0.05 and np.all(q >= rm.q_min[ik.joint_index[foot]] - 1e-12)
        assert np.all(q <= rm.q_max[ik.joint_index[foot]] + 1e-12)


RECOVERY_STEP_NS = {"surena_mini": 2.0, "robotis_op3": 1.8}  # forward pushes neither stands without a step


def test_a_recovery_step_lands_where_the_estimator_puts_it(any_robot):
    """A forward push the ankle, hip and arms cannot stop: the stepper lifts the left foot,
    swings it forward and sets it down (a planned swing on both robots); once its sole is flat
    the estimator re-anchors it; the support polygon and the CP reference move with the feet
    and the legs balance the robot on them. The estimated step (one foot from the other) is
    the true one to within 3 cm when the landing ends: the feet slide under such a push, and
    the estimator holds its frame by the foot that held it (``kernels.estimate``)."""

    b = MuJoCoBackend(any_robot)
    obs = b.reset()
    ctrl = BalanceController(any_robot, robot_model=b.rm, strategies=STEP)
    ctrl.reset(obs.q)
    stepper = ctrl.stepper
    standing = b.rm.standing_pose().support_polygon
    soles = [b.rm.sole_geom_ids[b.rm.sole_foot == f] for f in (0, 1)]

    def sole_xy(f: int) -> np.ndarray:
        return b.data.geom_xpos[soles[f], :2].mean(axis=0)

    stand_z = float(b.data.geom_xpos[soles[0], 2].mean())
    lifted, phases, landed = 0.0, [], None
    for k in range(350):
        if k == 50:
            b.push(PushRequest(impulse=RECOVERY_STEP_NS[any_robot.name], duration=0.1, direction_deg=0.0))
        step = ctrl.step(obs)
        obs = b.step(step.command)
        assert not b.ground_truth().fallen, k
        lifted = max(lifted, float(b.data.geom_xpos[soles[0], 2].mean()) - stand_z)
        if not phases or phases[-1] != stepper.phase:
            phases.append(stepper.phase)
            if phases[-2:] in (["landing", "balance"], ["landing", "idle"]):  # the landing has ended
                anchors = ctrl.estimator.foot_anchors
                landed = (anchors[0] - anchors[1], sole_xy(0) - sole_xy(1), ctrl.cp_ref.copy(),
                          step.support_polygon)
    # A planned step balances on through the legs.
    assert phases == ["idle", "swing", "landing", "balance"], phases
    assert stepper.steps == 1
    assert lifted > 0.005  # the foot left the ground
    estimated, true, cp_ref, polygon = landed
    assert np.linalg.norm(estimated - true) < 0.03, (estimated, true)
    assert true[0] > 0.05  # it went forward
    assert cp_ref[0] > 0.03  # the reference moved with the feet
    assert polygon[:, 0].max() > standing[:, 0].max() + 0.04
    final = b.ground_truth()
    assert np.linalg.norm(final.com_vel[:2]) < 0.05  # and the robot came to rest on them


def test_a_held_landing_hands_the_legs_back_to_the_balance_laws(surena):
    """With landing_kp = landing_kd = 0 the landed pose is held for landing_s, then it becomes
    the balance controller's nominal pose and the legs are the laws' again (phase idle)."""

    held = dataclasses.replace(surena, stepping=dataclasses.replace(surena.stepping, landing_kp=0.0, landing_kd=0.0))
    b = MuJoCoBackend(held)
    obs = b.reset()
    ctrl = BalanceController(held, robot_model=b.rm, strategies=STEP)
    ctrl.reset(obs.q)
    phases, nominal = [], ctrl._q_base.copy()
    for k in range(200):
        if k == 50:
            b.push(PushRequest(impulse=1.9, duration=0.1))
        step = ctrl.step(obs)
        obs = b.step(step.command)
        if not phases or phases[-1] != ctrl.stepper.phase:
            phases.append(ctrl.stepper.phase)
        if phases[-2:] == ["landing", "idle"]:
            break
    assert phases == ["idle", "swing", "landing", "idle"], phases
    legs = np.concatenate(ctrl.stepper.ik.joint_index)
    assert np.abs(ctrl._q_base[legs] - nominal[legs]).max() > 0.1  # the landed pose is the new nominal
    assert ctrl.stepper.unanchored_foot is None and ctrl.cp_ref[0] > 0.03


def test_a_foot_that_slides_without_a_step_is_a_slip_with_stepping_on(surena):
    """Scoring: with the stepping strategy on, a foot may move only if a step moved it."""

    strategies = {"ankle", "hip", "arm", "step"}
    assert feet_tolerance_m(surena, strategies, steps=0) == surena.feet_tolerance_m
    assert feet_tolerance_m(surena, strategies, steps=1) == math.inf
    assert feet_tolerance_m(surena, {"ankle", "hip", "arm"}, steps=1) == surena.feet_tolerance_m


def test_stepping_is_off_unless_asked_and_the_paper_controller_is_unchanged(surena):

    r = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=1.5, duration=0.02), seconds=3))
    assert r.recovered and r.steps == 0 and r.feet_displacement_m < 0.005
    no_section = dataclasses.replace(surena, stepping=None)
    ctrl = BalanceController(no_section, strategies="ankle,step")
    assert ctrl.stepper is None  # a robot without [stepping] just does not step


def test_one_step_saves_pushes_the_paper_controller_cannot(surena):
    """The stepping strategy, as ``pushlab push-test --strategies ankle,hip,arm,step`` runs it
    (the estimator, encoders and IMU; its own trigger): no step for a 1.5 N*s forward push,
    which the paper's controller stands alone; one step, and the robot recovers, at 2.0 and
    2.1 N*s (95 % of the ankle+hip+arm capture limit of ``pushlab limits``), from which the
    paper's controller (ankle, hip, arms) falls. And the experiment behind it
    (research.step_capability): with the simulation's own pelvis pose for the swing's IK, one
    fixed step stands 2.05 N*s, the foot 15+ cm ahead.

    Each push is more than 5 % from where its outcome flips (python -m research.margins: the
    paper's controller falls from 1.80 N*s; the step recovers 1.87-2.22, and 1.6-1.84 but
    1.73; the fixed step stands 1.9-2.25). With realism the step's outcome flips from push to push near 1.8 N*s (seed 1:
    recovered at 1.8, not at 1.78 or 1.82), so no realism push is pinned here."""

    small = push(surena, 1.5, 0.0, STEP)
    assert small.recovered and small.steps == 0, small
    limit = capture_limits(surena, duration_s=0.1).directions[0].ankle_hip_arm_Ns
    assert 0.94 * limit < 2.1  # 95 % of the limit
    for impulse in (2.0, 2.1):
        stepped = push(surena, impulse, 0.0, STEP)
        assert stepped.recovered and stepped.steps == 1, (impulse, stepped)
        assert stepped.feet_displacement_m > 0.1, stepped  # a real step, not a shuffle
        alone = push(surena, impulse, 0.0, PAPER)
        assert not alone.recovered and alone.fell_at_s is not None, impulse
    oracle = cap.run(surena, 2.05, cap.SETS["surena_mini"]["fwd_2.2"][0])
    assert oracle["stood"], oracle
    assert oracle["landed"][0][0] > 0.15  # the foot came down 15+ cm ahead


def test_the_op3_gets_no_foot_clear_in_the_time_a_step_has(op3, surena):
    """Why the OP3 takes no step back (README, "Stepping"; research.single_support): standing
    still, both legs lift the left foot 3 cm over 0.2 s with no weight shift first. On its
    straight knees the OP3's sole is not 5 mm clear at the end; ``surena_mini``'s, knees bent,
    is over 10 mm. Lifting over 0.4 s gets the OP3's clear; a 0.12 s weight shift first
    takes its load off the swing foot within 0.25 s of the start."""
    def lift(config, shift_s: float, lift_s: float) -> dict:
        return single.run(config, shift_s=shift_s, shift_share=1.0, lift_s=lift_s, height=0.03, hold_s=0.0,
                           quiet=True)

    op3_fast, surena_fast = lift(op3, 0.0, 0.2), lift(surena, 0.0, 0.2)
    assert op3_fast["clearance_m"] < 0.005, op3_fast
    assert surena_fast["clearance_m"] > 0.010, surena_fast
    assert lift(op3, 0.0, 0.4)["clearance_m"] > 0.005
    shifted = lift(op3, 0.12, 0.2)
    assert shifted["unloaded_at_s"] is not None and shifted["unloaded_at_s"] < 0.25, shifted


def test_one_step_saves_the_op3_too(op3):
    """The OP3's own forward profile, a planned swing: no step at 1.2 N*s forward (its
    controller stands it alone); one step recovers 1.8 N*s and 1.9 N*s, from which its
    controller falls, and 1.9 N*s with a typical robot's imperfections (seed 2; on seed 1 the
    outcome flips 4 % below it).

    More than 5 % from where each outcome flips (python -m research.margins; ``pushlab envelope
    --duration 0.1 --directions 0 --scan 0.8:2.3:0.02``, with the limits of 2026-12-24 whose hip
    swing stops at the fall tilt): the controller falls from 1.64 N*s; the step recovers
    0.8-1.46 and 1.5-2.06 N*s."""

    assert not op3.stepping.keyframes and op3.stepping.toward(back=True).keyframes
    small = push(op3, 1.2, 0.0, STEP)
    assert small.recovered and small.steps == 0, small
    assert capture_limits(op3, duration_s=0.1).directions[0].ankle_hip_arm_Ns < 2.1
    for impulse in (1.8, 1.9):
        stepped = push(op3, impulse, 0.0, STEP)
        assert stepped.recovered and stepped.steps == 1, (impulse, stepped)
        alone = push(op3, impulse, 0.0, PAPER)
        assert not alone.recovered, impulse
    rough = push(op3, 1.9, 0.0, STEP, realism=Realism.typical(seed=2))
    assert rough.recovered and rough.steps == 1, rough


def test_a_keyframed_step_back_saves_the_op3_where_its_controller_falls(op3):
    """The OP3's [stepping.backward], a searched keyframed motion: 0.1 s pushes back of 1.8 and
    2.0 N*s are recovered with one step, the feet 10+ cm apart from where they stood, where ankle,
    hip and arms fall; so is 1.9 N*s with a typical robot's imperfections; a 0.9 N*s push, which
    the controller stands, takes no step.

    More than 5 % from where each outcome flips (python -m research.margins; ``--scan
    0.8:2.3:0.02``): the controller falls from 1.24 N*s back; the step recovers every push of
    1.62-2.14 N*s, and of 0.8-1.0 (above it, to 1.6, only some: the step starts for some pushes
    the controller stands)."""

    assert op3.stepping.toward(back=True).keyframes
    for impulse in (1.8, 2.0):
        stepped = push(op3, impulse, 180.0, STEP)
        assert stepped.recovered and stepped.steps == 1 and stepped.feet_displacement_m > 0.1, stepped
        alone = push(op3, impulse, 180.0, PAPER)
        assert not alone.recovered and alone.fell_at_s is not None, (impulse, alone)
    rough = push(op3, 1.9, 180.0, STEP, realism=Realism.typical(seed=1))
    assert rough.recovered and rough.steps == 1, rough
    small = push(op3, 0.9, 180.0, STEP)
    assert small.recovered and small.steps == 0, small


# A [stepping.backward] profile over surena_mini's forward one (README, "Stepping"): the swing
# foot travels back from lift-off, toe down (swing_pitch_rad), the stance leg holds the height.
BACKWARD = {"sink_m": 0.0, "swing_pitch_rad": 0.4, "max_backward_m": 0.16, "travel_start": 0.0,
            "step_height_m": 0.03, "lead_s": 0.05, "lookahead_s": 0.2, "landing_mix": 0.4}


def test_a_backward_profile_steps_back_and_stronger_knees_land_it(surena, tmp_path):
    """With a backward profile a 2.0 N*s push back (ankle, hip and arms fall from 1.8) makes a
    step back, 13+ cm; the forward profile alone takes none. On surena_mini's 2.5 N*m servos
    the robot still falls: the rear leg lands deeply bent at the knee, and its knee servo
    gives way. The same model with 5 N*m knees (nothing else changed; the controller
    alone falls just the same) stands the push on that step."""

    sc = surena.stepping
    profiled = dataclasses.replace(surena, stepping=dataclasses.replace(
        sc, backward=dataclasses.replace(sc, backward=None, **BACKWARD)))
    for name in ("scene.xml", "surena_mini.xml"):
        shutil.copy(surena.model_path.parent / name, tmp_path / name)
    robot_xml = tmp_path / "surena_mini.xml"
    text = robot_xml.read_text()
    for side in "lr":
        knee = f'<position name="{side}_knee" joint="{side}_knee"/>'
        assert knee in text
        text = text.replace(knee, f'<position name="{side}_knee" joint="{side}_knee" forcerange="-5 5"/>')
    robot_xml.write_text(text)
    strong = dataclasses.replace(profiled, model_path=tmp_path / "scene.xml")

    def back(config, strategies: str) -> PushTestResult:
        return push(config, 2.0, 180.0, strategies)

    stepped = back(profiled, STEP)
    assert stepped.steps == 1 and stepped.feet_displacement_m > 0.13, stepped
    assert not stepped.recovered, stepped
    assert back(surena, STEP).steps == 0  # the shipped profile never steps back
    landed = back(strong, STEP)
    assert landed.recovered and landed.steps == 1 and landed.feet_displacement_m > 0.15, landed
    alone = back(strong, PAPER)
    assert not alone.recovered and alone.fell_at_s is not None, alone


def test_the_simulation_profiles_step_both_ways(surena):
    """robots/surena_mini/stepping-sim.toml: its forward step saves a 2.1 N*s push that ankle,
    hip and arms fall at; its backward profile steps back (robot.toml's never does) for a 2.2 N*s
    push, the feet 15+ cm apart; a push back that ankle, hip and arms stand takes no step.

    More than 5 % from where each outcome flips (python -m research.margins): the paper's
    controller falls from 1.80 N*s forward and 1.73 back; the forward step recovers every push of
    1.60-2.30 N*s. What these profiles do past the 2.21 N*s limit (2.28 forward, 2.31 back by
    bisection) lies within 5 % of where they fall, and back their outcome changes from push to
    push (docs/results/stepping.md), so it is a figure of the docs, not a test's; so is the
    realism run that keeps them out of robot.toml."""

    folder = surena.config_path.parent
    sim = load_robot_config(surena.config_path, stepping=folder / "stepping-sim.toml")
    stepped = push(sim, 2.1, 0.0, STEP)
    assert stepped.recovered and stepped.steps == 1 and stepped.feet_displacement_m > 0.15, stepped
    assert not push(surena, 2.1, 0.0, PAPER).recovered
    back = push(sim, 2.2, 180.0, STEP)
    assert back.steps == 1 and back.feet_displacement_m > 0.15, back
    assert push(surena, 2.2, 180.0, STEP).steps == 0  # the shipped profile never steps back
    small = push(sim, 1.6, 180.0, STEP)
    assert small.recovered and small.steps == 0, small


def test_the_cli_takes_a_stepping_file(surena):
    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "app.cli", "push-test", *args], capture_output=True, text=True,
                              timeout=300)

    folder = surena.config_path.parent
    out = cli("--stepping", str(folder / "stepping-sim.toml"), "--direction-deg", "180", "--impulse", "2.25",
              "--strategies", STEP, "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["recovered"] and result["steps"] == 1, result
    bad = cli("--stepping", str(folder / "gains-hardware.toml"), "--impulse", "1")
    assert bad.returncode == 2 and "gains-hardware.toml: unknown key(s)" in bad.stderr, bad.stderr


def test_keyframe_rows_become_leg_angles_that_put_pelvis_and_feet_where_they_say(any_robot):
    """Each keyframe row, for either swing foot: the leg angles the stepper plays put the swing
    foot where the row says relative to the stance foot, and the pelvis at the row's offset
    and turn (mirrored for the right foot: ``pelvis_in_m`` toward the stance foot, a positive
    roll raising the stance-side hip)."""

    rows = ((0.01, -0.02, 0.1, -0.1, -0.05, 0.02, 0.3), (0.02, -0.03, -0.15, 0.2, -0.08, 0.0, -0.2))
    sc = dataclasses.replace(any_robot.stepping, keyframes=rows)
    rm = RobotModel(any_robot)
    stepper = Stepper(any_robot, rm, (0.01, 0.01))
    ik = stepper.ik
    feet0 = [ik.foot_pose(f, rm.q_nominal[ik.joint_index[f]]) for f in (0, 1)]
    for swing in (0, 1):
        stance = 1 - swing
        side = 1.0 if feet0[stance][0][1] > feet0[swing][0][1] else -1.0
        knots = stepper.keyframe_knots(sc, swing)
        assert knots.shape == (len(rows), 2, 6)
        for (dy, dz, roll, pitch, dx, up, toe), q in zip(rows, knots, strict=True):
            (p_st, r_st), (p_sw, r_sw) = ik.foot_pose(stance, q[stance]), ik.foot_pose(swing, q[swing])
            turn = feet0[stance][1] @ r_st.T  # the pelvis turn that keeps the stance foot as it stood
            want = axis_rotation(np.array([1.0, 0.0, 0.0]), side * roll) @ axis_rotation(np.array([0.0, 1.0, 0.0]),
                                                                                           pitch)
            assert np.allclose(turn, want, atol=2e-3), (swing, roll, pitch)
            offset = feet0[stance][0] - turn @ p_st
            assert np.allclose(offset, (0.0, side * dy, dz), atol=1e-3), (swing, offset)
            assert np.allclose(turn @ p_sw + offset, feet0[swing][0] + np.array([dx, 0.0, up]), atol=1e-3)
            sole = axis_rotation(np.array([0.0, 1.0, 0.0]), toe) @ feet0[swing][1]
            assert np.allclose(turn @ r_sw, sole, atol=2e-3), (swing, toe)


def test_each_robots_gated_file_gates_its_shipped_step_and_changes_nothing_else(surena, op3):
    """``stepping-gated.toml`` of ``surena_mini`` and of the OP3: the shipped profiles with the
    trigger gated on the CP leaving the polygon (``trigger_cp_edge_m = 0``), every other value
    the robot's own, so that what step-check measures against the shipped step is the gate."""
    for robot in (surena, op3):
        gated = resolve_robot(robot.name, model=robot.model_path,
                              stepping=robot.config_path.parent / "stepping-gated.toml")
        for back in (False, True):
            shipped, gate = robot.stepping.toward(back=back), gated.stepping.toward(back=back)
            assert shipped.trigger_cp_edge_m > 0.0 and gate.trigger_cp_edge_m == 0.0, robot.name
            assert dataclasses.replace(gate, trigger_cp_edge_m=shipped.trigger_cp_edge_m,
                                       backward=shipped.backward) == shipped, robot.name


def test_a_step_only_once_the_cp_leaves_the_polygon_loses_no_push_ankle_hip_and_arms_stand(op3):
    """``trigger_cp_edge_m = 0`` (``stepping-gated.toml``): the OP3's steps start only once the
    CP itself, as the state has it, is beyond the support polygon; the look-ahead on its rate
    alone steps for short pushes that ankle, hip and arms stand, and falls.

    Over 0.05 s back, ankle, hip and arms recover 0.6-1.08 N*s; the shipped step only
    0.6-0.64; gated, 0.6-1.08 and, with one step, 1.42-1.82, where the controller falls
    (``pushlab envelope --duration 0.05 --directions 180 --scan 0.6:1.9:0.02``; each push
    below 10 % or more inside its band). Then ``pushlab step-check``'s 30 push shapes and the
    ball (seed 1), at 0.4-1.2 of each one's no-step limit: no push that ankle, hip and arms
    recover with 10 % to spare (the next share recovered too) falls with the gated step; 7
    are saved from a fall (of 279)."""
    from app.lab.stepcheck import step_check

    gated = resolve_robot("robotis_op3", model=op3.model_path,
                          stepping=op3.config_path.parent / "stepping-gated.toml")
    assert gated.stepping.trigger_cp_edge_m == 0.0 and gated.stepping.toward(back=True).trigger_cp_edge_m == 0.0
    assert op3.stepping.trigger_cp_edge_m == 1.0  # the shipped profiles: wherever the CP is
    assert push(op3, 0.85, 180.0, PAPER, duration=0.05).recovered
    assert not push(op3, 0.85, 180.0, STEP, duration=0.05).recovered
    assert push(gated, 0.85, 180.0, STEP, duration=0.05).recovered
    hard = push(gated, 1.6, 180.0, STEP, duration=0.05)
    assert hard.recovered and hard.steps == 1, hard
    assert not push(op3, 1.6, 180.0, PAPER, duration=0.05).recovered

    check = step_check(gated, shapes=30, seed=1, workers=2)
    assert len(check["rows"]) == 31 and check["rows"][-1]["duration_s"] is None  # the ball, last
    durations = [r["duration_s"] for r in check["rows"][:-1]]
    assert min(durations) >= 0.05 and max(durations) <= 0.3
    kept = 0
    for row in check["rows"]:
        without, with_step = row["without_step"], row["with_step"]
        for i in range(len(without) - 1):
            if without[i] == without[i + 1] == "recovered":
                kept += 1
                assert with_step[i] != "fell", (row, check["shares"][i])
    assert kept > 30  # the check had pushes to keep
    assert check["saved"] >= 2, check["saved"]


def test_a_push_test_draws_its_recovery_with_the_feet_before_and_after(surena, tmp_path):
    """``pushlab push-test --plot``: the feet as they stood and as a step left them (the
    simulation's soles), the CP and the CoM; a step moves the feet in the picture's data."""
    from app.lab.pushtest import run_push_test_traced

    spec = PushTestSpec(push=PushRequest(impulse=2.0, duration=0.1), strategies=frozenset(STEP.split(",")),
                        seconds=3.0)
    feet: list = []
    result, _, _ = run_push_test_traced(surena, spec, feet=feet)
    before, after = feet
    assert result.steps == 1 and len(before) == len(after) == 2
    moved = max(float(np.abs(a.mean(axis=0) - b.mean(axis=0)).max()) for a, b in zip(before, after, strict=True))
    assert moved > 0.1, moved  # a foot stepped 10+ cm
    out = tmp_path / "recovery.png"
    run_push_test(surena, spec, plot=out)
    assert out.stat().st_size > 20000
