"""The recovery envelope: the largest recovered impulse per direction and strategy set.

For each strategy set (controller off, ankle, ankle+hip, ankle+hip+arms) and
each direction, the impulse of a push of fixed duration is bracketed by
doubling steps and then bisected to a tolerance (0.02 N*s by default). The
runs are independent push tests, spread over worker processes.

A bisection assumes that every push below the one it finds is recovered too. With a step
that is not so (a push back may fall where a harder one is saved): ``scan`` runs every
impulse of a grid as well, and each row then lists the ranges it recovered.

Every row carries the two limits of its push shape that the model allows (``pushlab limits``):
without a step (ankle, hip and arms) and with one (the model's own steps,
:func:`controller.stepping.reach.step_capability`), so a measured value reads against both.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from app.lab.delay_margin import STILL_M
from app.lab.pushtest import TRACE, PushTestSpec, run_push_test, run_push_test_traced
from backends.base import PushRequest
from backends.mujoco_backend import Realism
from backends.plant import Plant
from controller.config import RobotConfig
from controller.errors import ConfigError, RequestError
from controller.gains import Gains
from controller.limits import capture_limits
from controller.model import RobotModel
from controller.stepping.reach import step_capability

SECONDS = 3.0
"""Each push test's run by default [s], the push at 0.5 s (``--seconds``; a stepped robot may
fall later)."""

STRATEGY_SETS: dict[str, tuple[bool, frozenset[str]]] = {
    "off": (False, frozenset()),
    "ankle": (True, frozenset({"ankle"})),
    "ankle+hip": (True, frozenset({"ankle", "hip"})),
    "ankle+hip+arm": (True, frozenset({"ankle", "hip", "arm"})),
    "priority": (True, frozenset({"ankle", "hip", "arm"})),  # with strategy priority on
    "ankle+hip+arm+step": (True, frozenset({"ankle", "hip", "arm", "step"})),  # stepping (experimental)
}


@dataclass(frozen=True)
class EnvelopeJob:
    config: RobotConfig
    strategy_set: str
    direction_deg: float
    duration_s: float
    tolerance_Ns: float
    gains: dict | None
    seconds: float
    plant: Plant | None = None
    realism_seed: int | None = None


def outcome(config: RobotConfig, strategy_set: str, direction_deg: float, impulse: float,
            duration_s: float, gains: Gains | None, seconds: float = SECONDS, plant: Plant | None = None,
            realism_seed: int | None = None) -> str:
    """"recovered", "stood" (did not fall, did not settle) or "fell". With ``realism_seed``, the
    robot has a real one's imperfections (:func:`realism_of`)."""
    on, strategies = STRATEGY_SETS[strategy_set]
    spec = PushTestSpec(push=PushRequest(impulse=impulse, duration=duration_s, direction_deg=direction_deg),
                        controller=on, strategies=strategies, gains=gains, seconds=seconds,
                        priority=strategy_set == "priority", plant=plant, realism=realism_of(realism_seed))
    return run_push_test(config, spec).outcome


def realism_of(seed: int | None) -> Realism:
    """The perfect simulation (None), or a typical real robot's imperfections drawn with ``seed``
    (what ``push-test --realism --seed S`` runs)."""
    return Realism() if seed is None else Realism.typical(seed)


def recovers(config: RobotConfig, strategy_set: str, direction_deg: float, impulse: float,
             duration_s: float, gains: Gains | None, seconds: float = SECONDS, plant: Plant | None = None,
             realism_seed: int | None = None) -> bool:
    return outcome(config, strategy_set, direction_deg, impulse, duration_s, gains, seconds, plant,
                   realism_seed) == "recovered"


def unpushed_rocking(config: RobotConfig, gains: Gains | None, seconds: float, realism_seed: int) -> float:
    """The true CP's standard deviation [m] over the second half of an unpushed push test with
    this realism (the larger axis): with a servo's latency some gains rock, and then an
    envelope's pushes may stand but not settle."""
    spec = PushTestSpec(push=PushRequest(impulse=0.0, duration=0.1), gains=gains, seconds=seconds,
                        realism=Realism.typical(realism_seed))
    _result, _cols, rows = run_push_test_traced(config, spec)
    cp = rows[len(rows) // 2:, TRACE["cp_true"]]
    return float(max(cp[:, 0].std(), cp[:, 1].std()))


def largest_recovered(job: EnvelopeJob) -> float:
    """Bracket then bisect the largest recovered impulse [N*s] (0 if even a tiny push fails)."""
    gains = Gains.from_dict(job.config, job.gains) if job.gains else None

    def ok(j: float) -> bool:
        return recovers(job.config, job.strategy_set, job.direction_deg, j, job.duration_s, gains, job.seconds,
                        job.plant, job.realism_seed)

    lo, hi = 0.0, 0.5
    while ok(hi):
        lo, hi = hi, hi * 1.5
        if hi > 50:
            return lo
    while hi - lo > job.tolerance_Ns:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return round(lo, 4)


def _run(job: EnvelopeJob) -> tuple[str, float, float]:
    return job.strategy_set, job.direction_deg, largest_recovered(job)


@dataclass(frozen=True)
class ScanJob:
    job: EnvelopeJob
    impulse: float


def _scan_one(scan: ScanJob) -> str:
    job = scan.job
    gains = Gains.from_dict(job.config, job.gains) if job.gains else None
    return outcome(job.config, job.strategy_set, job.direction_deg, scan.impulse, job.duration_s, gains, job.seconds,
                   job.plant, job.realism_seed)


def scan_grid(lo: float, hi: float, step: float) -> tuple[float, ...]:
    """lo, lo + step, ... up to hi [N*s], rounded to 4 decimals."""
    if not (0.0 <= lo < hi and step > 0.0):
        raise RequestError("a scan needs 0 <= LO < HI and STEP > 0")
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    if n > 2000:
        raise RequestError(f"a scan of {n} impulses is too many (at most 2000)")
    return tuple(round(lo + i * step, 4) for i in range(n))


def recovered_ranges(impulses: tuple[float, ...], outcomes: list[str]) -> list[list[float]]:
    """The runs of consecutive recovered impulses, as [first, last]."""
    ranges: list[list[float]] = []
    run = False
    for j, o in zip(impulses, outcomes, strict=True):
        if o == "recovered":
            if run:
                ranges[-1][1] = j
            else:
                ranges.append([j, j])
            run = True
        else:
            run = False
    return ranges


def compute_envelope(config: RobotConfig, *, directions: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
                     duration_s: float = 0.1, tolerance_Ns: float = 0.02, workers: int = 1,
                     strategy_sets: tuple[str, ...] = tuple(STRATEGY_SETS), gains: Gains | None = None,
                     seconds: float = SECONDS, progress: Callable[[int, int], None] | None = None,
                     scan: tuple[float, ...] = (), plant: Plant | None = None,
                     realism_seed: int | None = None) -> dict:
    """The envelope as a dict: per strategy set and direction, the largest recovered impulse,
    beside the capture limits and the ratio measured / limit; with ``scan`` (impulses [N*s],
    :func:`scan_grid`), each row also holds every one's outcome and the recovered ranges; with
    ``plant``, every push runs on the identified robot (the limits stay the model's); with
    ``realism_seed``, on a robot with a real one's imperfections (that seed's draw)."""
    jobs = [EnvelopeJob(config, s, d, duration_s, tolerance_Ns, gains.to_dict() if gains else None, seconds, plant,
                        realism_seed)
            for s in strategy_sets for d in directions]
    scans = [ScanJob(job, j) for job in jobs for j in scan]
    total = len(jobs) + len(scans)
    results: dict[tuple[str, float], float] = {}
    scanned: dict[tuple[str, float], list[str]] = {(job.strategy_set, job.direction_deg): [] for job in jobs}
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else contextlib.nullcontext() as pool:
        run = map if pool is None else pool.map
        for i, (s, d, v) in enumerate(run(_run, jobs), 1):
            results[(s, d)] = v
            if progress:
                progress(i, total)
        for i, (sj, o) in enumerate(zip(scans, run(_scan_one, scans), strict=True), len(jobs) + 1):
            scanned[(sj.job.strategy_set, sj.job.direction_deg)].append(o)
            if progress:
                progress(i, total)
    rocking = None if realism_seed is None else unpushed_rocking(config, gains, seconds, realism_seed)
    rm = RobotModel(config)
    try:
        step = step_capability(config, rm)
    except ConfigError:  # no two six-joint legs: no one-step limit
        step = None
    limits = capture_limits(config, rm, directions_deg=directions, duration_s=duration_s, step=step)
    limit_of = {"off": "ankle_Ns", "ankle": "ankle_Ns", "ankle+hip": "ankle_hip_Ns",
                "ankle+hip+arm": "ankle_hip_arm_Ns", "priority": "ankle_hip_arm_Ns",
                "ankle+hip+arm+step": "one_step_Ns"}
    by_dir = {lim.direction_deg: lim for lim in limits.directions}
    rows = []
    for s in strategy_sets:
        for d in directions:
            lim = getattr(by_dir[d], limit_of[s])
            one_step, stiff = by_dir[d].one_step_Ns, by_dir[d].stiff_body_Ns
            row = {"strategies": s, "direction_deg": d, "recovered_Ns": results[(s, d)],
                   "limit_Ns": None if lim is None else round(lim, 4),
                   "ratio": round(results[(s, d)] / lim, 3) if lim else None,
                   "no_step_limit_Ns": round(by_dir[d].ankle_hip_arm_Ns, 4),
                   "stiff_body_limit_Ns": round(stiff, 4),
                   "one_step_limit_Ns": None if one_step is None else round(one_step, 4)}
            if scan:
                outcomes = scanned[(s, d)]
                row["scan"] = {"impulses_Ns": list(scan), "outcomes": outcomes,
                               "recovered_ranges_Ns": recovered_ranges(scan, outcomes),
                               "recovered": sum(o == "recovered" for o in outcomes)}
            rows.append(row)
    return {"robot": config.name, "duration_s": duration_s, "tolerance_Ns": tolerance_Ns, "seconds": seconds,
            "plant": plant.source if plant is not None else None, "realism_seed": realism_seed,
            "unpushed_cp_std_m": None if rocking is None else round(rocking, 5),
            "gains": (gains or Gains.defaults(config)).to_dict(), "rows": rows, "limits": limits.to_dict()}


def format_envelope(env: dict) -> str:
    dirs = sorted({r["direction_deg"] for r in env["rows"]})
    sets = list(dict.fromkeys(r["strategies"] for r in env["rows"]))
    cell = {(r["strategies"], r["direction_deg"]): r for r in env["rows"]}
    head = f"{'strategies':<15}" + "".join(f"{f'{d:g} deg':>22}" for d in dirs)
    plant = f" on the plant {env['plant']}" if env.get("plant") else ""
    if env.get("realism_seed") is not None:
        plant += f" with realism (seed {env['realism_seed']})"
    run = f"; each run {env['seconds']:g} s" if env.get("seconds", SECONDS) != SECONDS else ""
    lines = [f"robot {env['robot']}{plant}: largest recovered impulse [N*s] of {env['duration_s']:g} s pushes "
             f"(limit, ratio{run})", head, "-" * len(head)]
    for s in sets:
        row = f"{s:<15}"
        for d in dirs:
            r = cell[(s, d)]
            of = "-" if r["limit_Ns"] is None else f"{r['limit_Ns']:.2f}, {r['ratio']:.2f}"
            row += f"{r['recovered_Ns']:>8.2f} ({of})".rjust(22)
        lines.append(row)
    first = {d: cell[(sets[0], d)] for d in dirs}
    lines.append(f"{'no-step limit':<15}" + "".join(f"{first[d]['no_step_limit_Ns']:>8.2f}".rjust(22) for d in dirs))
    lines.append(f"{'a stiff body':<15}" + "".join(f"{first[d]['stiff_body_limit_Ns']:>8.2f}".rjust(22) for d in dirs))
    lines.append(f"{'one-step limit':<15}" + "".join(
        ("-" if first[d]["one_step_limit_Ns"] is None else f"{first[d]['one_step_limit_Ns']:.2f}").rjust(8).rjust(22)
        for d in dirs))
    rocking = env.get("unpushed_cp_std_m")
    if rocking is not None and rocking > STILL_M:  # the delay-margin check's limit cycle
        lines.append(f"unpushed, with this realism, the CP rocks ({1000 * rocking:.1f} mm std): a push may stand and "
                     "not settle, and a bisection then stops short (--scan shows it; gains tuned with the "
                     "latency hold still: pushlab tune, realism on)")
    scanned = [r for r in env["rows"] if "scan" in r]
    if scanned:
        grid = scanned[0]["scan"]["impulses_Ns"]
        lines.append(f"scan of {len(grid)} impulses, {grid[0]:g}-{grid[-1]:g} N*s: recovered")
        for r in scanned:
            ranges = ", ".join(f"{a:g}" if a == b else f"{a:g}-{b:g}" for a, b in r["scan"]["recovered_ranges_Ns"])
            lines.append(f"  {r['strategies']} at {r['direction_deg']:g} deg: {ranges or 'none'} "
                         f"({r['scan']['recovered']} of {len(grid)})")
    return "\n".join(lines)

