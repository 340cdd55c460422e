"""The control path's arithmetic, compiled (numba).

Per tick the estimator and the laws do a few hundred multiply-adds on vectors of
3 to 30 numbers. Written with numpy that was ~150 calls of about a microsecond each,
which cost the controller more than the physics it controls; here each stage is one
compiled call. The Python classes in :mod:`controller.estimator`,
:mod:`controller.sensors` and :mod:`controller.balance` keep the state, the checks
that raise, and the API; these functions only compute.

The kinematics itself stays MuJoCo's (``mj_kinematics`` on the estimator's own
``MjData``); :func:`estimate` reads its outputs. The velocity part is the product of
MuJoCo's Jacobians with the joint velocities, written out for a chain of hinges on a
floating base (``tests/test_backend_and_estimator.py`` checks it against ``mj_jac``,
``mj_jacSite`` and ``mj_jacSubtreeCom``).

Compiled code is cached next to this file (``__pycache__``), so a process pays for
compilation once per install, not once per start. The functions keep the interpreter lock
(no ``nogil``): they take microseconds, and handing the lock over and back costs the
control thread more than that when the server's threads are busy (see
:mod:`controller.mjcalls`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

_OPTS: dict[str, Any] = {"cache": True, "fastmath": False, "error_model": "numpy"}


def as_f64(a: np.ndarray) -> np.ndarray:
    """``a`` as a contiguous float64 array, what the kernels are compiled for (itself when it
    already is one: no copy)."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice when it is a run of consecutive integers, else unchanged (a slice
    copy is cheaper than a gather)."""
    if len(index) and np.all(np.diff(index) == 1):
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


@njit(**_OPTS)
def quat_to_mat(q: np.ndarray, out: np.ndarray) -> None:
    """Rotation matrix (3, 3) of a quaternion (wxyz), normalised first."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    out[0, 0] = 1 - 2 * (y * y + z * z)
    out[0, 1] = 2 * (x * y - w * z)
    out[0, 2] = 2 * (x * z + w * y)
    out[1, 0] = 2 * (x * y + w * z)
    out[1, 1] = 1 - 2 * (x * x + z * z)
    out[1, 2] = 2 * (y * z - w * x)
    out[2, 0] = 2 * (x * z - w * y)
    out[2, 1] = 2 * (y * z + w * x)
    out[2, 2] = 1 - 2 * (x * x + y * y)


@njit(**_OPTS)
def _cross_add(a: np.ndarray, b0: float, b1: float, b2: float, scale: float, out: np.ndarray) -> None:
    """out += scale * (a x b)."""
    out[0] += scale * (a[1] * b2 - a[2] * b1)
    out[1] += scale * (a[2] * b0 - a[0] * b2)
    out[2] += scale * (a[0] * b1 - a[1] * b0)


@njit(**_OPTS)
def point_velocity(p: np.ndarray, body: int, omega: np.ndarray, root_anchor: np.ndarray, qd: np.ndarray,
                   moves: np.ndarray, axis: np.ndarray, anchor: np.ndarray, out: np.ndarray) -> None:
    """Velocity of point ``p`` fixed to ``body`` with the base's linear velocity left out:
    ``omega x (p - root_anchor) + sum_k qd_k axis_k x (p - anchor_k)`` over the joints that move
    the body (``moves[k, body]``). That is ``mj_jac(p, body) @ qvel`` with the base's linear
    velocity zero."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    _cross_add(omega, p[0] - root_anchor[0], p[1] - root_anchor[1], p[2] - root_anchor[2], 1.0, out)
    for k in range(qd.shape[0]):
        if moves[k, body]:
            _cross_add(axis[k], p[0] - anchor[k, 0], p[1] - anchor[k, 1], p[2] - anchor[k, 2], qd[k], out)


@njit(**_OPTS)
def estimate(site_xmat: np.ndarray, geom_xpos: np.ndarray, geom_xmat: np.ndarray, xipos: np.ndarray,
             jnt_xaxis: np.ndarray, jnt_xanchor: np.ndarray, root_anchor: np.ndarray,
             joint_ids: np.ndarray, moves: np.ndarray, bodies: np.ndarray, mass_fraction: np.ndarray,
             sole_ids: np.ndarray, corners_local: np.ndarray, corner_foot: np.ndarray, foot_bodies: np.ndarray,
             imu_site: int, imu_body: int, tolerance: float,
             imu_quat: np.ndarray, gyro: np.ndarray, qd: np.ndarray, swing: int, foot_anchor: np.ndarray,
             holding: np.ndarray):
    """One estimate after ``mj_kinematics`` of the encoder angles with the base at the origin,
    unrotated (the estimator's frame). See :class:`controller.estimator.Estimator`.

    ``foot_anchor`` (n_feet, 2) is updated in place for every foot that does not hold the frame
    (it is where the kinematics puts it from those that do). ``holding`` (n_feet,) says which
    feet held it last tick and is updated in place. Without a swing foot (``swing`` -1) both
    feet hold it. While a foot swings, a foot that holds the frame keeps it as long as it
    touches, and a foot that comes down (or slides in) beside it does not take it over; only
    when none of them touches do the touching feet but the swing foot hold it (and the swing
    foot, when it alone touches).

    Returns: ``r`` world-from-base rotation (3, 3), ``shift`` (3,), ``com`` (3,), the raw CoM
    velocity (3,), the world sole corners (n, 3), which touch the ground (n,), per foot whether
    it stands and whether it touches (n_feet,) each.
    """
    n_feet = foot_bodies.shape[0]
    n_joints = joint_ids.shape[0]
    n_corners = corner_foot.shape[0]
    # Joint axes and anchors of the configured joints, in joint order.
    axis = np.empty((n_joints, 3))
    anchor = np.empty((n_joints, 3))
    for k in range(n_joints):
        j = joint_ids[k]
        for i in range(3):
            axis[k, i] = jnt_xaxis[j, i]
            anchor[k, i] = jnt_xanchor[j, i]

    # Base orientation from the IMU: R_world_base = R_world_imu * R_base_imu^T.
    r_wi = np.empty((3, 3))
    quat_to_mat(imu_quat, r_wi)
    r_bi = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r_bi[i, j] = site_xmat[3 * i + j]
    r = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += r_wi[i, k] * r_bi[j, k]
            r[i, j] = s

    # Sole corners in the base frame, then rotated into the world.
    base_corners = np.empty((n_corners, 3))
    corners = np.empty((n_corners, 3))
    c = 0
    for s_i in range(sole_ids.shape[0]):
        g = sole_ids[s_i]
        for k in range(8):
            for i in range(3):
                v = geom_xpos[g, i]
                for j in range(3):
                    v += geom_xmat[g, 3 * i + j] * corners_local[s_i, k, j]
                base_corners[c, i] = v
            c += 1
    z_ground = np.inf
    for c in range(n_corners):
        for i in range(3):
            corners[c, i] = (r[i, 0] * base_corners[c, 0] + r[i, 1] * base_corners[c, 1]
                             + r[i, 2] * base_corners[c, 2])
        z_ground = min(z_ground, corners[c, 2])
    touching = np.empty(n_corners, dtype=np.bool_)
    for c in range(n_corners):
        touching[c] = corners[c, 2] <= z_ground + tolerance

    # Per foot: touching corners, whether it stands (not the swing foot), sole centre.
    n_touch = np.zeros(n_feet)
    n_all = np.zeros(n_feet)
    centers = np.zeros((n_feet, 2))
    for c in range(n_corners):
        f = corner_foot[c]
        n_all[f] += 1.0
        centers[f, 0] += corners[c, 0]
        centers[f, 1] += corners[c, 1]
        if touching[c]:
            n_touch[f] += 1.0
    feet_touching = np.empty(n_feet, dtype=np.bool_)
    feet_in_contact = np.empty(n_feet, dtype=np.bool_)
    for f in range(n_feet):
        centers[f, 0] /= n_all[f]
        centers[f, 1] /= n_all[f]
        feet_touching[f] = n_touch[f] > 0
    held = False
    for f in range(n_feet):
        held = held or (swing >= 0 and holding[f] and feet_touching[f])
    for f in range(n_feet):
        feet_in_contact[f] = feet_touching[f] and (holding[f] if held else f != swing)
    uses = np.empty(n_feet, dtype=np.bool_)  # the feet whose touching corners constrain the velocity
    any_contact = False
    for f in range(n_feet):
        uses[f] = feet_in_contact[f]
        any_contact = any_contact or feet_in_contact[f]
    if swing >= 0 and not any_contact:  # never leave the frame without an anchor
        feet_in_contact[swing] = feet_touching[swing]
        uses[swing] = feet_touching[swing]
    n_contact = 0
    for f in range(n_feet):
        if feet_in_contact[f]:
            n_contact += 1

    # Anchor: the feet sit where they were put down.
    shift = np.zeros(3)
    if swing < 0:
        # Both feet hold the frame, as they stand (the balance laws never lift one on purpose).
        for f in range(n_feet):
            shift[0] += (foot_anchor[f, 0] - centers[f, 0]) / n_feet
            shift[1] += (foot_anchor[f, 1] - centers[f, 1]) / n_feet
            holding[f] = True
    else:
        for f in range(n_feet):
            if feet_in_contact[f]:
                shift[0] += (foot_anchor[f, 0] - centers[f, 0]) / max(n_contact, 1)
                shift[1] += (foot_anchor[f, 1] - centers[f, 1]) / max(n_contact, 1)
        # A foot that does not hold the frame is where the kinematics puts it from those that
        # do: the swing foot, and a stance foot the motion lifts or drags (put down elsewhere,
        # an anchor left where it rose would move the whole frame by the difference).
        for f in range(n_feet):
            holding[f] = feet_in_contact[f]
            if not feet_in_contact[f]:
                foot_anchor[f, 0] = centers[f, 0] + shift[0]
                foot_anchor[f, 1] = centers[f, 1] + shift[1]
    shift[2] = -z_ground
    for c in range(n_corners):
        for i in range(3):
            corners[c, i] += shift[i]

    # CoM in the base frame, and the mass-weighted CoM of what each joint moves.
    com_b = np.zeros(3)
    moved_mass = np.zeros(n_joints)
    moved_com = np.zeros((n_joints, 3))
    for bi in range(bodies.shape[0]):
        b = bodies[bi]
        w = mass_fraction[bi]
        for i in range(3):
            com_b[i] += w * xipos[b, i]
        for k in range(n_joints):
            if moves[k, b]:
                moved_mass[k] += w
                for i in range(3):
                    moved_com[k, i] += w * xipos[b, i]

    # Base angular velocity from the gyro, less what the joints between base and IMU add.
    omega = np.zeros(3)
    for i in range(3):
        omega[i] = r_bi[i, 0] * gyro[0] + r_bi[i, 1] * gyro[1] + r_bi[i, 2] * gyro[2]
    for k in range(n_joints):
        if moves[k, imu_body]:
            for i in range(3):
                omega[i] -= qd[k] * axis[k, i]

    # Zero velocity at the contact points fixes the base's linear velocity.
    v_lin = np.zeros(3)
    point = np.zeros(3)
    vel = np.zeros(3)
    for f in range(n_feet):
        if not uses[f]:
            continue
        point[:] = 0.0
        for c in range(n_corners):
            if corner_foot[c] == f and touching[c]:
                for i in range(3):
                    point[i] += base_corners[c, i]
        for i in range(3):
            point[i] /= max(n_touch[f], 1.0)
        point_velocity(point, foot_bodies[f], omega, root_anchor, qd, moves, axis, anchor, vel)
        for i in range(3):
            v_lin[i] -= vel[i] / max(n_contact, 1)

    # CoM velocity: the base's motion plus each joint's motion of the mass it moves.
    v_com = np.zeros(3)
    for i in range(3):
        v_com[i] = v_lin[i]
    _cross_add(omega, com_b[0] - root_anchor[0], com_b[1] - root_anchor[1], com_b[2] - root_anchor[2], 1.0, v_com)
    for k in range(n_joints):
        mk = moved_mass[k]
        _cross_add(axis[k], moved_com[k, 0] - mk * anchor[k, 0], moved_com[k, 1] - mk * anchor[k, 1],
                   moved_com[k, 2] - mk * anchor[k, 2], qd[k], v_com)

    com = np.empty(3)
    com_vel = np.empty(3)
    for i in range(3):
        com[i] = r[i, 0] * com_b[0] + r[i, 1] * com_b[1] + r[i, 2] * com_b[2] + shift[i]
        com_vel[i] = r[i, 0] * v_com[0] + r[i, 1] * v_com[1] + r[i, 2] * v_com[2]
    return r, shift, com, com_vel, corners, touching, feet_in_contact, feet_touching


@njit(**_OPTS)
def filter_cp(com: np.ndarray, com_vel_raw: np.ndarray, state: np.ndarray, alpha_vel: float, alpha_rate: float,
              omega: float, dt: float):
    """Low-pass the CoM velocity, form the CP, its filtered rate and the LIPM CMP.

    ``state`` (9,): [has velocity, vx, vy, vz, has previous CP, cp_x, cp_y, rate_x, rate_y],
    updated in place. Returns fresh arrays: CoM velocity (3,), CP, CP rate, CMP (2,) each.
    """
    com_vel = np.empty(3)
    if state[0] == 0.0:
        for i in range(3):
            com_vel[i] = com_vel_raw[i]
        state[0] = 1.0
    else:
        for i in range(3):
            com_vel[i] = state[1 + i] + alpha_vel * (com_vel_raw[i] - state[1 + i])
    for i in range(3):
        state[1 + i] = com_vel[i]
    cp = np.empty(2)
    for i in range(2):
        cp[i] = com[i] + com_vel[i] / omega
    if state[4] != 0.0:
        for i in range(2):
            raw = (cp[i] - state[5 + i]) / dt
            state[7 + i] = state[7 + i] + alpha_rate * (raw - state[7 + i])
    state[4] = 1.0
    state[5] = cp[0]
    state[6] = cp[1]
    rate = np.empty(2)
    cmp = np.empty(2)
    for i in range(2):
        rate[i] = state[7 + i]
        cmp[i] = cp[i] - rate[i] / omega
    return com_vel, cp, rate, cmp


@njit(**_OPTS)
def check_sensors(q: np.ndarray, qd: np.ndarray, quat: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                  q_prev: np.ndarray, imu_prev: np.ndarray, state: np.ndarray, max_joint_step: float,
                  frozen_ticks: int):
    """The checks of :class:`controller.sensors.SensorCheck`, as codes.

    ``state`` (2,): [have a previous reading, identical IMU readings in a row]; ``q_prev`` (n,)
    and ``imu_prev`` (7,) are updated in place. Returns (code, index, value): 0 usable,
    1 not finite (index: 0 q, 1 qd, 2 quat, 3 gyro, 4 accel), 2 not a unit quaternion (value:
    its norm), 3 an encoder jump (index: the joint, value: the jump), 4 IMU frozen (value: the
    count).
    """
    arrays = (q, qd, quat, gyro, accel)
    for a_i in range(5):
        a = arrays[a_i]
        for i in range(a.shape[0]):
            if not math.isfinite(a[i]):
                return 1, a_i, 0.0
    norm = math.sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3])
    if abs(norm - 1.0) > 0.1:
        return 2, 0, norm
    if state[0] != 0.0:
        worst = -1
        jump = 0.0
        for i in range(q.shape[0]):
            d = abs(q[i] - q_prev[i])
            if d > jump:
                jump = d
                worst = i
        if jump > max_joint_step:
            return 3, worst, jump
    for i in range(q.shape[0]):
        q_prev[i] = q[i]
    same = state[0] != 0.0
    for i in range(4):
        same = same and quat[i] == imu_prev[i]
        imu_prev[i] = quat[i]
    for i in range(3):
        same = same and gyro[i] == imu_prev[4 + i]
        imu_prev[4 + i] = gyro[i]
    state[1] = state[1] + 1.0 if same else 0.0
    state[0] = 1.0
    if state[1] >= frozen_ticks:
        return 4, 0, state[1]
    return 0, 0, 0.0


@njit(**_OPTS)
def laws(kp: np.ndarray, kd: np.ndarray, scale: np.ndarray, axis: np.ndarray, cp_ref: np.ndarray, cp: np.ndarray,
         cp_rate: np.ndarray, q_base: np.ndarray, sign_matrix: np.ndarray):
    """The paper's group laws (eq. 17-18) for every group at once.

    ``e = cp_ref - cp``, ``e_dot = -cp_rate`` (the reference is constant while standing);
    ``u_g = (kp_g * e[axis_g] + kd_g * e_dot[axis_g]) * scale_g`` [rad]; the joint targets are
    ``q_base + S @ u`` with ``S`` the groups' joints and signs, (n_joints, n_groups).
    Returns (e (2,), e_dot (2,), u (n_groups,), targets (n_joints,)).
    """
    error = np.empty(2)
    rate = np.empty(2)
    for i in range(2):
        error[i] = cp_ref[i] - cp[i]
        rate[i] = -cp_rate[i]
    u = np.empty(kp.shape[0])
    for g in range(kp.shape[0]):
        a = axis[g]
        u[g] = (kp[g] * error[a] + kd[g] * rate[a]) * scale[g]
    q = q_base.copy()
    for j in range(sign_matrix.shape[0]):
        for g in range(sign_matrix.shape[1]):
            s = sign_matrix[j, g]
            if s != 0.0:
                q[j] += s * u[g]
    return error, rate, u, q


@njit(**_OPTS)
def limit(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, last: np.ndarray, max_step: np.ndarray,
          have_last: bool):
    """Joint limits, then the rate limit around ``last``. Returns (finite, the limited targets)."""
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        v = q[i]
        if not math.isfinite(v):
            return False, out
        v = min(max(v, q_min[i]), q_max[i])
        if have_last:
            v = min(max(v, last[i] - max_step[i]), last[i] + max_step[i])
        out[i] = v
    return True, out
