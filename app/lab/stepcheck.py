"""Does the step ever lose a push that ankle, hip and arms stand? (``pushlab step-check``)

A step chosen for the push it was searched on can lose others: a user's push, a ball, a bump,
is never that push. This draws push shapes at random (durations 0.05-0.3 s, directions all
around, at the torso) and the paper's swinging ball from a random direction, pushes each at
impulses that are shares of that shape's no-step limit (:func:`controller.limits.capture_limits`
in its direction, for its duration; the ball's mass is chosen so that its momentum as it hits
is that share), once with ankle, hip and arms and once with the step as well, and counts the
pushes the step turns from recovered into a fall ("lost") and those it saves from a fall
("saved"). A push that stands without settling is neither.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from app.lab.envelope import realism_of, scan_grid
from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import BallPush, PushRequest
from controller.config import RobotConfig
from controller.limits import GRAVITY, capture_limits
from controller.model import RobotModel

PAPER, WITH_STEP = frozenset({"ankle", "hip", "arm"}), frozenset({"ankle", "hip", "arm", "step"})
DURATIONS_S = (0.05, 0.3)
"""The range the pushes' durations are drawn from [s]."""
BALL_LENGTH_M, BALL_ANGLE_DEG = 0.8, 40.0
"""The ball's rope and release angle (the paper releases it from one height every time)."""
MARK = {"recovered": "R", "stood": "s", "fell": "."}
DEFAULT_SHARES = scan_grid(0.4, 1.2, 0.1)
"""The impulses pushed, as shares of each shape's no-step limit (``pushlab step-check --shares``)."""
SECONDS = 3.5
"""Each push test's run by default [s], the push at 0.5 s; the ball's is 0.5 s longer."""


@dataclass(frozen=True)
class Shape:
    """A push shape: a push of ``duration_s`` from ``direction_deg`` (0 pushes the robot
    forward), or the ball (``duration_s`` None), with its no-step limit [N*s]."""

    duration_s: float | None
    direction_deg: float
    limit_Ns: float

    def label(self) -> str:
        what = "ball" if self.duration_s is None else f"{self.duration_s:.3f} s"
        return f"{what} from {self.direction_deg:5.1f} deg"


def draw_shapes(config: RobotConfig, n: int, seed: int, rm: RobotModel | None = None) -> list[Shape]:
    """``n`` push shapes drawn with ``seed``, then the ball from a drawn direction."""
    rng = np.random.default_rng(seed)
    rm = rm if rm is not None else RobotModel(config)
    drawn: list[tuple[float | None, float]] = [
        (round(float(rng.uniform(*DURATIONS_S)), 3), round(float(rng.uniform(0.0, 360.0)), 1)) for _ in range(n)]
    drawn.append((None, round(float(rng.uniform(0.0, 360.0)), 1)))
    shapes = []
    for duration, direction in drawn:
        lim = capture_limits(config, rm, directions_deg=(direction,), duration_s=duration or 0.0).directions[0]
        shapes.append(Shape(duration, direction, lim.ankle_hip_arm_Ns))
    return shapes


def ball_mass(impulse_Ns: float) -> float:
    """The ball's mass [kg] whose momentum as it reaches the bottom of its swing is this."""
    speed = math.sqrt(2 * GRAVITY * BALL_LENGTH_M * (1 - math.cos(math.radians(BALL_ANGLE_DEG))))
    return impulse_Ns / speed


def outcome(config: RobotConfig, shape: Shape, share: float, step: bool, realism_seed: int | None = None,
            seconds: float = SECONDS) -> str:
    """"recovered", "stood" (not fallen, not settled) or "fell", in a run of ``seconds`` (the
    push at 0.5 s; the ball's run 0.5 s longer, for its swing)."""
    impulse = share * shape.limit_Ns
    realism = realism_of(realism_seed)
    strategies = WITH_STEP if step else PAPER
    if shape.duration_s is None:
        spec = PushTestSpec(ball=BallPush(mass=ball_mass(impulse), length=BALL_LENGTH_M, angle_deg=BALL_ANGLE_DEG,
                                          direction_deg=shape.direction_deg),
                            strategies=strategies, seconds=seconds + 0.5, realism=realism)
    else:
        spec = PushTestSpec(push=PushRequest(impulse=impulse, duration=shape.duration_s,
                                             direction_deg=shape.direction_deg),
                            strategies=strategies, seconds=seconds, realism=realism)
    return run_push_test(config, spec).outcome


def _job(job: tuple) -> str:
    return outcome(*job)


def step_check(config: RobotConfig, *, shapes: int = 30, seed: int = 1, shares: tuple[float, ...] = (),
               workers: int = 1, realism_seed: int | None = None, seconds: float = SECONDS,
               progress: Callable[[int, int], None] | None = None) -> dict:
    """Every shape at every share, without and with the step, as a dict: per shape the
    outcomes and how many the step lost and saved; in all, ``lost`` and ``saved``."""
    if config.stepping is None:
        raise ValueError(f"{config.name} has no [stepping] table: nothing to check")
    shares = shares or DEFAULT_SHARES
    drawn = draw_shapes(config, shapes, seed)
    jobs = [(config, s, f, step, realism_seed, seconds) for s in drawn for f in shares for step in (False, True)]
    outs: list[str] = []
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else contextlib.nullcontext() as pool:
        run = map if pool is None else pool.map
        for o in run(_job, jobs):
            outs.append(o)
            if progress:
                progress(len(outs), len(jobs))
    rows = []
    for i, s in enumerate(drawn):
        pairs = outs[2 * i * len(shares):2 * (i + 1) * len(shares)]
        without, with_step = pairs[0::2], pairs[1::2]
        rows.append({"duration_s": s.duration_s, "direction_deg": s.direction_deg, "limit_Ns": round(s.limit_Ns, 4),
                     "without_step": without, "with_step": with_step,
                     "lost": sum(w == "recovered" and v == "fell" for w, v in zip(without, with_step, strict=True)),
                     "saved": sum(w == "fell" and v == "recovered" for w, v in zip(without, with_step, strict=True))})
    return {"robot": config.name, "seed": seed, "realism_seed": realism_seed, "seconds": seconds,
            "shares": list(shares), "rows": rows,
            "pushes": len(drawn) * len(shares), "lost": sum(r["lost"] for r in rows),
            "saved": sum(r["saved"] for r in rows)}


def format_step_check(check: dict) -> str:
    shares = check["shares"]
    realism = "" if check["realism_seed"] is None else f", realism seed {check['realism_seed']}"
    if check.get("seconds", SECONDS) != SECONDS:
        realism += f", each run {check['seconds']:g} s"
    lines = [f"robot {check['robot']}: {len(check['rows'])} push shapes (seed {check['seed']}{realism}) at "
             f"{shares[0]:g}-{shares[-1]:g} of each one's no-step limit; R recovered, s stood, . fell",
             f"{'shape':<24}{'limit':>7}  without step / with it"]
    for r in check["rows"]:
        shape = Shape(r["duration_s"], r["direction_deg"], r["limit_Ns"])
        marks = "".join(MARK[o] for o in r["without_step"]), "".join(MARK[o] for o in r["with_step"])
        notes = "".join(f"  {k} {r[k]}" for k in ("lost", "saved") if r[k])
        lines.append(f"{shape.label():<24}{r['limit_Ns']:7.2f}  {marks[0]} / {marks[1]}{notes}")
    lines.append(f"the step lost {check['lost']} pushes that ankle, hip and arms recover, and saved {check['saved']} "
                 f"from a fall (of {check['pushes']})")
    return "\n".join(lines)
