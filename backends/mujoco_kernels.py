"""Compiled per-tick arithmetic of the MuJoCo backend (numba; see :mod:`controller.kernels`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

_OPTS: dict[str, Any] = {"cache": True, "error_model": "numpy"}


@njit(**_OPTS)
def floor_contacts(geom: np.ndarray, efc_address: np.ndarray, dim: np.ndarray, frame: np.ndarray,
                   pos: np.ndarray, friction: np.ndarray, efc_force: np.ndarray, geom_class: np.ndarray,
                   pair_kind: np.ndarray):
    """Ground reaction force, CoP and contact points of the floor-foot contacts, after ``mj_step2``.

    A contact's kind is ``pair_kind[class(g1) * 4 + class(g2)]``: 1 floor-foot, 2 floor-body.
    The forces are ``mj_contactForce``'s decoding of pyramidal cones (the normal force the sum
    of the four edge forces, each tangent the difference of a pair times its friction), rotated
    out of the contact frame and signed so that they push the robot up.

    Returns (decoded, grf (3,), cop (2,), contact xy (k, 2), body on floor). ``decoded`` is False
    when some floor-foot contact is not a 3-D pyramidal contact in the constraint set; the
    caller then decodes with ``mj_contactForce``.
    """
    n = geom.shape[0]
    grf = np.zeros(3)
    cop = np.full(2, np.nan)
    body_on_floor = False
    n_feet = 0
    for i in range(n):
        kind = pair_kind[geom_class[geom[i, 0]] * 4 + geom_class[geom[i, 1]]]
        if kind == 2:
            body_on_floor = True
        elif kind == 1:
            n_feet += 1
    xy = np.empty((n_feet, 2))
    k = 0
    moment_x = 0.0
    moment_y = 0.0
    for i in range(n):
        if pair_kind[geom_class[geom[i, 0]] * 4 + geom_class[geom[i, 1]]] != 1:
            continue
        a = efc_address[i]
        if dim[i] != 3 or a < 0:
            return False, grf, cop, xy, body_on_floor
        f0, f1, f2, f3 = efc_force[a], efc_force[a + 1], efc_force[a + 2], efc_force[a + 3]
        normal = f0 + f1 + f2 + f3
        t1 = (f0 - f1) * friction[i, 0]
        t2 = (f2 - f3) * friction[i, 1]
        f = np.empty(3)
        for j in range(3):  # frame rows: normal, tangent 1, tangent 2
            f[j] = normal * frame[i, j] + t1 * frame[i, 3 + j] + t2 * frame[i, 6 + j]
        if f[2] < 0:
            for j in range(3):
                f[j] = -f[j]
        for j in range(3):
            grf[j] += f[j]
        moment_x += f[2] * pos[i, 0]
        moment_y += f[2] * pos[i, 1]
        xy[k, 0] = pos[i, 0]
        xy[k, 1] = pos[i, 1]
        k += 1
    if grf[2] > 1e-6:
        cop[0] = moment_x / grf[2]
        cop[1] = moment_y / grf[2]
    return True, grf, cop, xy, body_on_floor


@njit(**_OPTS)
def health(qvel: np.ndarray, warning_number: np.ndarray, bad: np.ndarray):
    """(count of MuJoCo's bad-state warnings, largest |qvel|; NaN when some qvel is not finite)."""
    count = 0
    for i in range(bad.shape[0]):
        count += warning_number[bad[i]]
    largest = 0.0
    for v in qvel:
        if not math.isfinite(v):
            return count, np.nan
        largest = max(largest, abs(v))
    return count, largest


@njit(**_OPTS)
def command(q: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """(every target finite, the targets clamped to the actuators' control range)."""
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        v = q[i]
        if not math.isfinite(v):
            return False, out
        out[i] = min(max(v, lo[i]), hi[i])
    return True, out


@njit(**_OPTS)
def truth(subtree_com: np.ndarray, subtree_linvel: np.ndarray, xmat: np.ndarray, xpos: np.ndarray, root: int,
          feet: np.ndarray, feet_xy0: np.ndarray, grf: np.ndarray, omega: float):
    """The simulation's CoM (3,), CoM velocity (3,), CP (2,), CMP (2,) from the total ground
    reaction force (NaN without one), the base's tilt [rad] and how far the feet have moved [m]."""
    com = subtree_com[root].copy()
    com_vel = subtree_linvel[root].copy()
    cp = np.empty(2)
    cmp = np.full(2, np.nan)
    for i in range(2):
        cp[i] = com[i] + com_vel[i] / omega
        if grf[2] > 1e-6:
            cmp[i] = com[i] - com[2] * grf[i] / grf[2]
    tilt = math.acos(max(-1.0, min(1.0, xmat[root, 8])))  # the base's z axis . vertical
    disp = 0.0
    for k in range(feet.shape[0]):
        dx = xpos[feet[k], 0] - feet_xy0[k, 0]
        dy = xpos[feet[k], 1] - feet_xy0[k, 1]
        disp = max(disp, math.sqrt(dx * dx + dy * dy))
    return com, com_vel, cp, cmp, tilt, disp


@njit(**_OPTS)
def apply_push(force: np.ndarray, point_local: np.ndarray, body: int, state: np.ndarray, xfrc: np.ndarray,
               xpos: np.ndarray, xmat: np.ndarray, xipos: np.ndarray) -> None:
    """The push's wrench on its body for one substep: ``force`` [N] at ``point_local`` (body
    frame), as a force and a torque about the body's CoM in ``xfrc_applied``.
    ``state``: [substeps of push left, wrench on (0/1)], updated; with none left the wrench
    is cleared."""
    if state[0] <= 0:
        for i in range(6):
            xfrc[body, i] = 0.0
        state[1] = 0.0
        return
    state[1] = 1.0
    p = np.empty(3)
    for i in range(3):
        p[i] = xpos[body, i] + (xmat[body, 3 * i] * point_local[0] + xmat[body, 3 * i + 1] * point_local[1]
                                + xmat[body, 3 * i + 2] * point_local[2]) - xipos[body, i]
    xfrc[body, 0], xfrc[body, 1], xfrc[body, 2] = force[0], force[1], force[2]
    xfrc[body, 3] = p[1] * force[2] - p[2] * force[1]
    xfrc[body, 4] = p[2] * force[0] - p[0] * force[2]
    xfrc[body, 5] = p[0] * force[1] - p[1] * force[0]
    state[0] -= 1
