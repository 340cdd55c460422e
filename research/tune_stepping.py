"""Search a robot's ``[stepping]`` profile on the product's own push test.

Every trial is the stepping strategy as ``pushlab push-test --strategies ankle,hip,arm,step``
runs it (the estimator, encoders and IMU; the strategy's own trigger): a set of 0.1 s pushes
in one direction, scored 3 per push recovered, 1 for one that stood but did not settle, and
the time it lasted (out of 4 s) for one that fell; each push once in the perfect simulation
and once with a typical robot's imperfections (``--no-realism``: only the first). Pushes the controller recovers without a
step count double: a step must not lose what ankle, hip and arms already save.

    python -m research.tune_stepping --trials 400 --workers 2 --impulses 1.6,1.9,2.1,2.3,2.5
    python -m research.tune_stepping --backward --trials 600 --workers 2 --impulses 1.6,1.8,2.0,2.2,2.4

(``--backward``: the ``[stepping.backward]`` profile, on pushes back, the forward one fixed.)

Prints the best profile as ``[stepping]`` TOML lines (paste them into the robot's
``robot.toml``) and its outcome per push. The study lives in ``--storage`` (SQLite by
default), so a second run with the same ``--study`` goes on where the first stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from robots import resolve_robot

SPACE = {  # [stepping] key: (low, high)
    "swing_time_s": (0.18, 0.34), "step_height_m": (0.015, 0.06), "lift_fraction": (0.1, 0.6),
    "lower_fraction": (0.1, 0.6), "travel_start": (0.0, 0.4), "lead_s": (0.0, 0.05),
    "lean_rad": (-0.2, 0.2), "crouch_m": (0.0, 0.06), "max_forward_m": (0.08, 0.26),
    "min_outward_m": (0.0, 0.04), "landing_s": (0.15, 0.5), "landing_mix": (0.0, 1.0),
    "landing_drop_m": (0.0, 0.03), "lookahead_s": (0.0, 0.25),
    "landing_kp": (0.0, 5.0), "landing_kd": (0.0, 0.5), "yaw_hold": (0.0, 1.0), "sink_m": (0.0, 0.12),
}
STEP = frozenset({"ankle", "hip", "arm", "step"})
# Each push runs in a perfect simulation and, with --realism (the default), once more with a
# typical robot's imperfections (encoder steps, IMU noise and bias, a tick of latency, servo
# deadband): a profile that only works on a knife edge of one of them scores half.
VARIANTS = (Realism(), Realism.typical(seed=1))


# --backward: the [stepping.backward] profile, searched on pushes back with the forward one as it is.
BACK_SPACE = {**{k: v for k, v in SPACE.items() if k != "max_forward_m"},
              "max_backward_m": (0.05, 0.25), "swing_pitch_rad": (0.0, 0.6), "landing_lean_rad": (-0.7, 0.1),
              "trigger_pitch_rad": (0.0, 0.3)}


def space(args: argparse.Namespace) -> dict:
    """The searched keys and their ranges (with backward pushes, the backward reach too)."""
    if args.backward:
        return BACK_SPACE
    return {**SPACE, "max_backward_m": (0.05, 0.2)} if args.back_impulses else SPACE


def outcome(config, impulse: float, direction: float, realism: Realism | None = None) -> tuple[float, str]:
    r = run_push_test(config, PushTestSpec(push=PushRequest(impulse=impulse, duration=0.1, direction_deg=direction),
                                           strategies=STEP, realism=realism or Realism()))
    if r.recovered:
        return 3.0, f"recovered ({r.steps} step{'s' if r.steps != 1 else ''})"
    if r.fell_at_s is None:
        return 1.0, "stood, not settled"
    return r.fell_at_s / 4.0, f"fell at {r.fell_at_s:.2f} s"


def recovers_without_a_step(config, impulse: float, direction: float) -> bool:
    """Whether the paper's controller (ankle, hip, arms) recovers this 0.1 s push: a push a step
    must not lose, which the scores count double."""
    return bool(run_push_test(config, PushTestSpec(push=PushRequest(impulse=impulse, duration=0.1,
                                                                    direction_deg=direction))).recovered)


def profile(base, params: dict, backward: bool = False):  # the configuration with these values
    """``base`` with these ``[stepping]`` values, or (``backward``) these ``[stepping.backward]`` ones."""
    sc = base.stepping
    if not backward:
        return dataclasses.replace(base, stepping=dataclasses.replace(sc, **params))
    params = {k: v for k, v in params.items() if k != "max_steps"}
    back = dataclasses.replace(sc.toward(back=True), backward=None, **params)
    return dataclasses.replace(base, stepping=dataclasses.replace(sc, backward=back))


def _worker(args: argparse.Namespace, trials: int, seed: int) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    base = resolve_robot(args.robot, model=args.model)
    plain = {(d, j): recovers_without_a_step(base, j, d) for d, j in args.pushes}
    study = optuna.load_study(study_name=args.study, storage=args.storage,
                              sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=40))

    def objective(trial: optuna.Trial) -> float:
        params = {k: trial.suggest_float(k, *v) for k, v in space(args).items()}
        if not args.backward:
            params["max_steps"] = trial.suggest_int("max_steps", 1, args.max_steps)
        config = profile(base, params, args.backward)
        return sum(outcome(config, j, d, realism)[0] * (2.0 if plain[(d, j)] else 1.0)
                   for d, j in args.pushes for realism in VARIANTS[:2 if args.realism else 1])

    study.optimize(objective, n_trials=trials)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model", default=None)
    ap.add_argument("--impulses", default="1.6,1.9,2.1,2.3,2.5", type=lambda s: [float(x) for x in s.split(",")])
    ap.add_argument("--direction", type=float, default=0.0)
    ap.add_argument("--back-impulses", default="", type=lambda s: [float(x) for x in s.split(",") if x],
                    help="also these pushes backward (180 deg), and search max_backward_m")
    ap.add_argument("--backward", action="store_true",
                    help="search the [stepping.backward] profile on --impulses pushed back (180 deg); "
                         "the forward profile stays the robot's")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-realism", dest="realism", action="store_false",
                    help="score each push in the perfect simulation only")
    ap.add_argument("--max-steps", type=int, default=2, help="largest max_steps tried")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--storage", default="sqlite:///tune_stepping.db")
    ap.add_argument("--study", default=None, help="study name (default: robot and direction)")
    ap.add_argument("--also", default="", type=lambda s: dict((k, float(v)) for k, v in (kv.split("=") for kv in s.split(",") if kv)),
                    help="a second profile to try first, as KEY=VALUE,... over the robot's own")
    args = ap.parse_args()
    if args.backward and args.back_impulses:
        ap.error("--backward takes the pushes back from --impulses; leave out --back-impulses")
    if args.backward:
        args.direction = 180.0
    args.study = args.study or f"{args.robot}-{args.direction:g}" + ("-back" if args.back_impulses else "")
    args.pushes = [(args.direction, j) for j in args.impulses] + [(180.0, j) for j in args.back_impulses]
    import optuna

    study = optuna.create_study(study_name=args.study, storage=args.storage, direction="maximize",
                                load_if_exists=True)
    if not study.trials:  # the robot's own profile first: the search starts from what ships
        sc = resolve_robot(args.robot, model=args.model).stepping.toward(back=args.backward)
        own = {k: min(max(getattr(sc, k), lo), hi) for k, (lo, hi) in space(args).items()}
        if not args.backward:
            own["max_steps"] = min(sc.max_steps, args.max_steps)
        study.enqueue_trial(own)
        if args.also:
            unknown = sorted(set(args.also) - set(own))
            if unknown:
                ap.error(f"--also: not searched here: {', '.join(unknown)} (searched: {', '.join(own)})")
            study.enqueue_trial({**own, **args.also, **({"max_steps": int(args.also["max_steps"])}
                                                         if "max_steps" in args.also else {})})
    share = [args.trials // args.workers + (1 if i < args.trials % args.workers else 0) for i in range(args.workers)]
    procs = [mp.Process(target=_worker, args=(args, n, args.seed + i)) for i, n in enumerate(share)]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
    study = optuna.load_study(study_name=args.study, storage=args.storage)
    best = study.best_trial
    print(f"best of {len(study.trials)} trials: score {best.value:.2f} (trial {best.number})")
    print("[stepping.backward]" if args.backward else "[stepping]")
    for k, v in best.params.items():
        print(f"{k} = {v:.6g}")
    config = profile(resolve_robot(args.robot, model=args.model), best.params, args.backward)
    for d, j in args.pushes:
        print(f"  {j:.2f} N*s at {d:g} deg: " + "; with realism: ".join(outcome(config, j, d, r)[1] for r in VARIANTS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
