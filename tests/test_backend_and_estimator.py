"""The MuJoCo backend stands both robots; the estimator tracks the true CP."""

from __future__ import annotations

import math

import mujoco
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


def test_substeps_in_one_call_are_the_same_physics(any_robot):
    """Without a push the backend runs a tick's substeps as step2, mj_step(n - 1), step1; that
    must be bit for bit the per-substep sequence (step2, step1) * n it stands for."""
    fast, slow = MuJoCoBackend(any_robot), MuJoCoBackend(any_robot)
    fast.reset()
    slow.reset()
    slow._push_body = slow.rm.push_body  # a push that has ended: zero wrench
    rng = np.random.default_rng(3)
    for k in range(60):
        q = fast.rm.q_nominal + 0.05 * np.sin(0.2 * k) * rng.uniform(-1, 1, fast.rm.n_joints)
        slow._wrench_on = True  # takes the per-substep loop (and clears itself after one substep)
        obs_fast, obs_slow = fast.step(Command(q)), slow.step(Command(q))
    assert np.array_equal(fast.data.qpos, slow.data.qpos) and np.array_equal(fast.data.qvel, slow.data.qvel)
    assert np.array_equal(obs_fast.imu_quat, obs_slow.imu_quat) and np.array_equal(obs_fast.q, obs_slow.q)
    assert np.array_equal(fast._cop, slow._cop) and fast.data.time == slow.data.time


def test_vectorised_contact_forces_equal_mj_contact_force(any_robot):
    """The GRF/CoP path decodes the friction pyramids itself (compiled); it must agree with MuJoCo's."""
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


def _reference_com_velocity(est: Estimator, obs, swing: int) -> np.ndarray:
    """The estimator's velocity equations with MuJoCo's own Jacobians (the numpy code the compiled
    kernel replaced): gyro -> base angular velocity, zero velocity at the standing feet's contact
    points -> base linear velocity, then the CoM Jacobian. In the estimator's frame."""
    import mujoco

    rm, m = est.rm, est.rm.model
    d = mujoco.MjData(m)
    d.qpos[:] = est._data.qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    r_bi = d.site_xmat[rm.imu_site].reshape(3, 3)
    r_wi = np.empty(9)
    mujoco.mju_quat2Mat(r_wi, obs.imu_quat)
    r = r_wi.reshape(3, 3) @ r_bi.T
    corners = rm.sole_corners_world_flat(d)  # base frame
    z = (corners @ r.T)[:, 2]
    touching = z <= z.min() + 0.003
    feet = np.repeat(rm.sole_foot, 8)
    qvel = np.zeros(m.nv)
    qvel[rm.dof_adr] = obs.qd
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, None, jacr, rm.imu_site)
    ang = slice(rm.root_dof_adr + 3, rm.root_dof_adr + 6)
    qvel[ang] = r_bi @ obs.gyro - jacr @ qvel
    standing = [f for f in range(len(rm.foot_body_ids)) if f != swing and (touching & (feet == f)).any()]
    v = np.zeros(3)
    for f in standing:
        mujoco.mj_jac(m, d, jacp, None, corners[touching & (feet == f)].mean(axis=0), int(rm.foot_body_ids[f]))
        v += jacp @ qvel
    qvel[rm.root_dof_adr:rm.root_dof_adr + 3] = -v / max(len(standing), 1)
    jac_com = np.zeros((3, m.nv))
    mujoco.mj_jacSubtreeCom(m, d, jac_com, rm.root_body)
    return r @ (jac_com @ qvel), r @ d.subtree_com[rm.root_body]


@pytest.mark.parametrize("swing", [-1, 0])
def test_compiled_estimator_equals_mujoco_jacobians(any_robot, swing):
    """The compiled estimate writes the Jacobian products out by hand; on the states of a real
    push (and with a foot declared lifted) they must equal MuJoCo's mj_jac / mj_jacSite /
    mj_jacSubtreeCom products."""
    from controller import kernels

    b = MuJoCoBackend(any_robot)
    est = Estimator(any_robot, b.rm)
    obs = b.reset()
    b.push(PushRequest(impulse=0.9, duration=0.1, direction_deg=30.0))
    worst_v = worst_c = 0.0
    for _ in range(40):
        obs = b.step(Command(b.rm.q_nominal + 0.02 * np.sin(obs.time * 40)))
        est._qpos_view[est._qpos_index] = obs.q
        mujoco.mj_kinematics(est.rm.model, est._data)
        holding = np.array([f != swing for f in range(len(est.rm.foot_body_ids))])  # the feet that stand
        r, shift, com, com_vel, *_ = kernels.estimate(*est._kin_views, obs.imu_quat, obs.gyro, obs.qd, swing,
                                                      est._foot_anchor.copy(), holding)
        v_ref, c_ref = _reference_com_velocity(est, obs, swing)
        worst_v = max(worst_v, float(np.abs(com_vel - v_ref).max()))
        worst_c = max(worst_c, float(np.abs(com - shift - c_ref).max()))
    assert worst_v < 1e-9 and worst_c < 1e-9


@pytest.mark.parametrize(("impulse", "direction", "controller", "realism"),
                         [(1.0, 0.0, True, None), (1.3, 120.0, False, None), (2.2, 0.0, True, None),
                          (1.0, 30.0, True, (3, 1)), (1.2, 200.0, True, (5, 2)), (0.9, 90.0, True, (7, 0))])
def test_compiled_push_test_equals_the_python_loop(any_robot, tmp_path, impulse, direction, controller, realism):
    """The compiled closed loop (backends.mujoco_loop) runs the controller's kernels and MuJoCo
    without the interpreter; it must give the Python loop's trace bit for bit, recovered or
    fallen, with realism on too (its noise drawn ahead in the backend's order; latency and
    deadband as the backend applies them). The ground reaction force and the CoP are read
    another way (MuJoCo's contact sensors instead of decoding the contacts), so the CoP and the
    true CMP agree to within a tenth of a millimetre, not to the bit; they are scored, not fed back."""
    import dataclasses

    from app.lab.pushtest import PushTestSpec, compilable, run_push_test

    real = Realism() if realism is None else dataclasses.replace(Realism.typical(seed=realism[0]),
                                                                 latency_ticks=realism[1])
    spec = PushTestSpec(push=PushRequest(impulse=impulse, direction_deg=direction, duration=0.1),
                        controller=controller, seconds=3.0, realism=real)
    assert compilable(spec)
    fast = run_push_test(any_robot, spec, trace=tmp_path / "fast.csv")
    slow = run_push_test(any_robot, spec, trace=tmp_path / "slow.csv", compiled=False)
    a = np.genfromtxt(tmp_path / "fast.csv", delimiter=",", names=True)
    b = np.genfromtxt(tmp_path / "slow.csv", delimiter=",", names=True)
    assert len(a) == len(b) > 100
    for name in a.dtype.names:
        if name.startswith(("cop_", "cmp_true")):
            assert np.nanmax(np.abs(a[name] - b[name])) < 1e-4, name
        else:
            assert np.array_equal(a[name], b[name], equal_nan=True), name
    fast, slow = fast.to_dict(), slow.to_dict()
    for key, value in slow.items():
        if key.startswith(("cop_", "cmp_")):
            assert fast[key] == pytest.approx(value, abs=1e-4), key
        else:
            assert fast[key] == value, key


def test_pushes_the_compiled_loop_leaves_to_python(surena):
    from app.lab.pushtest import PushTestSpec, compilable

    push = PushRequest(impulse=1.0)
    assert compilable(PushTestSpec(push=push, realism=Realism.typical()))  # realism is compiled too
    assert not compilable(PushTestSpec(push=push, priority=True))
    assert not compilable(PushTestSpec(push=push, strategies=frozenset({"ankle", "hip", "arm", "step"})))
    assert compilable(PushTestSpec(push=push, controller=False, strategies=frozenset({"ankle", "step"})))


def test_the_compiled_loop_forgets_its_cache_when_the_kernels_it_compiles_in_change(tmp_path):
    """numba keys a cached function on its own file; the push-test loop compiles in the kernels
    of two other modules, so their change must drop its cache (else it runs the old kernels)."""
    from backends.mujoco_loop import drop_stale_cache

    cached = [tmp_path / "mujoco_loop.run_ticks-80.py311.nbi", tmp_path / "mujoco_loop.run_ticks-80.py311.1.nbc"]
    other = tmp_path / "kernels.estimate-90.py311.nbi"
    for f in (*cached, other):
        f.write_bytes(b"x")
    (tmp_path / "mujoco_loop.kernels-sha256").write_text("the hash of other kernels")
    assert drop_stale_cache(tmp_path)
    assert not any(f.exists() for f in cached) and other.exists()
    cached[0].write_bytes(b"x")  # compiled again, against these kernels: kept from now on
    assert not drop_stale_cache(tmp_path) and cached[0].exists()
