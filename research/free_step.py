"""Can any motion save the robot? An open-loop search over leg motions, from the push's onset.

``python -m research.step_capability`` asks whether a *planned swing* can save a push; on the OP3
no planned step back could (README, "Stepping"). This asks more freely: from the tick the
push starts (``--delay`` ticks later), the legs play keyframes every 80 ms (the rows of
``keyframes`` in ``[stepping.backward]``: a pelvis pose and a swing foot pose relative to the
stance foot, turned into leg angles by the model's leg IK, ``controller.stepping``), the
arms at their nominal pose, no balance law and no estimator, and after the last row the
pose is held. CMA-ES (``pip install cmaes``) searches the rows for the longest stand
(2.5 s and up is standing; more the slower the CoM then). The servos get the joint-limit
and rate clamp of the product::

    python -m research.free_step --robot robotis_op3 --model ../shared/robots/robotis_op3/scene.xml \\
        --impulses 2.15 --generations 300 --seed 1

That run stands the 2.15 N*s push back it searched (from generation 235, 2.5 min on two
cores), past the 2.09 N*s ankle+hip+arms limit of ``pushlab limits``; a motion searched at
one impulse is narrow (2.1 and 2.2 fall). The first form of this script, which also moved
the shoulders, found in the same run rows that stand every push back of 1.9-2.2 N*s; those
rows started ``python -m research.search_keyframes``, which fits them to the stepping strategy's
own trigger and estimator (README, "The OP3's keyframed steps"). ``--show FILE`` replays a result
at a set of impulses (``--delay`` ticks after the push's onset).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from backends.base import Command, PushRequest
from backends.mujoco_backend import MuJoCoBackend
from controller.balance import CommandLimiter
from controller.stepping import Stepper
from research.search_keyframes import BOUNDS, ROWS, SCALE
from robots import resolve_robot

KEYFRAME_S = 0.08
_WORKER: dict = {}


def rows_of(x: np.ndarray) -> tuple[tuple[float, ...], ...]:
    rows = np.clip(np.asarray(x).reshape(ROWS, len(SCALE)) * SCALE, -BOUNDS, BOUNDS)
    return tuple(tuple(round(float(v), 5) for v in row) for row in rows)


def _init(robot: str, model: str | None) -> None:
    config = resolve_robot(robot, model=model)
    backend = MuJoCoBackend(config)
    stepper = Stepper(config, backend.rm, (0.0, 0.0))
    d = backend.data
    ik = stepper.ik
    left = 0 if d.xpos[ik.foot_body[0]][1] > d.xpos[ik.foot_body[1]][1] else 1
    _WORKER.update(config=config, backend=backend, stepper=stepper, swing=left)


def stand_time(x: np.ndarray, impulse: float, direction: float, delay: int) -> float:
    """How long [s] the robot stood after the push (2.5 s and up: it stood; more the slower its CoM)."""
    w = _WORKER
    config, backend, stepper = w["config"], w["backend"], w["stepper"]
    profile = dataclasses.replace(config.stepping, keyframes=rows_of(x), backward=None)
    knots = stepper.keyframe_knots(profile, w["swing"])
    q_nom = backend.rm.q_nominal.copy()
    targets = []
    for k in range(ROWS):
        q = q_nom.copy()
        for f, idx in enumerate(stepper.ik.joint_index):
            q[idx] = knots[k][f]
        targets.append(q)
    targets = np.array([q_nom, *targets])
    obs = backend.reset()
    limiter = CommandLimiter(backend.rm.q_min, backend.rm.q_max, config.rate_limit_rad_s * config.control_period_s)
    limiter.reset(obs.q)
    for _ in range(30):
        obs = backend.step(Command(limiter(q_nom)))
    backend.push(PushRequest(impulse=impulse, duration=0.1, direction_deg=direction))
    dt = config.control_period_s
    for k in range(round(2.5 / dt)):
        u = max(0.0, (k + 1 - delay) * dt) / KEYFRAME_S
        i = min(int(u), ROWS)
        q = targets[i] if i >= ROWS else targets[i] + (u - i) * (targets[i + 1] - targets[i])
        backend.step(Command(limiter(q)))
        truth = backend.ground_truth()
        if truth.fallen:
            return (k + 1) * dt
    return 2.5 + 0.5 / (1.0 + 10.0 * float(np.linalg.norm(truth.com_vel)))


def score(x: np.ndarray, impulses: list[float], direction: float, delay: int) -> float:
    return sum(min(stand_time(x, j, direction, delay), 3.0) for j in impulses)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="robotis_op3")
    ap.add_argument("--model", default=None, help="model file (the OP3 needs one)")
    ap.add_argument("--impulses", default="2.15")
    ap.add_argument("--direction", type=float, default=180.0, help="push direction [deg] (180: back)")
    ap.add_argument("--delay", type=int, default=0, help="ticks from the push's onset to the first row")
    ap.add_argument("--generations", type=int, default=300)
    ap.add_argument("--sigma", type=float, default=0.8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="free-step-best.json")
    ap.add_argument("--show", metavar="FILE", help="replay a --out file at --impulses instead of searching")
    args = ap.parse_args()
    impulses = [float(v) for v in args.impulses.split(",")]
    if args.show:
        _init(args.robot, args.model)
        rows = np.asarray(json.loads(Path(args.show).read_text())["keyframes"]) / SCALE
        for j in impulses:
            t = stand_time(rows.ravel(), j, args.direction, args.delay)
            print(f"{j:.2f} N*s: {'STOOD' if t >= 2.5 else f'fell {t:.2f} s after the push'}")
        return 0
    import cmaes

    n = ROWS * len(SCALE)
    opt = cmaes.CMA(mean=np.zeros(n), sigma=args.sigma, seed=args.seed, population_size=24,
                    bounds=np.tile([-3.0, 3.0], (n, 1)))
    best = -1.0
    t0 = time.time()
    with ProcessPoolExecutor(args.workers, initializer=_init, initargs=(args.robot, args.model)) as pool:
        for g in range(args.generations):
            xs = [opt.ask() for _ in range(opt.population_size)]
            n = len(xs)
            scores = list(pool.map(score, xs, [impulses] * n, [args.direction] * n, [args.delay] * n))
            opt.tell([(x, -s) for x, s in zip(xs, scores, strict=True)])
            i = int(np.argmax(scores))
            if scores[i] > best:
                best = scores[i]
                Path(args.out).write_text(json.dumps({"score": best, "impulses": impulses,
                                                      "keyframes": rows_of(xs[i])}, indent=1))
            print(f"generation {g}: best {scores[i]:.3f}, overall {best:.3f} (3 per impulse stood; "
                  f"{time.time() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
