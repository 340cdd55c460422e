"""Capture limits computed from the model (docs/control.md, "Physical limits")."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from controller.limits import capture_limits, flywheel_margin, stiff_body_factor
from controller.model import RobotModel
from controller.stepping.reach import leg_chains, rest_to_rest_time, step_capability


def test_surena_ankle_limit_matches_control_md(surena):
    """docs/control.md: ankle strategy 1.43 N*s for 3.6 kg, CoM 0.35 m, foot 0.15 m, CP ref at the centre."""
    lim = capture_limits(surena)
    forward = lim.directions[0]
    assert forward.direction_deg == 0
    assert forward.edge_distance_m == pytest.approx(0.075, abs=1e-6)
    assert forward.ankle_Ns == pytest.approx(1.43, rel=0.10)
    assert lim.mass_kg * lim.omega * 0.075 == pytest.approx(forward.ankle_Ns)
    # Strategies only add margin; without a step to go on there is no one-step figure.
    for d in lim.directions:
        assert d.ankle_Ns < d.ankle_hip_Ns < d.ankle_hip_arm_Ns
        assert d.one_step_Ns is None


def test_a_given_step_adds_what_control_md_says(surena):
    """docs/control.md: one step of length l after a swing time dt, d1 = d + Delta + l e^(-omega dt)."""
    lim = capture_limits(surena, step_length_m=0.10, step_time_s=0.3)
    forward = lim.directions[0]
    margin = forward.ankle_hip_arm_Ns / (lim.mass_kg * lim.omega)  # d + Delta
    assert forward.one_step_Ns == pytest.approx(
        lim.mass_kg * lim.omega * (margin + 0.10 * math.exp(-lim.omega * 0.3)), rel=1e-9)
    assert (forward.one_step_length_m, forward.one_step_time_s) == (0.10, 0.3)
    assert lim.step == {"length_m": 0.10, "swing_time_s": 0.3}
    # Sideways the stance foot is the far one: a short slow step captures less than none, so
    # the limit is the one without a step (a robot need not step).
    sideways = lim.directions[1]
    assert sideways.one_step_Ns == pytest.approx(sideways.ankle_hip_arm_Ns) and sideways.one_step_length_m is None
    with pytest.raises(ValueError, match="both"):
        capture_limits(surena, step_length_m=0.1)


def test_the_model_gives_the_steps_its_legs_and_servos_allow(any_robot):
    """From the model alone: the legs found on the path from the pelvis to each foot are the
    configured ones, the reach is a share of the legs' length, the swing takes the time the
    servos' speed allows, and the step raises the forward and back limits."""
    rm = RobotModel(any_robot)
    assert [set(leg) for leg in leg_chains(rm)] == [set(leg) for leg in any_robot.stepping.legs]
    step = step_capability(any_robot, rm)
    assert 0.15 < step.leg_length_m < 0.35 and 0 < step.sink_m <= 0.1 * step.hip_height_m + 1e-9
    assert step.speed_rad_s <= any_robot.rate_limit_rad_s
    for name in ("forward", "backward", "left", "right"):
        moves = step.moves[name]
        assert len(moves) == 4
        assert 0.3 * step.leg_length_m < step.reach_m(name) < 2 * step.leg_length_m, name
        # No faster than the fastest joint could turn the least it must (a knee lifting the foot).
        assert all(0.05 < mv.swing_time_s < 1.0 for mv in moves), name
    lim = capture_limits(any_robot, rm, step=step, duration_s=0.1)
    for d in lim.directions:
        assert d.one_step_Ns >= d.ankle_hip_arm_Ns
        if d.direction_deg in (0.0, 180.0):
            assert d.one_step_Ns > 1.2 * d.ankle_hip_arm_Ns and d.one_step_length_m > 0.05


def test_slower_servos_step_later_and_capture_less(surena):
    """The swing's time comes from the joints' speed: at half the command rate limit the longest
    step takes about twice as long, and one step saves less."""
    slow = dataclasses.replace(surena, rate_limit_rad_s=surena.rate_limit_rad_s / 2)
    fast_step, slow_step = step_capability(surena), step_capability(slow)
    assert slow_step.moves["forward"][-1].swing_time_s > 1.6 * fast_step.moves["forward"][-1].swing_time_s
    fast = capture_limits(surena, step=fast_step).directions[0]
    slowed = capture_limits(slow, step=slow_step).directions[0]
    assert slowed.one_step_Ns < fast.one_step_Ns - 0.1 and slowed.ankle_hip_arm_Ns <= fast.ankle_hip_arm_Ns + 1e-9


def test_rest_to_rest_times_are_bang_bang_or_capped():
    assert rest_to_rest_time(1.0, accel=4.0, speed=100.0) == pytest.approx(1.0)  # 2 sqrt(1/4)
    # 10 rad at 100 rad/s^2 would peak at 31.6 rad/s: capped at 5, it coasts.
    assert rest_to_rest_time(-10.0, accel=100.0, speed=5.0) == pytest.approx(10.0 / 5.0 + 5.0 / 100.0)
    assert rest_to_rest_time(0.0, accel=1.0, speed=1.0) == 0.0


def test_bang_bang_margin_matches_the_closed_form():
    tau, inertia, theta, mass, omega = 2.5, 0.015, 0.6, 3.6, 5.29
    t1 = math.sqrt(theta * inertia / tau)
    closed = tau / (mass * 9.81) * (math.exp(omega * t1) - 1) ** 2 / math.exp(2 * omega * t1)
    got = flywheel_margin(tau_max=tau, inertia=inertia, theta_max=theta, omega_max=1e9, mass=mass, omega=omega)
    assert got == pytest.approx(closed, rel=1e-9)
    # A speed limit only takes margin away.
    slow = flywheel_margin(tau_max=tau, inertia=inertia, theta_max=theta, omega_max=3.0, mass=mass, omega=omega)
    assert 0 < slow < got


def test_limits_on_the_op3(op3):
    lim = capture_limits(op3)
    assert lim.mass_kg == pytest.approx(3.15, abs=0.05)
    assert "sagittal.hip" in lim.hip and "sagittal.shoulder" in lim.arm
    assert np.isfinite([d.ankle_Ns for d in lim.directions]).all()


def test_envelope_bisection_and_plot(surena, tmp_path):
    """A small envelope (one direction, two strategy sets, coarse tolerance) and its plot."""
    from app.lab.envelope import compute_envelope, format_envelope
    from app.lab.plots import plot_envelope

    env = compute_envelope(surena, directions=(0.0,), strategy_sets=("off", "ankle+hip+arm", "priority"),
                           tolerance_Ns=0.1, seconds=2.5)
    by = {r["strategies"]: r for r in env["rows"]}
    assert 0.8 < by["off"]["recovered_Ns"] < by["ankle+hip+arm"]["recovered_Ns"]
    assert by["ankle+hip+arm"]["limit_Ns"] == pytest.approx(env["limits"]["directions"][0]["ankle_hip_arm_Ns"],
                                                            rel=1e-3)
    assert "ankle+hip+arm" in format_envelope(env) and by["priority"]["recovered_Ns"] > 0.8
    # Every row reads against both limits of its push shape: without a step and with the model's.
    for r in env["rows"]:
        assert r["no_step_limit_Ns"] == pytest.approx(by["ankle+hip+arm"]["limit_Ns"], rel=1e-3)
        assert r["one_step_limit_Ns"] > r["no_step_limit_Ns"]
        # surena_mini is pushed at 1.20 times its CoM's height: a stiff body takes less there.
        assert 0.7 * r["no_step_limit_Ns"] < r["stiff_body_limit_Ns"] < r["no_step_limit_Ns"]
    assert "one-step limit" in format_envelope(env) and "a stiff body" in format_envelope(env)
    plot_envelope(env, tmp_path / "env.png")
    assert (tmp_path / "env.png").stat().st_size > 5000


def test_an_envelope_scan_lists_the_recovered_ranges(surena):
    """--scan: every impulse of a grid as well as the bisection; each row lists its outcomes
    and the runs of recovered impulses (a push that falls below a saved one shows)."""
    from app.lab.envelope import compute_envelope, format_envelope, recovered_ranges, scan_grid

    grid = scan_grid(0.4, 1.6, 0.6)
    assert grid == (0.4, 1.0, 1.6)
    env = compute_envelope(surena, directions=(0.0,), strategy_sets=("off",), tolerance_Ns=0.2, seconds=2.5,
                           scan=grid)
    (row,) = env["rows"]
    scan = row["scan"]
    assert scan["impulses_Ns"] == list(grid) and len(scan["outcomes"]) == 3
    assert scan["outcomes"][0] == "recovered" and scan["outcomes"][-1] == "fell"  # the passive robot: 1.25 N*s
    assert scan["recovered_ranges_Ns"][0][0] == 0.4 and scan["recovered"] >= 1
    assert "scan of 3 impulses, 0.4-1.6 N*s" in format_envelope(env)
    assert recovered_ranges((1.0, 1.1, 1.2, 1.3, 1.4), ["recovered", "recovered", "fell", "stood", "recovered"]) == \
        [[1.0, 1.1], [1.4, 1.4]]
    with pytest.raises(ValueError, match="LO < HI"):
        scan_grid(2.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="too many"):
        scan_grid(0.0, 100.0, 0.001)


def _momentum_of_turn(config, group: str, legs_still: bool) -> float:
    """MuJoCo's own centroidal angular momentum (``mj_subtreeVel``) along the joints' axis when
    the group's joints turn at 1 rad/s with the feet still: for the hips the floating base
    turns the upper body about the hip axis and the hip joints turn back, so the legs stay."""
    import mujoco

    from controller.model import RobotModel

    rm = RobotModel(config)
    m, d = rm.model, mujoco.MjData(rm.model)
    d.qpos[:] = rm.standing_pose().qpos
    mujoco.mj_forward(m, d)
    jids = rm.joint_ids[rm.group_joint_index[group]]
    axis = d.xaxis[jids[0]] / np.linalg.norm(d.xaxis[jids[0]])
    qvel = np.zeros(m.nv)
    root = rm.root_body
    for j in jids:
        qvel[m.jnt_dofadr[j]] = 1.0 if axis @ d.xaxis[j] > 0 else -1.0
    if legs_still:
        pivot = d.xanchor[jids].mean(axis=0)
        a = rm.root_dof_adr  # free joint: linear velocity (world), then angular (body frame)
        qvel[a:a + 3] = -np.cross(axis, pivot - d.xpos[root])
        qvel[a + 3:a + 6] = d.xmat[root].reshape(3, 3).T @ axis
        qvel[m.jnt_dofadr[jids]] *= -1.0
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    if legs_still:  # the feet do stay still
        v = np.zeros(6)
        for b in rm.foot_body_ids:
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, int(b), v, 0)
            assert np.abs(v).max() < 1e-9
    return abs(float(d.subtree_angmom[root] @ axis))


def test_flywheel_momentum_is_the_centroidal_one(any_robot):
    """The flywheel margin comes from the centroidal angular momentum a turn carries (only it
    moves the CMP off the CoP), not the inertia about the joint axis: the upper body turning
    about the hips also swings its mass about a pivot below the CoM."""
    config = any_robot
    lim = capture_limits(config)
    hip, shoulder = lim.hip["sagittal.hip"], lim.arm["sagittal.shoulder"]
    assert hip.centroidal_inertia == pytest.approx(_momentum_of_turn(config, "sagittal.hip", True), rel=1e-6)
    assert shoulder.centroidal_inertia == pytest.approx(_momentum_of_turn(config, "sagittal.shoulder", False),
                                                        rel=1e-6)
    for fw in (hip, shoulder):
        assert 0 < fw.centroidal_inertia < fw.inertia
        assert fw.ceiling_m == pytest.approx(fw.centroidal_inertia * fw.theta_max / (lim.mass_kg * lim.com_height_m))
        assert fw.margin_m <= fw.ceiling_m + 1e-12


def test_surena_limits_match_control_md(surena):
    """docs/control.md's figures for a SURENA-Mini-like robot, instantaneous pushes: ankle 1.43,
    ankle+hip ~1.57, ankle+hip+arms ~1.71 N*s (its hip servo and upper body are rough guesses,
    ours come from the model)."""
    forward = capture_limits(surena).directions[0]
    assert forward.ankle_hip_Ns == pytest.approx(1.57, rel=0.08)
    assert forward.ankle_hip_arm_Ns == pytest.approx(1.71, rel=0.05)


def test_step_check_pushes_random_shapes_with_and_without_the_step(surena):
    """``pushlab step-check``: drawn push shapes and the ball, each at shares of its own no-step
    limit, with and without the step; bad arguments are refused with a reason."""
    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "app.cli", "step-check", *args], capture_output=True, text=True,
                              timeout=300)

    out = cli("--shapes", "1", "--shares", "0.4:0.5:0.1", "--seed", "3", "--json")
    assert out.returncode == 0, out.stderr
    check = json.loads(out.stdout)
    assert check["robot"] == "surena_mini" and check["shares"] == [0.4, 0.5] and check["pushes"] == 4
    shape, ball = check["rows"]
    assert 0.05 <= shape["duration_s"] <= 0.3 and ball["duration_s"] is None
    for row in check["rows"]:
        assert row["limit_Ns"] > 0.5 and len(row["without_step"]) == len(row["with_step"]) == 2
        assert row["without_step"][0] == "recovered"  # 0.4 of the limit: ankle, hip and arms stand it
    bad = cli("--shares", "1:0.5:0.1")
    assert bad.returncode == 2 and "--shares expects LO:HI:STEP" in bad.stderr, bad.stderr
    none = cli("--shapes", "0")
    assert none.returncode == 2 and "--shapes must be in [1, 500]" in none.stderr, none.stderr


def test_the_hip_swings_no_further_than_the_fall_criterion_allows(any_robot):
    """The hip strategy tilts the trunk with it: a flywheel margin that needs the trunk past the
    fall criterion's tilt is a fall by the product's own definition (docs/control.md)."""
    lim = capture_limits(any_robot)
    for key, fw in lim.hip.items():
        assert 0 < fw.theta_max <= any_robot.fall_tilt_rad + 1e-9, key
    # Tilting the trunk further only gives more margin, so the cap binds where the joints allow more.
    loose = dataclasses.replace(any_robot, fall_tilt_rad=math.radians(89.0))
    for key, fw in capture_limits(loose).hip.items():
        assert fw.margin_m >= lim.hip[key].margin_m - 1e-12, key


def test_the_stiff_body_factor_is_the_lipm_for_a_point_mass_and_k_zc_over_h_for_an_instant_push():
    """``stiff_body_factor``: a point mass (no inertia about its CoM) pushed at the CoM's height is
    the LIPM; a body with inertia pushed at its CoM tips more slowly and takes more, pushed well
    above it less; an instantaneous push takes k z_c / h of the LIPM's, k = sqrt(I_p / (m z_c^2))."""
    for t in (0.0, 0.05, 0.2):
        assert stiff_body_factor(mass=3.6, com_height=0.35, inertia=0.0, push_height=0.35, duration_s=t) == \
            pytest.approx(1.0, rel=1e-12)
        assert stiff_body_factor(mass=3.6, com_height=0.35, inertia=0.07, push_height=0.45, duration_s=t) < 1.0
        assert stiff_body_factor(mass=3.6, com_height=0.35, inertia=0.07, push_height=0.35, duration_s=t) > 1.0
        if t == 0.0:
            k = math.sqrt(1 + 0.07 / (3.6 * 0.35 ** 2))
            assert stiff_body_factor(mass=3.6, com_height=0.35, inertia=0.07, push_height=0.42, duration_s=t) == \
                pytest.approx(k * 0.35 / 0.42, rel=1e-12)
            assert stiff_body_factor(mass=3.6, com_height=0.35, inertia=0.07, push_height=k * 0.35, duration_s=t) == \
                pytest.approx(1.0, rel=1e-12)


def test_where_the_push_lands_the_stiff_body_predicts_what_the_ankles_stand(surena):
    """research/push_height.py: with the ankles alone, `surena_mini` pushed at its torso (1.20 z_c)
    stands 1.58 N*s forward and at its pelvis (0.86 z_c) 2.29; the LIPM says 1.84 for both, the
    stiff body 1.63 and 2.28. Each measurement lies nearer the stiff body's figure (by 0.05 and
    0.01 against 0.26 and 0.45): the push's height moves what standing can take, as it says."""
    from app.lab.envelope import EnvelopeJob, largest_recovered

    for config in (surena, dataclasses.replace(surena, push_body="pelvis", push_site=None, push_point=None)):
        lim = capture_limits(config, duration_s=0.1)
        forward = lim.directions[0]
        stiff = forward.ankle_Ns * forward.stiff_body_Ns / forward.ankle_hip_arm_Ns
        got = largest_recovered(EnvelopeJob(config, "ankle", 0.0, 0.1, 0.05, None, 3.0))
        assert abs(got - stiff) < 0.6 * abs(got - forward.ankle_Ns), (config.push_body, got, stiff, forward.ankle_Ns)


def test_an_envelope_with_realism_pushes_the_robot_push_test_realism_pushes(surena):
    """--realism-seed S: every push of the envelope is the push test's with ``--realism --seed S``
    (its outcome push by push, here on a scan), and the report says so, and whether the robot
    rocks unpushed with that realism."""
    from app.lab.envelope import compute_envelope, format_envelope
    from app.lab.pushtest import PushTestSpec, run_push_test
    from backends.base import PushRequest
    from backends.mujoco_backend import Realism

    grid = (0.75, 1.0, 1.5)
    env = compute_envelope(surena, directions=(0.0,), strategy_sets=("ankle+hip+arm",), tolerance_Ns=0.2,
                           seconds=3.0, scan=grid, realism_seed=1)
    assert env["realism_seed"] == 1 and "with realism (seed 1)" in format_envelope(env)
    # With a servo's tick of latency the default gains rock unpushed (12 mm of CP std; the
    # delay-margin check's limit cycle), and the report says what that does to a bisection.
    assert env["unpushed_cp_std_m"] > 0.006 and "the CP rocks" in format_envelope(env)
    for impulse, got in zip(grid, env["rows"][0]["scan"]["outcomes"], strict=True):
        r = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=impulse, duration=0.1), seconds=3.0,
                                               realism=Realism.typical(1)))
        assert got == r.outcome, impulse


def test_envelope_and_step_check_run_each_push_as_long_as_asked(surena):
    """``--seconds``: a robot that stepped may fall seconds after its landing, past the 3 s run
    (2.5 s after the push) the envelope defaults to. The passive robot pushed 1.4 N*s falls
    0.92 s after the push: a 1 s run ends while it is still falling ("stood"), a 3 s run sees
    the fall. Every push of the envelope's scan is the push test's of that run length, the
    reports say it, and a run too short to watch a push is refused naming the flag."""
    from app.lab.envelope import compute_envelope, format_envelope
    from app.lab.pushtest import PushTestSpec, run_push_test
    from backends.base import PushRequest

    seen = {}
    for seconds in (1.0, 3.0):
        env = compute_envelope(surena, directions=(0.0,), strategy_sets=("off",), tolerance_Ns=0.3,
                               seconds=seconds, scan=(1.4,))
        assert env["seconds"] == seconds and ("each run 1 s" in format_envelope(env)) == (seconds == 1.0)
        r = run_push_test(surena, PushTestSpec(push=PushRequest(impulse=1.4, duration=0.1), controller=False,
                                               seconds=seconds))
        seen[seconds] = env["rows"][0]["scan"]["outcomes"][0]
        assert seen[seconds] == r.outcome, seconds
    assert seen == {1.0: "stood", 3.0: "fell"}, seen

    def cli(command: str, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "app.cli", command, *args], capture_output=True, text=True,
                              timeout=300)

    out = cli("step-check", "--shapes", "1", "--shares", "0.4:0.5:0.1", "--seconds", "5", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["seconds"] == 5.0
    for command in ("envelope", "step-check"):
        bad = cli(command, "--seconds", "0.5")
        assert bad.returncode == 2 and "--seconds" in bad.stderr, bad.stderr
