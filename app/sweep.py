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

from app.envelope import EnvelopeJob, largest_recovered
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
          log: Callable[[str], None] = print) -> Gains:
    gains = Gains.defaults(config)
    for group in [k for k in config.group_keys if k.startswith(plane + ".")]:
        name = group.split(".")[1]
        best: tuple[float, tuple[float, float]] | None = None
        for kp, kd in grid.get(name, []):
            g = gains.replace({group: {"kp": kp, "kd": kd}})
            score = plane_score(config, g, plane, tolerance, seconds)
            log(f"{group} kp={kp:g} kd={kd:g}: min recovered {score:.3f} N*s")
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
