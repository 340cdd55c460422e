"""Can the robot take its weight off one foot, and how fast? The first thing a step needs.

A step begins by unloading the swing foot: until the stance foot carries the whole weight,
"lifting" the swing foot only lowers the pelvis over it. This measures that on the robot
standing still, with no push and no balance controller, so that only the robot and its
servos are measured. Every tick both legs' angles come from the model's leg IK
(``controller.stepping.LegIK``) for a planned pelvis, upright, where it stood, and go to the
servos through the configured joint-limit and rate clamp:

1. ``--shift-s`` (min-jerk; 0: no shift): the planned pelvis moves ``--shift-share`` of the
   way across toward over the stance foot (the right one), both feet kept where they are;
2. ``--lift-s``: the left foot rises ``--height`` straight up (min-jerk);
3. then both are held for ``--hold-s``.

It prints, every 20 ms, the floor's normal load on each foot, the swing sole's clearance
(its lowest corner above the floor) and the CoM across; then when the swing foot's load
first stayed zero, the clearance it had at the end of the lift, whether the robot stood
(it need not: nothing balances it), and how far the lift bends the knee from the nominal
pose, and how long that takes at the configured servo speed::

    python -m research.single_support --robot robotis_op3 --model ../shared/robots/robotis_op3/scene.xml --shift-s 0
    python -m research.single_support --robot robotis_op3 --model ../shared/robots/robotis_op3/scene.xml --lift-s 0.4
    python -m research.single_support --shift-s 0          # surena_mini

A 3 cm lift in 0.2 s, the time a step has, without a shift: the OP3 model's swing sole is
1.1 mm clear at the end of it, ``surena_mini``'s 15.4 mm (README, "Stepping").
"""

from __future__ import annotations

import argparse
import copy
import sys

import mujoco
import numpy as np

from backends.base import Command
from backends.mujoco_backend import MuJoCoBackend
from controller.balance import CommandLimiter
from controller.stepping import LegIK, min_jerk
from robots import resolve_robot


def foot_loads(model: mujoco.MjModel, state: mujoco.MjData, bodies: list[int]) -> list[float]:
    """The floor's normal force [N] on each of these bodies, from a full forward pass on a copy
    of ``state`` (the backend leaves its data between substeps, contacts newer than forces)."""
    data = copy.copy(state)
    mujoco.mj_forward(model, data)
    loads = [0.0] * len(bodies)
    wrench = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if c.efc_address < 0:  # not in the constraint solve (beyond its margin): no force
            continue
        pair = {int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])}
        for k, b in enumerate(bodies):
            if pair == {b, 0}:
                mujoco.mj_contactForce(model, data, i, wrench)
                loads[k] += abs(float((c.frame.reshape(3, 3).T @ wrench[:3])[2]))
    return loads


def run(config, shift_s: float, shift_share: float, lift_s: float, height: float, hold_s: float,
        quiet: bool = False) -> dict:
    """One weight shift and lift; the outcome as a dict."""
    backend = MuJoCoBackend(config)
    obs = backend.reset()
    rm, m, d = backend.rm, backend.model, backend.data
    if config.stepping is None:
        raise SystemExit(f"{config.name} has no [stepping] legs to drive")
    ik = LegIK(rm, config.stepping.legs)
    left, right = (0, 1) if d.xpos[ik.foot_body[0]][1] > d.xpos[ik.foot_body[1]][1] else (1, 0)
    swing, stance = left, right
    limiter = CommandLimiter(rm.q_min, rm.q_max, config.rate_limit_rad_s * config.control_period_s)
    limiter.reset(obs.q)
    feet = [ik.foot_body[f] for f in (0, 1)]
    pelvis0 = d.xpos[rm.root_body].copy()
    start = [(d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()) for b in feet]
    sole = rm.sole_foot == swing
    floor = float(rm.sole_corners_world(d)[sole].reshape(-1, 3)[:, 2].min())
    q = obs.q.copy()
    q_leg = [obs.q[idx].copy() for idx in ik.joint_index]
    dt = config.control_period_s
    unloaded_at, clearance, fell_at, free = None, 0.0, None, 0
    for k in range(round((shift_s + lift_s + hold_s) / dt)):
        t = (k + 1) * dt
        pelvis = pelvis0.copy()
        if shift_s > 0:
            pelvis[1] += shift_share * min_jerk(t / shift_s) * (start[stance][0][1] - pelvis0[1])
        lift = height * min_jerk((t - shift_s) / lift_s) if t > shift_s else 0.0
        for f in (0, 1):
            goal = start[f][0] + (np.array([0.0, 0.0, lift]) if f == swing else 0.0)
            q_leg[f], _ = ik.solve(f, q_leg[f], goal - pelvis, start[f][1], iterations=10)
            q[ik.joint_index[f]] = q_leg[f]
        obs = backend.step(Command(limiter(q)))
        loads = foot_loads(m, d, feet)
        up = float(rm.sole_corners_world(d)[sole].reshape(-1, 3)[:, 2].min()) - floor
        free = free + 1 if loads[swing] == 0.0 else 0
        if unloaded_at is None and free == 2:  # two ticks in a row: not a bounce
            unloaded_at = t - dt
        if t <= shift_s + lift_s + 1e-9:
            clearance = up
        truth = backend.ground_truth()
        if not quiet and k % 2 == 1:
            print(f"  t {t:4.2f} s  load left {loads[left]:5.1f} N, right {loads[right]:5.1f} N  "
                  f"swing sole {1000 * up:5.1f} mm up  CoM across {1000 * truth.com[1]:+6.1f} mm")
        if truth.fallen:
            fell_at = t
            break
    # What the lift asks of the knee: from the nominal pose to the foot ``height`` up, flat.
    idx = ik.joint_index[swing]
    q0 = rm.q_nominal[idx]
    p0, r0 = ik.foot_pose(swing, q0)
    q1, _ = ik.solve(swing, q0, p0 + np.array([0.0, 0.0, height]), r0, iterations=60)
    knee = abs(float(q1[3] - q0[3]))
    return {"unloaded_at_s": unloaded_at, "clearance_m": clearance, "fell_at_s": fell_at,
            "knee_rad": knee, "knee_s": knee / config.rate_limit_rad_s}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model", default=None, help="model file (the OP3 needs one)")
    ap.add_argument("--shift-s", type=float, default=0.12, help="weight shift time [s], 0 for none")
    ap.add_argument("--shift-share", type=float, default=1.0, help="of the way over the stance foot")
    ap.add_argument("--lift-s", type=float, default=0.2, help="lift time [s]")
    ap.add_argument("--height", type=float, default=0.03, help="lift [m]")
    ap.add_argument("--hold-s", type=float, default=0.5, help="hold afterwards [s]")
    ap.add_argument("--quiet", action="store_true", help="only the outcome")
    args = ap.parse_args()
    config = resolve_robot(args.robot, model=args.model)
    r = run(config, args.shift_s, args.shift_share, args.lift_s, args.height, args.hold_s, quiet=args.quiet)
    unloaded = "never" if r["unloaded_at_s"] is None else f"{r['unloaded_at_s']:.2f} s"
    end = "stood" if r["fell_at_s"] is None else f"fell at {r['fell_at_s']:.2f} s"
    print(f"{config.name}: shift {args.shift_s:.2f} s ({args.shift_share:.0%}), lift {1000 * args.height:.0f} mm "
          f"in {args.lift_s:.2f} s: swing foot unloaded {unloaded}, {1000 * r['clearance_m']:.1f} mm clear at the "
          f"end of the lift; {end}. The lift bends the knee {r['knee_rad']:.2f} rad from the nominal pose, "
          f"{r['knee_s']:.2f} s at {config.rate_limit_rad_s:g} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
