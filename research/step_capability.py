"""Can one step save the robot? A world-frame swing on the simulation's true pelvis.

The stepping strategy (``controller/stepping.py``) does not yet recover pushes that the
ankle, hip and arms cannot (README, "Stepping"). This experiment separates the robot from
the estimator: the swing foot follows a path laid out in the world, from where the foot is
at lift-off (a pushed robot already tilts) up, across and down onto the floor, the sole flat;
every tick the leg's joint angles come from the model's leg IK (``controller.stepping.LegIK``)
seen from the simulation's *true* pelvis pose, ahead of the planned angles by ``lead`` of
their rate. The stance foot stays where it is while its leg turns the pelvis upright
(``lean`` toward the step). After the swing both legs bring the upright pelvis between the
feet, ``mix`` of the way toward over the CP seen at touch-down, ``drop`` lower. Before the
step, and for the arms throughout, the paper's controller (ankle, hip, arms) runs as usual.

The step starts ``delay`` ticks after the push begins, to ``dx`` ahead (``dy`` out) of the
swing foot. This is the experiment that showed what one step can do; the stepping strategy
(``controller/stepping.py``) is the same swing closed loop (the estimator, encoders and IMU,
its own trigger), and ``python -m research.tune_stepping`` searches its profile. The stored
parameter sets were found with ``--search`` (Optuna, TPE); with them::

    python -m research.step_capability            # every stored set at its impulses
    python -m research.step_capability --robot robotis_op3 --model ../shared/robots/robotis_op3/scene.xml
    python -m research.step_capability --set fwd_2.4 --impulses 2.4 --trace
    python -m research.step_capability --search 300 --impulses 2.4,2.6 [--direction 180] [--seed 0]
    python -m research.step_capability --set fwd_2.2 --direction 180 --strategies ankle,arm --trace

``--strategies`` picks the balance strategies that run before and beside the step (without
``hip`` the torso is not bowed with the push). Prints, per run, whether the robot stood
2.5 s after the push or when it fell, where the swing foot came down and where the true CP
was then.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from backends.base import Command, PushRequest
from backends.mujoco_backend import MuJoCoBackend
from controller.balance import BalanceController, CommandLimiter
from controller.stepping import LegIK, min_jerk, ramp
from robots import resolve_robot

# Found by --search (0.1 s pushes forward), per robot, each with the impulses it is shown at.
# Times are fractions of the swing T [s]; lengths in metres; angles in rad.
SURENA_SETS = {
    "fwd_2.0": ({"delay": 7, "T": 0.2424, "dx": 0.1485, "dy": 0.0214, "h": 0.0563, "up": 0.2794, "down": 0.3542,
                 "x0": 0.3073, "lead": 0.0268, "lean": 0.0654, "crouch": 0.0018, "land": 0.3250, "mix": 0.5174,
                 "drop": 0.0216}, (2.0, 2.2)),
    "fwd_2.2": ({"delay": 8, "T": 0.2448, "dx": 0.1531, "dy": -0.0196, "h": 0.0564, "up": 0.2406, "down": 0.2951,
                 "x0": 0.3730, "lead": 0.0134, "lean": 0.0584, "crouch": 0.0022, "land": 0.3825, "mix": 0.4118,
                 "drop": 0.0040}, (2.2, 2.3)),
    "fwd_2.4": ({"delay": 4, "T": 0.2940, "dx": 0.2167, "dy": -0.0191, "h": 0.0595, "up": 0.1080, "down": 0.2914,
                 "x0": 0.3276, "lead": 0.0287, "lean": -0.0254, "crouch": 0.0047, "land": 0.3952, "mix": 0.3753,
                 "drop": 0.0295}, (2.4, 2.5)),
    # A knife edge, not a capability: stands at 2.55 N*s, falls at 2.5 and 2.6.
    "edge_2.55": ({"delay": 1, "T": 0.2197, "dx": 0.2188, "dy": -0.0199, "h": 0.06, "up": 0.1369,
                   "down": 0.1026, "x0": 0.3903, "lead": 0.0494, "lean": -0.0853, "crouch": 0.008, "land": 0.4932,
                   "mix": 0.5646, "drop": 0.0175}, (2.5, 2.55, 2.6)),
}
OP3_SETS = {
    # The OP3's joints are slower (its model: armature 0.045, damping 1.08): the step starts
    # 0.1 s into the push and takes 0.32 s.
    "fwd_1.9": ({"delay": 10, "T": 0.3238, "dx": 0.1851, "dy": 0.0189, "h": 0.0302, "up": 0.5798, "down": 0.4435,
                 "x0": 0.0134, "lead": 0.0062, "lean": -0.1839, "crouch": 0.0192, "land": 0.2435, "mix": 0.5899,
                 "drop": 0.003}, (1.8, 1.9, 2.0, 2.1)),
}
SETS = {"surena_mini": SURENA_SETS, "robotis_op3": OP3_SETS}
SPACE = {"delay": (1, 12), "T": (0.15, 0.35), "dx": (0.08, 0.24), "dy": (-0.02, 0.04), "h": (0.01, 0.06),
         "up": (0.1, 0.6), "down": (0.1, 0.6), "x0": (0.0, 0.4), "lead": (0.0, 0.05), "lean": (-0.2, 0.3),
         "crouch": (0.0, 0.04), "land": (0.15, 0.5), "mix": (0.0, 1.0), "drop": (0.0, 0.04)}
PUSH_TICK = 50
TICKS = 300


def run(config, impulse: float, p: dict, direction_deg: float = 0.0, trace: bool = False,
        strategies: str = "ankle,hip,arm") -> dict:
    """One push and one step with parameters ``p``; the outcome as a dict."""
    backend = MuJoCoBackend(config)
    obs = backend.reset()
    ctrl = BalanceController(config, robot_model=backend.rm, strategies=strategies)
    ctrl.reset(obs.q)
    rm, d = backend.rm, backend.data
    ik = LegIK(rm, config.stepping.legs)
    root, feet = rm.root_body, ik.foot_body
    sw, st = 0, 1  # the left foot steps
    sign = math.cos(math.radians(direction_deg))
    limiter = CommandLimiter(rm.q_min, rm.q_max, config.rate_limit_rad_s * config.control_period_s)
    limiter.reset(obs.q)
    phase, landed, triggered_at = "stand", None, None

    def pose():  # the pelvis position and rotation the step works with
        return d.xpos[root].copy(), d.xmat[root].reshape(3, 3).copy()

    def foot(f: int):  # a foot body's position and rotation
        return d.xpos[feet[f]].copy(), d.xmat[feet[f]].reshape(3, 3).copy()

    for k in range(TICKS):
        if k == PUSH_TICK:
            backend.push(PushRequest(impulse=impulse, duration=0.1, direction_deg=direction_deg))
        step = ctrl.step(obs)
        q = step.command.q_target.copy()
        if k == PUSH_TICK + int(p["delay"]) and phase == "stand":
            phase, t0, triggered_at = "swing", k, k - PUSH_TICK
            (sw0, flat), (st0, _) = foot(sw), foot(st)
            q_leg = [obs.q[ik.joint_index[f]].copy() for f in (0, 1)]
            pelvis0, planned = pose()[0], None
        if phase != "stand":
            pelvis, rot = pose()
            if phase == "swing":
                s = min(1.0, (k + 1 - t0) * config.control_period_s / p["T"])
                z = p["h"] * min(ramp(0.0, p["up"], s), 1.0 - ramp(1.0 - p["down"], 1.0, s)) - 0.004 * s
                goal = sw0 + np.array([sign * p["dx"] * ramp(p["x0"], 1.0, s), p["dy"] * ramp(0.0, 1.0, s), z])
                q_leg[sw], _ = ik.solve(sw, q_leg[sw], rot.T @ (goal - pelvis), rot.T @ flat, iterations=10)
                lead = 0.0 if planned is None or s >= 1.0 else p["lead"] * (q_leg[sw] - planned) / config.control_period_s
                planned = q_leg[sw].copy()
                q[ik.joint_index[sw]] = q_leg[sw] + lead
                lean = sign * p["lean"]
                upright = np.array([[math.cos(lean), 0, math.sin(lean)], [0, 1, 0], [-math.sin(lean), 0, math.cos(lean)]])
                drop = max(0.0, pelvis[2] - (pelvis0[2] - p["crouch"] * min_jerk(s)))
                stance = foot(st)[0] - pelvis + np.array([0.0, 0.0, drop])
                q_leg[st], _ = ik.solve(st, q_leg[st], upright.T @ stance, upright.T @ flat, iterations=10)
                q[ik.joint_index[st]] = q_leg[st]
                if s >= 1.0:
                    phase, t1, pelvis1 = "land", k, pelvis.copy()
                    sw1, st1 = foot(sw)[0], foot(st)[0]
                    cp1 = backend.ground_truth().cp.copy()
                    landed = (d.xpos[feet[sw]][:2].round(3).tolist(), backend.ground_truth().cp.round(3).tolist(),
                              round((k - PUSH_TICK) * 0.01, 2))
            else:
                s = min_jerk((k + 1 - t1) * config.control_period_s / p["land"])
                mid = 0.5 * (sw1 + st1)
                x = min(max(mid[0] + p["mix"] * (cp1[0] - mid[0]), min(sw1[0], st1[0])), max(sw1[0], st1[0]))
                pelvis_cmd = pelvis1 + (np.array([x, mid[1], pelvis1[2] - p["drop"]]) - pelvis1) * s
                for f, at in ((sw, sw1), (st, st1)):
                    target = np.array([at[0], at[1], st0[2]])
                    q_leg[f], _ = ik.solve(f, q_leg[f], target - pelvis_cmd, flat, iterations=10)
                    q[ik.joint_index[f]] = q_leg[f]
        obs = backend.step(Command(q_target=limiter(q)))
        truth = backend.ground_truth()
        if trace and k >= PUSH_TICK and (k - PUSH_TICK) % 3 == 0:
            pitch = math.degrees(math.asin(-d.xmat[root][6]))
            print(f"t {0.01 * (k - PUSH_TICK):.2f} s  {phase:5s}  pelvis pitch {pitch:5.1f} deg  true CP "
                  f"{truth.cp.round(3)}  CoP {truth.cop.round(3)}  swing foot {d.xpos[feet[sw]].round(3)}  stance foot {d.xpos[feet[st]].round(3)}")
        if truth.fallen:
            return {"stood": False, "fell_after_s": round((k - PUSH_TICK) * 0.01, 2), "landed": landed,
                    "step_at": triggered_at}
    return {"stood": True, "fell_after_s": None, "landed": landed, "step_at": triggered_at}


def search(config, impulses: list[float], direction_deg: float, trials: int, seed: int,
           strategies: str = "ankle,hip,arm") -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)

    def objective(trial: optuna.Trial) -> float:
        p = {k: (trial.suggest_int(k, *v) if k == "delay" else trial.suggest_float(k, *v)) for k, v in SPACE.items()}
        score = 0.0
        for impulse in impulses:  # 3 for standing, else how long it lasted (out of 2.5 s)
            r = run(config, impulse, p, direction_deg, strategies=strategies)
            score += 3.0 if r["stood"] else r["fell_after_s"] / 2.5
        return score

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    study.optimize(objective, n_trials=trials)
    print(f"best score {study.best_value:.3f} (3 per impulse stood):")
    print(json.dumps({k: round(v, 4) for k, v in study.best_params.items()}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model", default=None, help="model file (the OP3 needs one)")
    ap.add_argument("--set", help="one of the robot's stored parameter sets (default: all of them)")
    ap.add_argument("--params", help="a parameter set as JSON (as --search prints it)")
    ap.add_argument("--impulses", help="comma-separated [N*s] (default: each set's own)")
    ap.add_argument("--direction", type=float, default=0.0, help="push direction [deg]: 0 forward, 180 back")
    ap.add_argument("--trace", action="store_true", help="follow the run every 30 ms")
    ap.add_argument("--search", type=int, default=0, metavar="TRIALS", help="search parameters instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strategies", default="ankle,hip,arm",
                    help="the balance strategies before and beside the step (default ankle,hip,arm)")
    args = ap.parse_args()
    config = resolve_robot(args.robot, model=args.model)
    impulses = [float(x) for x in args.impulses.split(",")] if args.impulses else None
    if args.search:
        search(config, impulses or [2.4, 2.6], args.direction, args.search, args.seed, args.strategies)
        return 0
    stored = SETS.get(config.name, {})
    if args.set is not None and args.set not in stored:
        ap.error(f"--set: {config.name} has {', '.join(sorted(stored)) or 'no stored sets'}")
    sets = {"--params": (json.loads(args.params), (2.0,))} if args.params else (
        {args.set: stored[args.set]} if args.set else stored)
    for name, (p, own) in sets.items():
        for impulse in impulses or own:
            r = run(config, impulse, p, args.direction, trace=args.trace, strategies=args.strategies)
            outcome = "STOOD" if r["stood"] else f"fell {r['fell_after_s']:.2f} s after the push"
            where = "" if r["landed"] is None else (f"; foot down at {r['landed'][0]} at {r['landed'][2]:.2f} s, "
                                                    f"true CP then {r['landed'][1]}")
            print(f"{name}: {impulse:.2f} N*s at {args.direction:.0f} deg: {outcome}{where}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
