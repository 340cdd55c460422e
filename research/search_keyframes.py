"""Search a keyframed step (``keyframes`` in ``[stepping.backward]``) on the product's own push test.

A planned swing (``controller/stepping.py``) lifts the foot by bending the knee; on the OP3's
straight knees a foot comes off the floor too slowly for that (README, "Stepping"). A
keyframed step is a free motion instead: every ``keyframe_s`` a pelvis pose and a swing foot
pose relative to the stance foot (:data:`controller.config.KEYFRAME_COLUMNS`), turned into
leg angles by the leg IK. This searches the rows with CMA-ES (the ``cmaes`` package:
``pip install cmaes``) together with the keys that say when and how far it steps (``lookahead_s``, ``trigger_margin_m``,
``keyframe_min_scale``, ``keyframe_horizon_s``) and ``swing_time_s`` and ``landing_s``.

Every candidate is the stepping strategy as ``pushlab push-test --strategies
ankle,hip,arm,step`` runs it (the estimator, encoders and IMU, the strategy's own trigger), on
0.1 s pushes in one direction, scored as ``python -m research.tune_stepping`` scores them (3 per push
recovered, 1 for one that stood but did not settle, the time it lasted out of 4 s for one that
fell; pushes the controller recovers without a step count double)::

    python -m research.search_keyframes --robot robotis_op3 --model ../shared/robots/robotis_op3/scene.xml \\
        --impulses 1.2,1.5,1.8,2.1,2.2 --generations 40 --workers 2 --start robots/robotis_op3/robot.toml

A push forward (``--direction`` 0) searches the ``[stepping]`` profile instead. ``--start``
takes the search's mean from a file with a ``[stepping.backward]`` (or ``[stepping]``) table
that has keyframes (7 rows), or from the JSON ``--out`` or ``python -m research.free_step`` writes. Prints the best as
``[stepping.backward]`` TOML lines, and writes it to ``--out`` after each generation.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from controller.config import KEYFRAME_BOUNDS, KEYFRAME_COLUMNS
from research.tune_stepping import outcome, profile, recovers_without_a_step
from robots import resolve_robot

ROWS = 7
SCALE = np.array([0.03, 0.02, 0.15, 0.15, 0.05, 0.02, 0.2])  # per column: one unit of the search
# The other searched keys: (centre, one unit, low, high).
EXTRA = {"lookahead_s": (0.3, 0.05, 0.0, 0.5), "swing_time_s": (0.24, 0.04, 0.08, 0.56),
         "landing_s": (0.35, 0.1, 0.05, 2.0), "trigger_margin_m": (0.04, 0.02, 0.0, 0.3),
         "keyframe_horizon_s": (0.3, 0.1, 0.0, 1.0), "keyframe_soft_m": (0.09, 0.02, 0.0, 0.5),
         "keyframe_hard_m": (0.13, 0.02, 0.0, 0.5)}
FIXED = {"keyframe_s": 0.08, "max_backward_m": 0.2, "trigger_pitch_rad": 0.0}  # a step back
FIXED_FORWARD = {"keyframe_s": 0.08, "max_forward_m": 0.2, "trigger_pitch_rad": 0.0}
_CONFIG: dict = {}


BOUNDS = np.array(KEYFRAME_BOUNDS)
N_ROWS = ROWS * len(SCALE)


def decode(x: np.ndarray, soft: bool, back: bool = True) -> dict:
    """The ``[stepping.backward]`` (``back``) or ``[stepping]`` values of a search point: the
    rows, with ``soft`` the soft rows after them, then the other keys."""
    out: dict = dict(FIXED if back else FIXED_FORWARD)
    for i, key in enumerate(("keyframes", "keyframes_soft") if soft else ("keyframes",)):
        rows = np.clip(np.asarray(x[i * N_ROWS:(i + 1) * N_ROWS]).reshape(ROWS, len(SCALE)) * SCALE, -BOUNDS, BOUNDS)
        out[key] = tuple(tuple(round(float(v), 5) for v in row) for row in rows)
    start = (2 if soft else 1) * N_ROWS
    for i, (key, (centre, unit, lo, hi)) in enumerate(EXTRA.items()):
        out[key] = round(float(np.clip(centre + unit * x[start + i], lo, hi)), 5)
    return out


def encode(values: dict, soft: bool) -> np.ndarray:
    """The search point of these ``[stepping.backward]`` values (the inverse of :func:`decode`)."""
    parts = []
    for key in ("keyframes", "keyframes_soft") if soft else ("keyframes",):
        rows = np.asarray(values.get(key, values["keyframes"]), dtype=float)
        if rows.shape != (ROWS, len(SCALE)):
            raise SystemExit(f"--start: {ROWS} {key} rows of {len(SCALE)} columns needed, got {rows.shape}")
        parts.append((rows / SCALE).ravel())
    parts.append([(float(values.get(k, c)) - c) / u for k, (c, u, _, _) in EXTRA.items()])
    return np.concatenate(parts)


def _init(robot: str, model: str | None) -> None:
    _CONFIG["base"] = resolve_robot(robot, model=model)


def _back(direction: float) -> bool:
    return math.cos(math.radians(direction)) < 0.0


def score(x: np.ndarray, impulses: list[float], direction: float, baseline: dict,
          soft: bool) -> tuple[float, list[str]]:
    back = _back(direction)
    config = profile(_CONFIG["base"], decode(x, soft, back), backward=back)
    total, notes = 0.0, []
    for j in impulses:
        s, note = outcome(config, j, direction)
        total += s * (2.0 if baseline[j] else 1.0)
        notes.append(f"{j:g}: {note}")
    return total, notes


def _baseline(impulse: float, direction: float) -> bool:
    return recovers_without_a_step(_CONFIG["base"], impulse, direction)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="robotis_op3")
    ap.add_argument("--model", default=None, help="model file (the OP3 needs one)")
    ap.add_argument("--impulses", default="1.2,1.5,1.8,2.1,2.2")
    ap.add_argument("--direction", type=float, default=180.0, help="push direction [deg] (180: back)")
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--sigma", type=float, default=0.5, help="the search's initial step, in units")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--start", help="a TOML file with [stepping.backward] keyframes, or a JSON --out")
    ap.add_argument("--soft", action="store_true", help="search keyframes_soft too (else the nominal pose)")
    ap.add_argument("--start-soft", help="take keyframes_soft from this file's keyframes (as --start)")
    ap.add_argument("--out", default="keyframes-best.json")
    args = ap.parse_args()
    import cmaes

    impulses = [float(v) for v in args.impulses.split(",")]
    back = _back(args.direction)
    n = (2 if args.soft else 1) * N_ROWS + len(EXTRA)
    mean = np.zeros(n)
    if args.start:
        values = _read(args.start, back)
        if args.start_soft:
            values["keyframes_soft"] = _read(args.start_soft, back)["keyframes"]
        mean = encode(values, args.soft)
    opt = cmaes.CMA(mean=mean, sigma=args.sigma, seed=args.seed, population_size=args.population)
    best: tuple[float, np.ndarray | None, list[str]] = (-1.0, None, [])
    t0 = time.time()
    with ProcessPoolExecutor(args.workers, initializer=_init, initargs=(args.robot, args.model)) as pool:
        baseline = dict(zip(impulses, pool.map(_baseline, impulses, [args.direction] * len(impulses)), strict=True))
        print("without a step: " + ", ".join(f"{j:g} {'recovered' if b else 'falls'}" for j, b in baseline.items()))
        for g in range(args.generations):
            xs = [opt.ask() for _ in range(opt.population_size)]
            results = list(pool.map(score, xs, [impulses] * len(xs), [args.direction] * len(xs),
                                    [baseline] * len(xs), [args.soft] * len(xs)))
            opt.tell([(x, -r[0]) for x, r in zip(xs, results, strict=True)])
            i = int(np.argmax([r[0] for r in results]))
            if results[i][0] > best[0]:
                best = (results[i][0], xs[i], results[i][1])
                Path(args.out).write_text(json.dumps({"score": best[0], "outcomes": best[2],
                                                      "values": decode(best[1], args.soft, back)}, indent=1))
            print(f"generation {g}: best {results[i][0]:.2f}, overall {best[0]:.2f} ({time.time() - t0:.0f} s)",
                  flush=True)
    values = decode(best[1], args.soft, back)
    print(f"best score {best[0]:.2f}: " + "; ".join(best[2]))
    print("[stepping.backward]" if back else "[stepping]")
    for k, v in values.items():
        if not k.startswith("keyframes"):
            print(f"{k} = {v}")
    for key in ("keyframes", "keyframes_soft"):
        if key in values:
            print(f"{key} = [  # {', '.join(KEYFRAME_COLUMNS)}")
            for row in values[key]:
                print("  [" + ", ".join(f"{v:g}" for v in row) + "],")
            print("]")
    return 0


def _read(path: str, back: bool = True) -> dict:
    """The ``[stepping.backward]`` (``back``) or ``[stepping]`` values of a TOML file, or those of
    a JSON file ``--out`` or ``python -m research.free_step`` wrote."""
    text = Path(path).read_text()
    if path.endswith(".json"):
        data = json.loads(text)
        return data.get("values", data)
    table = tomllib.loads(text)["stepping"]
    return table["backward"] if back else table


if __name__ == "__main__":
    raise SystemExit(main())
