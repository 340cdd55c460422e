"""The headless push test's closed loop, compiled: controller and MuJoCo with no interpreter
between the ticks.

A push test in Python costs about twice its physics: between two ``mj_step`` calls the
interpreter runs the glue of the controller, the backend and the scoring, and it evicts
the physics' working set from the caches on the way. This module runs the same ticks in
one compiled call: the controller's own kernels (:mod:`controller.kernels`: sensor checks,
estimator, CP filter, group laws, limiter) and MuJoCo's C functions, called through
function pointers (so the compiled code is cacheable and keeps the interpreter lock).

It covers the common case: a force push, no strategy priority, no stepping, with or without
realism (the observation's noise is drawn ahead, in the order the backend draws it, and added
here; the command's latency and deadband are applied as the backend applies them).
Anything else, and anything unusual on the way (a sensor fault, a non-finite value, an
unstable simulation), is left to the Python loop of :func:`app.lab.pushtest.run_push_test`,
which reruns the test from the start. ``tests/test_backend_and_estimator.py`` checks that
both loops produce the same trace, bit for bit.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
from pathlib import Path

import numpy as np
from numba import njit

from backends import mujoco_kernels
from backends.base import PushRequest
from backends.mujoco_backend import FLOOR_SENSOR, FOOT_SENSOR, MuJoCoBackend
from backends.realism import VELOCITY_UNIT, noise_draws
from controller import kernels
from controller.balance import BalanceController
from controller.mjcalls import mujoco_library

_MJ = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
_LIB = mujoco_library()
MJ_STEP, MJ_STEP1, MJ_STEP2 = _MJ(("mj_step", _LIB)), _MJ(("mj_step1", _LIB)), _MJ(("mj_step2", _LIB))
MJ_KINEMATICS, MJ_SUBTREE_VEL = _MJ(("mj_kinematics", _LIB)), _MJ(("mj_subtreeVel", _LIB))
MJU_MULQUAT = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)(("mju_mulQuat", _LIB))

DONE, FALLEN, GAVE_UP = 0, 1, 2
"""How :func:`run_ticks` ended: all ticks done; fallen for good; something for the Python loop."""


def drop_stale_cache(cache_dir: Path | None = None) -> bool:
    """Delete :func:`run_ticks`' cached machine code when the kernels it compiles in have changed.

    numba keys a cached function on its own source file only; :func:`run_ticks` compiles in
    the kernels of :mod:`controller.kernels` and :mod:`backends.mujoco_kernels`, so after a
    change there (a ``git pull`` on an editable install) it would go on running the old ones.
    A hash of both files, kept beside the cache, says when. Returns whether it deleted any."""
    cache = cache_dir if cache_dir is not None else Path(__file__).parent / "__pycache__"
    stamp = hashlib.sha256(b"".join(Path(mod.__file__).read_bytes()  # type: ignore[arg-type]
                                    for mod in (kernels, mujoco_kernels))).hexdigest()
    mark = cache / "mujoco_loop.kernels-sha256"
    try:
        if mark.read_text() == stamp:
            return False
    except OSError:
        pass
    stale = list(cache.glob("mujoco_loop.run_ticks-*.nb[ci]"))
    for f in stale:
        f.unlink(missing_ok=True)
    try:
        cache.mkdir(exist_ok=True)
        mark.write_text(stamp)
    except OSError:
        pass  # a read-only install: numba caches elsewhere there, or not at all
    return bool(stale)


drop_stale_cache()


@njit(cache=True, error_model="numpy")
def run_ticks(k0: int, k1: int, push_tick: int, fns, sim, est, ctrl, push, truth, real, rows: np.ndarray):
    """Ticks ``k0 .. k1 - 1`` of a push test; returns (status, ticks done up to).

    ``fns``: the MuJoCo function pointers (step, step1, step2, kinematics, subtreeVel, mulQuat).
    ``sim``: the simulation's pointers, views and indices; ``est``: the estimator's; ``ctrl``:
    the controller's gains, limits and state; ``push``: the push and its state (updated in
    place); ``truth``: what the scoring needs; ``real``: the realism (resolutions, the noise of
    every tick's observation, the latency ring and the last applied command, updated in place).
    Each row of ``rows`` is the push test's trace row of that tick.
    """
    step, step1, step2, kinematics, subtree_vel, mul_quat = fns
    (m, d, clock, n_substeps, qpos, qvel, sensordata, ctrl_view, xfrc, xpos, xmat, xipos, subtree_com, subtree_linvel,
     warning_number, bad_warnings, q_adr, qd_adr, act_adr, s_quat, s_gyro, s_acc, ctrl_lo, ctrl_hi) = sim
    m_est, d_est, est_qpos, est_q_adr, kin, alpha_vel, alpha_rate, omega, dt, foot_anchor, holding, filt = est
    (kp, kd, scale, axis, cp_ref, q_base, sign_matrix, q_min, q_max, last, max_step, sensor_state, q_prev,
     imu_prev, max_joint_step, frozen_ticks) = ctrl
    push_force, push_point, push_body, push_state = push
    (root, feet, feet_xy0, truth_omega, fall_tilt, min_com_z, foot_sensors, floor_sensor) = truth
    (enc_res, vel_res, gyro_on, gyro_bias, gyro_noise, acc_on, acc_noise, tilt_on, turns, latency, ring, ring_state,
     applied, deadband) = real
    n_feet = feet.shape[0]
    for k in range(k0, k1):
        # -- the observation (MuJoCoBackend._observe) -----------------------------------------
        q = qpos[q_adr]
        qd = qvel[qd_adr]
        quat = sensordata[s_quat:s_quat + 4].copy()
        gyro = sensordata[s_gyro:s_gyro + 3].copy()
        accel = sensordata[s_acc:s_acc + 3].copy()
        if enc_res > 0.0:
            q = np.rint(q / enc_res) * enc_res
            qd = np.rint(qd / vel_res) * vel_res
        if gyro_on:
            gyro = gyro + gyro_bias + gyro_noise[k]
        if acc_on:
            accel = accel + acc_noise[k]
        if tilt_on:
            turned = np.empty(4)
            turn = turns[k].copy()
            mul_quat(turned.ctypes.data, quat.ctypes.data, turn.ctypes.data)
            quat = turned
        # -- the controller (BalanceController.step) ------------------------------------------
        code, _i, _v = kernels.check_sensors(q, qd, quat, gyro, accel, q_prev, imu_prev, sensor_state,
                                             max_joint_step, frozen_ticks)
        if code != 0:
            return GAVE_UP, k
        for i in range(q_adr.shape[0]):
            est_qpos[est_q_adr[i]] = q[i]
        kinematics(m_est, d_est)
        r, shift, com_e, com_vel_raw, corners, touching, fic, ftouch = kernels.estimate(
            kin[0], kin[1], kin[2], kin[3], kin[4], kin[5], kin[6], kin[7], kin[8], kin[9], kin[10], kin[11],
            kin[12], kin[13], kin[14], kin[15], kin[16], kin[17], quat, gyro, qd, -1, foot_anchor, holding)
        com_vel, cp, rate, cmp_e = kernels.filter_cp(com_e, com_vel_raw, filt, alpha_vel, alpha_rate, omega, dt)
        if not (math.isfinite(cp[0] + cp[1] + rate[0] + rate[1])):
            return GAVE_UP, k
        _e, _ed, u, target = kernels.laws(kp, kd, scale, axis, cp_ref, cp, rate, q_base, sign_matrix)
        finite, q_cmd = kernels.limit(target, q_min, q_max, last, max_step, True)  # reset() set `last`
        if not finite:
            return GAVE_UP, k
        last[:] = q_cmd
        # -- the backend (MuJoCoBackend.step) -------------------------------------------------
        finite, q_act = mujoco_kernels.command(q_cmd, ctrl_lo, ctrl_hi)
        if not finite:
            return GAVE_UP, k
        if latency > 0:  # the command takes effect `latency` ticks late; until then the last one holds
            size = latency + 1
            ring[(ring_state[0] + ring_state[1]) % size] = q_act
            ring_state[1] += 1
            if ring_state[1] > latency:
                q_act = ring[ring_state[0]].copy()
                ring_state[0] = (ring_state[0] + 1) % size
                ring_state[1] -= 1
            else:
                q_act = applied.copy()
        if deadband > 0.0:
            for i in range(q_act.shape[0]):
                if abs(q_act[i] - applied[i]) < deadband:
                    q_act[i] = applied[i]
        applied[:] = q_act
        for i in range(act_adr.shape[0]):
            ctrl_view[act_adr[i]] = q_act[i]
        if push_state[0] > 0 or push_state[1] != 0.0:
            for _s in range(n_substeps):
                mujoco_kernels.apply_push(push_force, push_point, push_body, push_state, xfrc, xpos, xmat, xipos)
                step2(m, d)
                step1(m, d)
        else:
            step2(m, d)
            for _s in range(n_substeps - 1):
                step(m, d)
            step1(m, d)
        for _s in range(n_substeps):  # d.time, added up the way MuJoCo does
            clock[0] += clock[1]
        count, largest = mujoco_kernels.health(qvel, warning_number, bad_warnings)
        if count != 0 or not largest <= 1e4:
            return GAVE_UP, k
        # -- the simulation's truth (MuJoCoBackend.ground_truth) ------------------------------
        subtree_vel(m, d)
        grf = np.zeros(3)
        cop = np.full(2, np.nan)
        moment_x = 0.0
        moment_y = 0.0
        n_foot_contacts = 0.0
        for f in range(n_feet):
            a = foot_sensors[f]
            n_foot_contacts += sensordata[a]
            # found, net force (3), net torque about pos (3), pos (3); the contacts lie in the
            # floor, so the foot's centre of pressure is pos + (-T_y, T_x) / F_z.
            fz = sensordata[a + 3]
            for i in range(3):
                grf[i] += sensordata[a + 1 + i]
            moment_x += fz * sensordata[a + 7] - sensordata[a + 5]
            moment_y += fz * sensordata[a + 8] + sensordata[a + 4]
        if grf[2] > 1e-6:
            cop[0] = moment_x / grf[2]
            cop[1] = moment_y / grf[2]
        body_on_floor = sensordata[floor_sensor] > n_foot_contacts
        com, cvel, cp_true, cmp_true, tilt, _disp = mujoco_kernels.truth(
            subtree_com, subtree_linvel, xmat, xpos, root, feet, feet_xy0, grf, truth_omega)
        fallen = tilt > fall_tilt or com[2] < min_com_z or body_on_floor
        # -- the trace row (run_push_test) ----------------------------------------------------
        row = rows[k]
        row[0] = clock[0]
        for i in range(3):
            row[1 + i] = com[i]
        for i in range(2):
            row[4 + i] = cp[i]
            row[6 + i] = cp_true[i]
            row[8 + i] = cp_ref[i]
            row[10 + i] = cop[i]
            row[12 + i] = cmp_e[i]
            row[14 + i] = cmp_true[i]
        row[16] = tilt
        row[17] = 1.0 if fallen else 0.0
        row[18] = push_force[0] if push_state[0] > 0 else 0.0
        row[19] = push_force[1] if push_state[0] > 0 else 0.0
        for g in range(u.shape[0]):
            row[20 + g] = u[g]
        if fallen and k > push_tick + 50:
            return FALLEN, k + 1
    return DONE, k1


def run_push_ticks(backend: MuJoCoBackend, ctrl: BalanceController, push: PushRequest, rows: np.ndarray,
                   push_tick: int) -> int | None:
    """A push test's ticks in :func:`run_ticks`, on a backend and controller just reset; the
    push starts at ``push_tick``. Fills ``rows`` (the trace) and returns the ticks done, or None
    when the compiled loop gave up (the caller then runs the Python loop from the start).

    The tuples are views of the objects' own state (the kernels update it in place), in the
    order :func:`run_ticks` unpacks them."""
    m, d, rm, est, lim, sc = backend.model, backend.data, backend.rm, ctrl.estimator, ctrl.limiter, ctrl.sensors
    i64 = np.int64
    sim = (m._address, d._address, np.array([d.time, m.opt.timestep]), backend.n_substeps, d.qpos, d.qvel,
           d.sensordata, d.ctrl, d.xfrc_applied, d.xpos, d.xmat, d.xipos, d.subtree_com, d.subtree_linvel,
           d.warning.number, backend._bad_warnings.astype(i64), rm.qpos_adr.astype(i64), rm.dof_adr.astype(i64),
           rm.actuator_ids.astype(i64), backend._s_quat.start, backend._s_gyro.start, backend._s_acc.start,
           backend._ctrl_lo, backend._ctrl_hi)
    est_t = (est.rm.model._address, est._data._address, est._data.qpos, rm.qpos_adr.astype(i64), est._kin_views,
             est._alpha_vel, est._alpha_rate, est.omega, est.dt, est._foot_anchor, est._holding, est._filter)
    kp, kd, on = ctrl._law_vectors()
    ctrl_t = (kp, kd, on, ctrl._group_axis.astype(i64), ctrl.cp_ref, ctrl._q_base, ctrl._sign_matrix, lim.q_min,
              lim.q_max, lim._last, lim.max_step, sc._state, sc._q_prev, sc._imu_prev, float(sc.max_joint_step),
              int(sc.frozen_ticks))
    truth = (int(rm.root_body), rm.foot_body_ids.astype(i64), backend._foot_xy0, backend._omega,
             float(backend.config.fall_tilt_rad), 0.5 * backend._standing_com_z,
             np.array([m.sensor(FOOT_SENSOR.format(f)).adr[0] for f in backend.config.foot_bodies], dtype=i64),
             int(m.sensor(FLOOR_SENSOR).adr[0]))
    fns = (MJ_STEP, MJ_STEP1, MJ_STEP2, MJ_KINEMATICS, MJ_SUBTREE_VEL, MJU_MULQUAT)
    real = _realism(backend, len(rows))
    idle = (np.zeros(3), np.zeros(3), int(rm.push_body), np.zeros(2))
    status, k = run_ticks(0, min(push_tick, len(rows)), push_tick, fns, sim, est_t, ctrl_t, idle, truth, real, rows)
    if status == GAVE_UP:
        return None
    if status == FALLEN or k >= len(rows):
        return k
    backend.push(push)
    state = np.array([float(backend._push_steps_left), 0.0])
    pushing = (backend._push_force.astype(float), backend._push_point_local.astype(float), int(backend._push_body),
               state)
    status, k = run_ticks(push_tick, len(rows), push_tick, fns, sim, est_t, ctrl_t, pushing, truth, real, rows)
    if status == GAVE_UP:
        return None
    # Leave the backend as the Python loop would (the scoring reads the final state).
    backend._push_steps_left, backend._wrench_on = int(state[0]), bool(state[1])
    return k


def _realism(backend: MuJoCoBackend, n_ticks: int) -> tuple:
    """The backend's realism for :func:`run_ticks`: every tick's observation noise drawn ahead
    from a generator seeded as the backend's reset seeds its own, in the same order (the gyro
    bias at reset, then each observation's draws: :func:`backends.realism.noise_draws` serves
    both), so both loops add the same noise."""
    r = backend.realism
    rng = np.random.default_rng(r.seed)
    bias = rng.normal(0.0, r.gyro_bias, 3) if r.gyro_bias else np.zeros(3)
    gyro, acc, turns = noise_draws(rng, r, n_ticks)
    n = backend.rm.n_joints
    latency = int(r.latency_ticks)
    return (2.0 * math.pi / r.encoder_ticks if r.encoder_ticks else 0.0, VELOCITY_UNIT,
            bool(r.gyro_noise or r.gyro_bias), bias, gyro, bool(r.accel_noise), acc, bool(r.tilt_noise), turns,
            latency, np.zeros((latency + 1, n)), np.zeros(2, dtype=np.int64), backend._applied.astype(float).copy(),
            float(r.deadband))
