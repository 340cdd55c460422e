"""Refine a stepping profile by local search, each push scored under small perturbations.

``tune_stepping.py`` searches the whole space with Optuna; a step that stands a push only on
a knife edge (a 0.1 mrad encoder step or 0.007 N*s more impulse and it falls) scores there as
well as one that holds. This one starts from a profile that works and changes two to four
keys at a time, keeping a change only when it scores higher; every push is run three
times, as ``pushlab push-test --strategies ankle,hip,arm,step`` runs it:

- in the perfect simulation,
- with the encoders quantised to 65,536 ticks per turn (0.1 mrad),
- with the impulse 0.007 N*s larger.

A push recovered scores 1 (pushes above ``--limit``, the ankle+hip+arms limit of ``pushlab
limits``, score 2), one that stood unsettled 0.3, one that fell up to 0.2 by how long it
lasted. ``--realism-impulses`` adds pushes with a typical robot's imperfections (seeds 1
and 2) and the ``--gains`` a real robot would run, 1.5 each.

    python -m research.refine_stepping --backward --start START --iterations 30 \
        --impulses 1.7,1.8,1.95,2.1,2.2,2.25,2.3,2.35 --limit 2.21
    python -m research.refine_stepping --backward --stepping robots/surena_mini/stepping-sim.toml \
        --iterations 30 --realism-impulses 1.4,1.6,1.8 --gains robots/surena_mini/gains-hardware.toml

``--start``: KEY=VALUE,... over the robot's own profile (or a file holding that line);
``--stepping FILE`` starts from a stepping file's (``robots/surena_mini/stepping-sim.toml``).
Prints the best as TOML lines and the outcome of each push; ``--iterations 0`` only scores
the start.
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from app.lab.pushtest import PushTestResult, PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from controller.gains import Gains
from research.tune_stepping import profile
from robots import resolve_robot

SPACE = {  # key: (low, high), widened to take in the start; a step changes a key by a tenth of it (Gaussian)
    "max_backward_m": (0.12, 0.26), "max_forward_m": (0.08, 0.26), "landing_lean_rad": (-0.8, -0.1),
    "lean_rad": (-0.4, 0.1), "landing_mix": (0.0, 1.0), "landing_s": (0.12, 0.5), "landing_kp": (0.0, 6.0),
    "landing_kd": (0.0, 0.5), "swing_time_s": (0.16, 0.32), "step_height_m": (0.015, 0.07),
    "swing_pitch_rad": (0.2, 0.6), "sink_m": (0.0, 0.05), "landing_drop_m": (0.0, 0.04), "lead_s": (0.02, 0.08),
    "lift_fraction": (0.1, 0.5), "travel_start": (0.0, 0.2), "lower_fraction": (0.1, 0.5),
    "lookahead_s": (0.08, 0.22), "trigger_pitch_rad": (0.1, 0.4), "crouch_m": (0.0, 0.03),
}
STEP = frozenset({"ankle", "hip", "arm", "step"})
PERTURBATIONS = ((0.0, None), (0.0, 65536), (0.007, None))  # (extra impulse [N*s], encoder ticks)


@dataclasses.dataclass(frozen=True)
class Job:
    robot: str
    model: str | None
    stepping: str | None
    backward: bool
    direction: float
    impulses: tuple[float, ...]
    limit: float
    realism_impulses: tuple[float, ...]
    gains: dict | None


def _points(r: PushTestResult) -> float:
    if r.recovered:
        return 1.0
    return 0.3 if r.fell_at_s is None else 0.2 * min(1.0, (r.fell_at_s - 0.5) / 2.0)


def score(job: Job, params: dict) -> tuple[float, str]:
    """The score and a line of what each push did (1 recovered, 0 not; R: with realism)."""
    config = profile(resolve_robot(job.robot, model=job.model, stepping=job.stepping), params, job.backward)
    total, marks = 0.0, []
    for j in job.impulses:
        weight = 2.0 if j > job.limit else 1.0
        mark = ""
        for extra, ticks in PERTURBATIONS:
            r = run_push_test(config, PushTestSpec(
                push=PushRequest(impulse=j + extra, duration=0.1, direction_deg=job.direction), strategies=STEP,
                realism=Realism(encoder_ticks=ticks) if ticks else Realism()))
            total += weight * _points(r)
            mark += "1" if r.recovered else "0"
        marks.append(mark)
    if job.realism_impulses:
        gains = Gains.from_dict(config, job.gains) if job.gains else None
        mark = "R"
        for j in job.realism_impulses:
            for seed in (1, 2):
                r = run_push_test(config, PushTestSpec(
                    push=PushRequest(impulse=j, duration=0.1, direction_deg=job.direction), strategies=STEP,
                    gains=gains, realism=Realism.typical(seed=seed)))
                total += 1.5 * _points(r)
                mark += "1" if r.recovered else "0"
        marks.append(mark)
    return total, " ".join(marks)


def _score(args: tuple[Job, dict]) -> tuple[float, str, dict]:
    job, params = args
    return (*score(job, params), params)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model", default=None)
    ap.add_argument("--stepping", default=None, help="a stepping file over the robot's own (as pushlab's --stepping)")
    ap.add_argument("--backward", action="store_true", help="refine [stepping.backward] on pushes back")
    ap.add_argument("--start", default="", help="KEY=VALUE,... over the robot's profile, or a file holding that")
    ap.add_argument("--impulses", default="1.8,1.95,2.1,2.2,2.25,2.3,2.35")
    ap.add_argument("--limit", type=float, default=2.21, help="pushes above this score double")
    ap.add_argument("--realism-impulses", default="")
    ap.add_argument("--gains", help="gains file for the realism pushes (TOML: group -> {kp, kd})")
    ap.add_argument("--iterations", type=int, default=100, help="rounds of four candidates")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    start = Path(args.start).read_text().strip() if args.start and Path(args.start).is_file() else args.start
    given = {k: float(v) for k, v in (kv.split("=") for kv in start.split(",") if kv)}
    unknown = sorted(set(given) - set(SPACE))
    if unknown:
        ap.error(f"--start: not searched here: {', '.join(unknown)} (searched: {', '.join(SPACE)})")
    job = Job(args.robot, args.model, args.stepping, args.backward, 180.0 if args.backward else 0.0,
              tuple(float(x) for x in args.impulses.split(",")), args.limit,
              tuple(float(x) for x in args.realism_impulses.split(",") if x),
              tomllib.loads(Path(args.gains).read_text()) if args.gains else None)
    own = resolve_robot(args.robot, model=args.model, stepping=args.stepping).stepping.toward(back=args.backward)
    keys = [k for k in SPACE if k != ("max_forward_m" if args.backward else "max_backward_m")]
    best = {k: given.get(k, getattr(own, k)) for k in keys}
    # A start outside a range widens it: a local search must not jump there on the first change.
    bounds = {k: (min(SPACE[k][0], best[k]), max(SPACE[k][1], best[k])) for k in keys}
    rng = random.Random(args.seed)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        best_score, best_marks = score(job, best)
        print(f"start: {best_score:.3f}  {best_marks}", flush=True)
        for it in range(args.iterations):
            candidates = []
            for _ in range(4):
                c = dict(best)
                for k in rng.sample(keys, rng.choice((2, 3, 4))):
                    lo, hi = bounds[k]
                    c[k] = min(hi, max(lo, c[k] + rng.gauss(0.0, 0.1 * (hi - lo))))
                candidates.append(c)
            for s, marks, c in pool.map(_score, [(job, c) for c in candidates]):
                if s > best_score:
                    best_score, best_marks, best = s, marks, c
                    print(f"{it}: {best_score:.3f}  {best_marks}", flush=True)
    print(f"best: {best_score:.3f}  {best_marks}")
    print("[stepping.backward]" if args.backward else "[stepping]")
    for k, v in best.items():
        print(f"{k} = {v:.6g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
