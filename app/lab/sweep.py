"""A small gain sweep, one joint group at a time (how the default gains were found).

Start from the configuration's defaults; for each group in turn (ankle, hip,
shoulder, elbow of a plane) try a grid of (kp, kd) with the groups before it
fixed at their best, and keep the pair that maximises the smaller of the two
largest recovered impulses in that plane (forward and backward, or left and
right). Ties go to the smaller gains.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from app.lab.envelope import EnvelopeJob, largest_recovered
from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from controller.config import RobotConfig
from controller.gains import Gains

PLANE_DIRECTIONS = {"sagittal": (0.0, 180.0), "lateral": (90.0, 270.0)}


def plane_score(config: RobotConfig, gains: Gains, plane: str, tolerance: float, seconds: float) -> float:
    return min(
        largest_recovered(EnvelopeJob(config, "ankle+hip+arm", d, 0.1, tolerance, gains.to_dict(), seconds))
        for d in PLANE_DIRECTIONS[plane]
    )


def sweep(config: RobotConfig, plane: str, grid: dict[str, list[tuple[float, float]]], *,
          tolerance: float = 0.05, seconds: float = 3.0,
          log: Callable[[str], None] = print, progress: Callable[[int, int], None] | None = None) -> Gains:
    gains = Gains.defaults(config)
    groups = [k for k in config.group_keys if k.startswith(plane + ".")]
    total, done = sum(len(grid.get(k.split(".")[1], [])) for k in groups), 0
    for group in groups:
        name = group.split(".")[1]
        best: tuple[float, tuple[float, float]] | None = None
        for kp, kd in grid.get(name, []):
            g = gains.replace({group: {"kp": kp, "kd": kd}})
            score = plane_score(config, g, plane, tolerance, seconds)
            log(f"{group} kp={kp:g} kd={kd:g}: min recovered {score:.3f} N*s")
            done += 1
            if progress is not None:
                progress(done, total)
            if best is None or score > best[0] + 1e-9:
                best = (score, (kp, kd))
        if best is not None:
            gains = gains.replace({group: {"kp": best[1][0], "kd": best[1][1]}})
            log(f"-> {group} kp={best[1][0]:g} kd={best[1][1]:g} ({best[0]:.3f} N*s)")
    return gains


def default_grid() -> dict[str, list[tuple[float, float]]]:
    return {
        "ankle": list(itertools.product([0.0, 1.0, 3.0], [0.0, 0.1, 0.3])),
        "hip": list(itertools.product([0.0, 2.0, 5.0], [0.0, 0.2, 0.5])),
        "shoulder": list(itertools.product([0.0, 5.0, 15.0], [0.0, 0.5, 1.5])),
        "elbow": list(itertools.product([0.0, 5.0], [0.0, 0.5])),
    }


def random_search(config: RobotConfig, plane: str, pushes: list[tuple[float, float, float]], *, samples: int,
                  seed: int, seconds: float = 3.0, log: Callable[[str], None] = print,
                  progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Seeded random search over one plane's gains, within each group's bounds.

    ``pushes`` are (direction_deg, impulse_Ns, duration_s). A gain set scores the number
    of pushes it recovers; sets are returned best first (ties: the smaller CP error).
    """
    rng = np.random.default_rng(seed)
    groups = [g for g in config.groups if g.plane == plane]
    results: list[dict[str, Any]] = []
    for i in range(samples):
        change = {g.key: {"kp": round(float(rng.uniform(0, g.kp_max / 2)), 3),
                          "kd": round(float(rng.uniform(0, g.kd_max / 2)), 3)} for g in groups}
        gains = Gains.defaults(config).replace(change)
        outcome = [run_push_test(config, PushTestSpec(push=PushRequest(impulse=j, duration=t, direction_deg=d),
                                                      gains=gains, seconds=seconds)) for d, j, t in pushes]
        score = sum(bool(r.recovered) for r in outcome)
        err = max(r.max_cp_error_m or 0.0 for r in outcome)
        results.append({"score": score, "max_cp_error_m": err, "gains": change,
                        "cp_max_outside_m": max(r.cp_max_outside_m or 0.0 for r in outcome)})
        log(f"{i + 1}/{samples}: {score}/{len(pushes)} recovered, {change}")
        if progress is not None:
            progress(i + 1, samples)
    results.sort(key=lambda r: (-r["score"], r["max_cp_error_m"]))
    return results
