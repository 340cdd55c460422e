"""The MuJoCo backend stands both robots; the estimator tracks the true CP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backends.base import Backend, PushRequest, SimulationExtras
from backends.mujoco_backend import MuJoCoBackend, Realism
from controller.estimator import Estimator
from controller.types import Command


def _hold(backend: MuJoCoBackend, seconds: float, estimator: Estimator | None = None, push_at: float | None = None,
          push: PushRequest | None = None):
    """Hold the nominal pose; yield (obs, truth, estimate) every tick."""
    obs = backend.reset()
    q0 = backend.rm.q_nominal
    for k in range(round(seconds / backend.control_period_s)):
        if push_at is not None and k == round(push_at / backend.control_period_s):
            backend.push(push)
        obs = backend.step(Command(q0))
        yield obs, backend.ground_truth(), estimator.update(obs) if estimator else None


def test_backend_implements_both_interfaces(surena):
    b = MuJoCoBackend(surena)
    assert isinstance(b, Backend) and isinstance(b, SimulationExtras) and b.is_simulation
    assert b.n_substeps == 5  # 10 ms control period over 2 ms physics steps
    obs = b.reset()
    assert obs.q.shape == (23,) and obs.imu_quat.shape == (4,)
    assert np.allclose(obs.q, b.rm.q_nominal)
    with pytest.raises(Exception, match="finite"):
        b.step(Command(np.full(23, np.nan)))


@pytest.mark.slow
def test_stands_ten_seconds_without_controller(any_robot):
    """No controller, no push: trunk tilt < 2 deg and the feet stay where they are."""
    backend = MuJoCoBackend(any_robot)
    max_tilt = 0.0
    for _, truth, _ in _hold(backend, 10.0):
        assert not truth.fallen
        max_tilt = max(max_tilt, truth.tilt)
    assert math.degrees(max_tilt) < 2.0
    assert truth.feet_displacement < 1e-3


@pytest.mark.slow
def test_estimated_cp_tracks_the_true_cp(any_robot):
    """Within 5 mm standing; within 15 mm during and after a 1 N*s push (0.1 s, forward)."""
    backend = MuJoCoBackend(any_robot)
    est = Estimator(any_robot)
    standing_err, push_err = [], []
    for obs, truth, e in _hold(backend, 3.0, est, push_at=1.0, push=PushRequest(impulse=1.0, duration=0.1)):
        err = float(np.linalg.norm(e.cp - truth.cp))
        (standing_err if obs.time < 1.0 else push_err).append(err)
        assert not truth.fallen
    assert max(standing_err[5:]) < 0.005
    assert max(push_err) < 0.015


def test_push_impulse_is_exact(surena):
    """A 2 N*s push over 0.1 s gives the robot 2 N*s of momentum (before friction acts much)."""
    backend = MuJoCoBackend(surena)
    backend.reset()
    backend.push(PushRequest(impulse=2.0, duration=0.1))
    assert backend._push_steps_left == 50  # 0.1 s at 2 ms
    truth = backend.ground_truth()
    assert np.allclose(truth.push_force, [20.0, 0.0, 0.0])


def test_realism_quantises_encoders_and_adds_noise(surena):
    backend = MuJoCoBackend(surena, realism=Realism.typical(seed=3))
    obs = backend.reset()
    tick = 2 * math.pi / 4096
    assert np.allclose(np.round(obs.q / tick) * tick, obs.q)
    obs2 = backend.step(Command(backend.rm.q_nominal))
    assert not np.allclose(obs2.gyro, 0.0)


def test_ball_push_hits_the_robot(surena):
    from backends.base import BallPush

    backend = MuJoCoBackend(surena, ball=BallPush(mass=0.5, length=0.8, angle_deg=40))
    backend.reset()
    backend.release_ball()
    for _ in range(200):
        backend.step(Command(backend.rm.q_nominal))
    assert backend.ball_impulse is not None and backend.ball_impulse > 0.5


def test_estimated_body_poses_match_the_simulation(surena):
    """On hardware the dashboard draws the robot from the estimator's kinematics."""
    backend = MuJoCoBackend(surena)
    est = Estimator(surena)
    obs = backend.reset()
    for _ in range(50):
        obs = backend.step(Command(backend.rm.q_nominal))
    est.update(obs)
    poses = est.body_poses()
    bodies = backend.rm.robot_bodies
    assert np.abs(poses[:, :3] - backend.data.xpos[bodies]).max() < 0.002
    assert np.allclose(np.abs(np.einsum("ij,ij->i", poses[:, 3:], backend.data.xquat[bodies])), 1.0, atol=1e-6)


@pytest.mark.parametrize("ticks", [1, 2, 3])
def test_command_latency_delays_the_target_by_whole_ticks(surena, ticks):
    b = MuJoCoBackend(surena, realism=Realism(latency_ticks=ticks))
    b.reset()
    nominal = b.rm.q_nominal
    moved = nominal + np.where(np.arange(b.rm.n_joints) == 0, 0.05, 0.0)
    applied = []
    for _ in range(ticks + 2):
        b.step(Command(moved))
        applied.append(b.data.ctrl[b.rm.actuator_ids[0]])
    # The first `ticks` control periods still hold the old target; then the new one acts.
    assert np.allclose(applied[:ticks], nominal[0]) and np.allclose(applied[ticks:], moved[0])
    with pytest.raises(ValueError, match="latency_ticks"):
        Realism(latency_ticks=4)


def test_vectorised_contact_forces_equal_mj_contact_force(any_robot):
    """The GRF/CoP path decodes the friction pyramids itself; it must agree with MuJoCo's."""
    b = MuJoCoBackend(any_robot)
    b.reset()
    b.push(PushRequest(impulse=0.8, duration=0.1))
    fast_path = b._measure_contacts
    worst, checked = 0.0, 0

    def both() -> None:
        nonlocal worst, checked
        fast_path()
        fast = np.concatenate([b._grf, b._cop])
        b._pyramidal = False
        fast_path()
        b._pyramidal = True
        worst = max(worst, float(np.nanmax(np.abs(fast - np.concatenate([b._grf, b._cop])))))
        checked += 1

    b._measure_contacts = both
    for _ in range(40):
        b.step(Command(b.rm.q_nominal))
    assert checked == 40 and b._grf[2] > 0.5 * 9.81 * b.rm.total_mass
    assert worst < 1e-9
