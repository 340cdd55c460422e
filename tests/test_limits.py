"""Capture limits computed from the model (CONTROL.md, "Physical limits")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.limits import capture_limits, flywheel_margin


def test_surena_ankle_limit_matches_control_md(surena):
    """CONTROL.md: ankle strategy 1.43 N*s for 3.6 kg, CoM 0.35 m, foot 0.15 m, CP ref at the centre."""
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
    from app.envelope import compute_envelope, format_envelope
    from app.plots import plot_envelope

    env = compute_envelope(surena, directions=(0.0,), strategy_sets=("off", "ankle+hip+arm", "priority"),
                           tolerance_Ns=0.1, seconds=2.5)
    by = {r["strategies"]: r for r in env["rows"]}
    assert 0.8 < by["off"]["recovered_Ns"] < by["ankle+hip+arm"]["recovered_Ns"]
    assert by["ankle+hip+arm"]["limit_Ns"] == pytest.approx(env["limits"]["directions"][0]["ankle_hip_arm_Ns"],
                                                            rel=1e-3)
    assert "ankle+hip+arm" in format_envelope(env) and by["priority"]["recovered_Ns"] > 0.8
    plot_envelope(env, tmp_path / "env.png")
    assert (tmp_path / "env.png").stat().st_size > 5000
