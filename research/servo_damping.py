"""Can a sway find a servo's damping? A study in the simulation of a hidden plant (2026-12-25).

``pushlab identify`` finds each group's stiffness and play from its step's present current,
but not its damping (it reports an effective one, 1-3x the plant's, and keeps the model's).
Here each plant group in turn is swayed by a sinusoid at two amplitudes on
:class:`backends.mujoco_backend.MuJoCoBackend` given a random hidden plant, and the servo's
torque ``k (goal - q)`` is split into its part in phase with the joint's position (inertia,
weight) and its part in phase with its velocity: ``b w A`` (the damping) plus ``4 f / pi``
(Coulomb friction and play, the same at both amplitudes). The slope between the two amplitudes
is the damping, what is left the friction.

    python -m research.servo_damping [--seed 5] [--hz 2] [--amp-deg 3] [--grid-deg 0.25] [--no-gears]

Two estimates per group: ``staircase`` takes the goals' fundamental at the middle of each hold
(a goal acts for a control period from when the servo takes it), ``sampled`` the servo's torque
as a servo would report it at each reading (the model's actuator force then). Findings are in
docs/notes/2026-12-25-servo-damping.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from backends.mujoco_backend import MuJoCoBackend, build_model
from backends.plant import group_of_joint, random_plant
from controller.types import Command
from robots import resolve_robot


def phasor(t: np.ndarray, y: np.ndarray, w: float) -> np.ndarray:
    """(2, n): sine and cosine coefficients of ``y`` sampled at ``t``, beside an offset."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    return np.linalg.lstsq(basis, y, rcond=None)[0][:2]


def along_velocity(torque: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The torque phasor's part along the velocity of ``q``'s phasor, and ``q``'s amplitude."""
    amp = np.hypot(q[0], q[1])
    return (torque[0] * -q[1] + torque[1] * q[0]) / amp, amp


def sway(backend: MuJoCoBackend, idx: np.ndarray, signs: np.ndarray, amp: float, hz: float,
         grid: float, cycles: int = 3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One sway at ``amp``: per estimate, (the velocity part [N*m], the velocity's amplitude [rad/s])."""
    dt = backend.control_period_s
    w = 2.0 * math.pi * hz
    q0 = backend.rm.q_nominal.copy()
    for _ in range(int(1.0 / dt)):
        backend.step(Command(q0))
    acts = backend.rm.actuator_ids[idx]
    ramp, n = int(round(1.0 / hz / dt)), int(round(cycles / hz / dt))
    t, goal, q, force = [], [], [], []
    for k in range(ramp + n):
        s = min(1.0, k * dt * hz)
        g = q0.copy()
        g[idx] += signs * grid * np.round(s * amp * math.sin(w * k * dt) / grid)
        obs = backend.step(Command(g))
        if k >= ramp:
            t.append((k + 1) * dt)  # the reading after the control period the goal was held
            goal.append(g[idx])
            q.append(obs.q[idx])
            force.append(backend.data.actuator_force[acts].copy())
    t_, goal_, q_, force_ = (np.array(x) for x in (t, goal, q, force))
    k_servo = backend.model.actuator_gainprm[acts, 0]
    qq = phasor(t_, q_, w)
    out = {}
    gg = phasor(t_ - 0.5 * dt, goal_, w)  # each goal held over the control period before its reading
    out["staircase"] = along_velocity(k_servo * (gg - qq), qq)
    out["sampled"] = along_velocity(phasor(t_, force_, w), qq)
    return {key: (a, w * v) for key, (a, v) in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--hz", type=float, default=2.0)
    ap.add_argument("--amp-deg", type=float, default=3.0)
    ap.add_argument("--ratio", type=float, default=0.5)
    ap.add_argument("--grid-deg", type=float, default=0.25,
                    help="goals rounded to this, more than a servo's deadband (0: not rounded)")
    ap.add_argument("--no-gears", action="store_true", help="the plant without deadband and play")
    args = ap.parse_args()
    config = resolve_robot("surena_mini")
    plant = random_plant(config, build_model(config), args.seed)
    if args.no_gears:
        plant = dataclasses.replace(plant, servo={g: dataclasses.replace(s, deadband_rad=0.0, backlash_rad=0.0)
                                                  for g, s in plant.servo.items()})
    groups = group_of_joint(config)
    signs_of = {j: float(s) for g in config.groups for j, s in zip(g.joints, g.signs, strict=True)}
    grid = math.radians(args.grid_deg) if args.grid_deg > 0 else 1e-9
    print(f"random:{args.seed}, {args.hz:g} Hz, {args.amp_deg:g} and {args.ratio * args.amp_deg:g} deg, "
          f"goals on a {args.grid_deg:g} deg grid{', no deadband or play' if args.no_gears else ''}")
    print(f"{'group':20s} {'hidden b':>9s} {'staircase':>10s} {'sampled':>8s} {'hidden f':>9s} {'f found':>8s}")
    for g in dict.fromkeys(groups.values()):
        idx = np.array([k for k, j in enumerate(config.joints) if groups[j] == g])
        signs = np.array([signs_of.get(config.joints[k], 1.0) for k in idx])
        amp = math.radians(args.amp_deg)
        runs = []
        for a in (amp, args.ratio * amp):
            backend = MuJoCoBackend(config, plant=plant)
            backend.reset()
            runs.append(sway(backend, idx, signs, a, args.hz, grid))
        figures = {}
        for key in ("staircase", "sampled"):
            (a1, v1), (a2, v2) = runs[0][key], runs[1][key]
            slope = (a1 - a2) / (v1 - v2)
            figures[key] = (float(np.mean(slope)), float(np.mean(a1 - slope * v1)) * math.pi / 4.0)
        s = plant.servo[g]
        print(f"{g:20s} {s.damping_Nms_per_rad:9.3f} {figures['staircase'][0]:10.3f} {figures['sampled'][0]:8.3f} "
              f"{s.friction_Nm:9.4f} {figures['staircase'][1]:8.4f}")


if __name__ == "__main__":
    main()
