"""The paper's controller: gains, limits, the laws, and what they do to a pushed robot."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from controller.balance import BalanceController, CommandLimiter, parse_strategies
from controller.errors import ConfigError, GainsError, SafetyError
from controller.gains import Gains
from controller.types import Observation

# The paper's experiment on surena_mini (docs/results/paper-experiment.md): a short, hard hit
# from behind like the ball's, over 20 ms at the torso. Measured thresholds (python -m
# research.margins): without the controller it falls from below 1.43 N*s; with it, it recovers up
# to 1.50 and falls from 1.515. So the fall is asserted at 1.5 and the recovery at 1.4, each
# more than 5 % from where its outcome flips.
PAPER_PUSH = PushRequest(impulse=1.5, duration=0.02, direction_deg=0.0)
PAPER_RECOVERED = PushRequest(impulse=1.4, duration=0.02, direction_deg=0.0)


def _trace(tmp_path, config, spec):
    path = tmp_path / "trace.csv"
    result = run_push_test(config, spec, trace=path)
    with path.open() as f:
        rows = list(csv.DictReader(f))
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    return result, cols


def test_gains_are_validated_against_the_config(surena):
    g = Gains.defaults(surena)
    assert set(g.keys()) == set(surena.group_keys)
    with pytest.raises(GainsError, match=r"sagittal.hip.kp = 1000 is outside its bounds \[0, 40\]"):
        g.replace({"sagittal.hip": {"kp": 1000}})
    with pytest.raises(GainsError, match="unknown joint group.*sagittal.knee.*valid"):
        g.replace({"sagittal.knee": {"kp": 1}})
    with pytest.raises(GainsError, match="expected a number"):
        g.replace({"sagittal.hip": {"kd": "x"}})
    with pytest.raises(GainsError, match="outside"):
        g.replace({"sagittal.hip": {"kd": float("nan")}})
    # All or nothing: a bad group in a batch leaves the value unchanged (it is immutable anyway).
    with pytest.raises(GainsError):
        g.replace({"sagittal.hip": {"kp": 1.0}, "sagittal.ankle": {"kp": -1.0}})
    assert g == Gains.defaults(surena)
    h = g.replace({"sagittal.hip": {"kp": 1.0}})
    assert h["sagittal.hip"].kp == 1.0 and h["sagittal.hip"].kd == g["sagittal.hip"].kd
    assert Gains.from_dict(surena, h.to_dict()) == h


def test_command_limiter_clamps_limits_and_rate():
    lim = CommandLimiter(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), max_step=0.1)
    lim.reset(np.zeros(2))
    assert np.allclose(lim(np.array([5.0, -0.05])), [0.1, -0.05])
    assert np.allclose(lim(np.array([5.0, -0.05])), [0.2, -0.05])
    with pytest.raises(SafetyError):
        lim(np.array([np.nan, 0.0]))


def test_strategies_parse():
    assert parse_strategies("ankle, hip") == {"ankle", "hip"}
    with pytest.raises(ConfigError, match="valid: ankle, hip, arm"):
        parse_strategies("ankle,knee")


def _obs_with_com_velocity(ctrl: BalanceController, vx: float, vy: float) -> Observation:
    """An observation of the nominal pose with every joint still, but the whole robot
    rotating about the feet (through the gyro) so the CoM moves forward/left."""
    rm = ctrl.rm
    z = rm.standing_pose().com_height
    return Observation(time=0.0, q=rm.q_nominal.copy(), qd=np.zeros(rm.n_joints), imu_quat=np.array([1.0, 0, 0, 0]),
                       gyro=np.array([-vy / z, vx / z, 0.0]), accel=np.array([0, 0, 9.81]))


def test_per_group_enable_and_law(surena):
    """A forward-moving CP drives only the enabled sagittal groups, with the configured signs."""
    gains = Gains.defaults(surena).replace({"sagittal.ankle": {"kp": 2.0, "kd": 0.0},
                                            "sagittal.hip": {"kp": 2.0, "kd": 0.0}})
    for strategies, moved in (("ankle", {"sagittal.ankle"}), ("ankle,hip", {"sagittal.ankle", "sagittal.hip"})):
        ctrl = BalanceController(surena, gains=gains, strategies=strategies)
        step = ctrl.step(_obs_with_com_velocity(ctrl, 0.2, 0.0))
        assert step.error[0] < -0.01  # CP ahead of the reference
        driven = {k for k, v in step.group_output.items() if abs(v) > 1e-6}
        assert moved <= driven and not any(k.startswith("lateral") and abs(step.group_output[k]) > 1e-6
                                           for k in driven)
        dq = step.command.q_target - ctrl.rm.q_nominal
        for key in moved:
            g = surena.group(key)
            idx = ctrl.rm.group_joint_index[key]
            expected = np.array(g.signs) * step.group_output[key]
            assert np.allclose(dq[idx], np.clip(expected, -0.058, 0.058))  # one tick of rate limit
        untouched = np.ones(ctrl.rm.n_joints, bool)
        for key in moved:
            untouched[ctrl.rm.group_joint_index[key]] = False
        assert np.allclose(dq[untouched], 0.0)


def test_controller_off_holds_nominal(surena):
    ctrl = BalanceController(surena, enabled=False)
    step = ctrl.step(_obs_with_com_velocity(ctrl, 0.3, 0.3))
    assert np.allclose(step.command.q_target, ctrl.rm.q_nominal)


@pytest.mark.slow
def test_paper_experiment_falls_without_controller(surena):
    off = run_push_test(surena, PushTestSpec(push=PAPER_PUSH, controller=False))
    assert off.fell_at_s is not None and not off.recovered


@pytest.fixture(scope="module")
def paper_recovery(surena):
    return run_push_test(surena, PushTestSpec(push=PAPER_RECOVERED, controller=True))


@pytest.mark.slow
def test_paper_experiment_recovers_with_the_controller(paper_recovery):
    assert paper_recovery.recovered, paper_recovery


@pytest.mark.slow
def test_paper_experiment_cop_stays_inside_the_support_polygon(paper_recovery):
    # 2 mm: contact points of a soft MuJoCo box contact sit at the sole's corners, give or take.
    assert paper_recovery.cop_max_outside_m < 0.002


@pytest.mark.slow
def test_paper_experiment_cmp_goes_beyond_the_foot_edge(paper_recovery):
    assert paper_recovery.cmp_max_outside_m > 0.02


@pytest.mark.slow
def test_paper_experiment_cp_comes_near_the_edge_but_the_cop_stays_inside(paper_recovery):
    # The CP comes within a centimetre of the toe edge (5.9 mm inside at 1.4 N*s; it leaves the
    # polygon only in the last 2 % before the threshold, 1.7 mm at 1.5 N*s: too near the edge to
    # pin), and the CoP never leaves the polygon.
    assert -0.01 < paper_recovery.cp_max_outside_m < 0.0


def _early_lead(tr, axis: str, sign: float) -> float:
    """Largest lead of the CMP over the CoP along the push, in the first 150 ms of the response.

    A flywheel accelerated then stopped moves the CMP ahead, then behind: the sign
    shows in the acceleration phase, which is when the controller reacts to the push.
    """
    window = (tr["t"] > 0.5) & (tr["t"] < 0.65)
    return float(np.nanmax(sign * (tr[f"cmp_true_{axis}"][window] - tr[f"cop_{axis}"][window])))


@pytest.mark.slow
@pytest.mark.parametrize("direction", [0.0, 180.0])
def test_sign_cmp_leads_cop_in_the_push_direction(any_robot, tmp_path, direction):
    """Forward push: the hip and arm strategies move the CMP ahead of the CoP; backward: behind.

    Measured against the same controller with the ankle strategy alone (CoP control),
    which by itself pulls the CMP back as it pitches the body over the feet.
    """
    push = PushRequest(impulse=0.8, duration=0.1, direction_deg=direction)
    sign = float(np.cos(np.radians(direction)))
    result, full = _trace(tmp_path, any_robot, PushTestSpec(push=push, seconds=2.0))
    _, ankle = _trace(tmp_path, any_robot, PushTestSpec(push=push, seconds=2.0, strategies=frozenset({"ankle"})))
    assert result.recovered
    assert _early_lead(full, "x", sign) > 0.001  # the CMP gets ahead of the CoP (OP3: ~2 mm, surena: ~4 cm)
    assert _early_lead(full, "x", sign) > _early_lead(ankle, "x", sign) + 0.003


@pytest.mark.slow
def test_sign_lateral_push_moves_roll_joints(any_robot, tmp_path):
    spec = PushTestSpec(push=PushRequest(impulse=0.8, duration=0.1, direction_deg=90.0), seconds=2.0)
    result, tr = _trace(tmp_path, any_robot, spec)
    assert result.fell_at_s is None
    window = (tr["t"] > 0.5) & (tr["t"] < 0.9)
    lateral = [k for k in tr if k.startswith("offset_lateral.")]
    assert max(np.abs(tr[k][window]).max() for k in lateral) > 0.02


@pytest.mark.slow
@pytest.mark.parametrize(("direction", "impulse"), [(180.0, 1.1)])
def test_op3_recovers_pushes_its_passive_self_does_not(op3, direction, impulse):
    """The same controller code on the OP3 (0.1 s pushes at the torso's CoM). Back, the passive
    robot falls and the controller recovers at least 5 % either side of 1.1 N*s (research.margins).
    Forward the two thresholds are too close for such a test: passive it falls from 1.58 N*s,
    with the controller from 1.66."""
    push = PushRequest(impulse=impulse, duration=0.1, direction_deg=direction)
    off = run_push_test(op3, PushTestSpec(push=push, controller=False, seconds=3.0))
    on = run_push_test(op3, PushTestSpec(push=push, controller=True, seconds=3.0))
    assert off.fell_at_s is not None
    assert on.recovered, on


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300)


def test_cli_push_test_json_and_trace(tmp_path):
    trace = tmp_path / "t.csv"
    out = _run_cli("push-test", "--impulse", "0.5", "--seconds", "1.5", "--json", "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    for key in ("recovered", "fell_at_s", "max_cp_error_m", "settle_time_s", "max_tilt_rad", "cop_max_excursion_m",
                "cmp_max_excursion_m", "impulse_Ns", "direction_deg", "duration_s", "robot", "controller",
                "strategies"):
        assert key in result
    assert result["recovered"] and result["impulse_Ns"] == 0.5 and result["robot"] == "surena_mini"
    header = trace.read_text().splitlines()[0].split(",")
    assert {"t", "com_x", "cp_est_x", "cp_true_x", "cp_ref_x", "cop_x", "cmp_est_x", "cmp_true_x",
            "offset_sagittal.hip"} <= set(header)
    assert len(trace.read_text().splitlines()) == 1 + 150


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--impulse", "1", "--force", "3"], "exactly one of"),
        (["--impulse", "nan"], "must be in"),
        (["--impulse", "1", "--strategies", "ankle,knee"], "unknown strategy"),
        (["--impulse", "1", "--robot", "asimo"], "unknown robot 'asimo'"),
        (["--ball", "1,2"], "MASS,LENGTH,ANGLE_DEG"),
        (["--impulse", "1", "--gains", "/nonexistent.toml"], "no such file"),
    ],
)
def test_cli_bad_arguments_exit_2(args, message):
    out = _run_cli("push-test", *args)
    assert out.returncode == 2
    assert message in out.stderr


def test_strategy_priority_blends_hip_and_arms_in_near_the_edge(surena):
    from dataclasses import replace

    from controller.balance import Priority

    p = Priority(enabled=True, start_m=0.04, full_m=0.01)
    assert p.weight(0.05) == 0.0 and p.weight(0.01) == 1.0 and p.weight(-0.02) == 1.0
    assert p.weight(0.025) == pytest.approx(0.5)
    assert Priority(enabled=False).weight(0.05) == 1.0
    with pytest.raises(ConfigError, match="full_m < start_m"):
        Priority(enabled=True, start_m=0.01, full_m=0.02)
    gains = Gains.defaults(surena).replace({"sagittal.hip": {"kp": 2.0, "kd": 0.0}})
    ctrl = BalanceController(surena, gains=gains)
    ctrl.priority = replace(ctrl.priority, enabled=True)
    # A CP a little ahead of the centre (deep inside the polygon): ankle only.
    step = ctrl.step(_obs_with_com_velocity(ctrl, 0.05, 0.0))
    assert step.blend == 0.0 and step.group_output["sagittal.hip"] == 0.0
    assert step.group_output["sagittal.ankle"] != 0.0
    # A CP near the toe edge: hip and arms in full.
    ctrl2 = BalanceController(surena, gains=gains)
    ctrl2.priority = replace(ctrl2.priority, enabled=True)
    step = ctrl2.step(_obs_with_com_velocity(ctrl2, 0.4, 0.0))
    assert step.blend == 1.0 and step.group_output["sagittal.hip"] != 0.0


def test_vectorised_polygon_distances_match_the_scalar_ones():
    from controller.model import signed_distance_to_polygon, signed_distances_to_polygon

    polygon = np.array([[-0.05, -0.08], [0.1, -0.08], [0.1, 0.08], [-0.05, 0.08]])
    rng = np.random.default_rng(5)
    points = rng.uniform(-0.3, 0.3, size=(200, 2))
    points[7] = np.nan
    many = signed_distances_to_polygon(points, polygon)
    one = [signed_distance_to_polygon(p, polygon) for p in points[np.isfinite(points).all(axis=1)]]
    assert np.isnan(many[7]) and np.allclose(many[np.isfinite(many)], one)
    assert (many < 0).sum() > 10 and (many > 0).sum() > 10  # both sides exercised
