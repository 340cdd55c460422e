"""Recovery metrics, shared by the headless push test and the live trials.

All functions take arrays sampled once per control tick, so the same scoring
runs on a simulation's ground truth or on a real robot's estimates.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np

from controller.config import RobotConfig
from controller.model import signed_distances_to_polygon


@dataclass(frozen=True)
class RecoveryScore:
    """The push-test metrics (docs/control.md, "Fall and recovery")."""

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
    reason: str | None = None
    """Why it did not recover (None when it did): fell, a foot slid, or the CP never settled."""
    cp_error_integral_m_s: float = 0.0
    """The CP's distance from the reference integrated from the push on [m*s] (until the run
    ended: a fall ends it early): how much, and how long, the push moved it."""

    def to_dict(self) -> dict:
        def clean(v: object) -> object:
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v

        return {k: clean(v) for k, v in self.__dict__.items()}


def feet_tolerance_m(config: RobotConfig, strategies: Collection[str], steps: int) -> float:
    """How far a foot may move in a recovery: the configured slip tolerance, or any distance
    when the stepping strategy is on and took ``steps`` > 0 (a step moves a foot on purpose;
    then recovering means standing, settled on the new feet). A foot that slid with no step
    taken is a slip, stepping strategy or not."""
    return math.inf if "step" in strategies and steps > 0 else config.feet_tolerance_m


def _outside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    return signed_distances_to_polygon(points, polygon)


def score_recovery(*, t: np.ndarray, cp: np.ndarray, cp_ref: np.ndarray, tilt: np.ndarray,
                   fallen: np.ndarray, onset_s: float, polygon: np.ndarray,
                   settle_radius_m: float, feet_displacement_m: float, feet_tolerance_m: float,
                   cop: np.ndarray | None = None, cmp: np.ndarray | None = None,
                   cp_est: np.ndarray | None = None) -> RecoveryScore:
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
        cp_est: The controller's own CP estimate, (n, 2), for a run in which the feet moved
            (a step): the reference then lives in the estimate's frame, which the step has
            shifted by centimetres against the world's. Settled then means the estimate is
            within the radius of the reference *and* the true CP within the radius of where
            it ends (it came to rest).
    """
    after = t >= onset_s - 1e-9
    err = np.linalg.norm(cp - cp_ref, axis=1)
    settle_err = err
    if cp_est is not None and len(cp):
        settle_err = np.maximum(np.linalg.norm(cp_est - cp_ref, axis=1), np.linalg.norm(cp - cp[-1], axis=1))
    fell_idx = np.flatnonzero(fallen & after)
    fell_at = float(t[fell_idx[0]]) if len(fell_idx) else None
    settle: float | None = None
    if fell_at is None:
        outside = np.flatnonzero(after & (settle_err > settle_radius_m))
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
    reason = None
    if fell_at is not None:
        reason = f"fell at {fell_at:.2f} s"
    elif feet_displacement_m > feet_tolerance_m:
        reason = (f"a foot moved {1000 * feet_displacement_m:.0f} mm (tolerance {1000 * feet_tolerance_m:.0f} mm, "
                  "recovery.feet_tolerance_m)")
    elif settle is None:
        last = float(settle_err[-1]) if len(settle_err) else math.nan
        reason = (f"the CP did not settle within {1000 * settle_radius_m:.0f} mm of the reference by the end "
                  f"(last {1000 * last:.0f} mm; recovery.settle_radius_m, or a longer run)")
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return RecoveryScore(
        reason=reason,
        cp_error_integral_m_s=float(np.nansum(err[after]) * dt),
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
