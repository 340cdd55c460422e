"""Recovery metrics, shared by the headless push test and the live trials.

All functions take arrays sampled once per control tick, so the same scoring
runs on a simulation's ground truth or on a real robot's estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.model import signed_distances_to_polygon


@dataclass(frozen=True)
class RecoveryScore:
    """The push-test metrics (CONTROL.md, "Fall and recovery")."""

    recovered: bool
    fell_at_s: float | None
    max_cp_error_m: float
    settle_time_s: float | None
    max_tilt_rad: float
    cop_max_excursion_m: float
    cmp_max_excursion_m: float
    cp_max_outside_m: float
    cop_max_outside_m: float
    cmp_max_outside_m: float
    feet_displacement_m: float

    def to_dict(self) -> dict:
        def clean(v: object) -> object:
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v

        return {k: clean(v) for k, v in self.__dict__.items()}


def feet_tolerance_m(config, strategies) -> float:  # noqa: ANN001 - RobotConfig, a set of names
    """How far a foot may move in a recovery: the configured slip tolerance, or any distance
    when the stepping strategy is on (a step moves a foot on purpose; then recovering means
    standing, settled on the new feet)."""
    return math.inf if "step" in strategies else config.feet_tolerance_m


def _outside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    return signed_distances_to_polygon(points, polygon)


def score_recovery(*, t: np.ndarray, cp: np.ndarray, cp_ref: np.ndarray, tilt: np.ndarray,
                   fallen: np.ndarray, onset_s: float, polygon: np.ndarray,
                   settle_radius_m: float, feet_displacement_m: float, feet_tolerance_m: float,
                   cop: np.ndarray | None = None, cmp: np.ndarray | None = None) -> RecoveryScore:
    """Score one push from per-tick arrays.

    Args:
        t: Times [s], (n,).
        cp: CP [m], (n, 2); cp_ref the reference, (2,) or (n, 2).
        tilt: Trunk tilt [rad], (n,); fallen: fall flags, (n,).
        onset_s: When the push began [s].
        polygon: The standing support polygon [m], (k, 2), CCW.
        settle_radius_m: The CP is settled within this distance of the reference.
        feet_displacement_m: Largest horizontal displacement of a foot [m].
        cop, cmp: Optional (n, 2) [m], for their excursions from the reference and polygon.
    """
    after = t >= onset_s - 1e-9
    err = np.linalg.norm(cp - cp_ref, axis=1)
    fell_idx = np.flatnonzero(fallen & after)
    fell_at = float(t[fell_idx[0]]) if len(fell_idx) else None
    settle: float | None = None
    if fell_at is None:
        outside = np.flatnonzero(after & (err > settle_radius_m))
        if len(outside) == 0:
            settle = 0.0
        elif outside[-1] < len(t) - 1:
            settle = float(t[outside[-1] + 1] - onset_s)

    def excursion(x: np.ndarray | None) -> tuple[float, float]:
        if x is None:
            return math.nan, math.nan
        sel = after & np.all(np.isfinite(x), axis=1)
        if not sel.any():
            return math.nan, math.nan
        ref = cp_ref if np.ndim(cp_ref) == 1 else cp_ref[sel]
        return float(np.max(np.linalg.norm(x[sel] - ref, axis=1))), float(np.nanmax(_outside(x[sel], polygon)))

    cop_exc, cop_out = excursion(cop)
    cmp_exc, cmp_out = excursion(cmp)
    recovered = fell_at is None and feet_displacement_m <= feet_tolerance_m and settle is not None
    return RecoveryScore(
        recovered=bool(recovered),
        fell_at_s=fell_at,
        max_cp_error_m=float(err[after].max()) if after.any() else 0.0,
        settle_time_s=settle,
        max_tilt_rad=float(tilt[after].max()) if after.any() else 0.0,
        cop_max_excursion_m=cop_exc,
        cmp_max_excursion_m=cmp_exc,
        cp_max_outside_m=float(np.nanmax(_outside(cp[after], polygon))) if after.any() else math.nan,
        cop_max_outside_m=cop_out,
        cmp_max_outside_m=cmp_out,
        feet_displacement_m=float(feet_displacement_m),
    )
