"""Capture limits computed from the model (docs/control.md, "Physical limits")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.limits import capture_limits, flywheel_margin


def test_surena_ankle_limit_matches_control_md(surena):
    """docs/control.md: ankle strategy 1.43 N*s for 3.6 kg, CoM 0.35 m, foot 0.15 m, CP ref at the centre."""
    lim = capture_limits(surena)
    forward = lim.directions[0]
    assert forward.direction_deg == 0
    assert forward.edge_distance_m == pytest.approx(0.075, abs=1e-6)
    assert forward.ankle_Ns == pytest.approx(1.43, rel=0.10)
    assert lim.mass_kg * lim.omega * 0.075 == pytest.approx(forward.ankle_Ns)
    # Strategies only add margin, and a step adds more.
    for d in lim.directions:
        assert d.ankle_Ns < d.ankle_hip_Ns < d.ankle_hip_arm_Ns < d.one_step_Ns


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
