"""First gains that do no harm: the model's gains (:mod:`app.lab.firstgains`), tried at a few
scales on the model before they are written (``pushlab robot init``).

Per plane, each candidate (the model's kp and kd times a scale; kd is tried off too, since a
derivative of an estimated CP can rock a heavy robot on stiff servos) answers 0.1 s pushes in
all four directions, and the recovered impulse is bisected. The candidate with the best worst
direction, counted against the passive robot's, wins; zero gains are a candidate, so with the
other plane's gains off the chosen gains recover no less than the passive robot (to the
bisection's tolerance). This is a check of the first gains, not a tuner: ``pushlab tune`` goes further.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from app.lab.envelope import compute_envelope
from controller.config import PLANES, RobotConfig
from controller.gains import Gains
from controller.limits import capture_limits

CANDIDATES: tuple[tuple[float, float], ...] = ((1.0, 1.0), (1.0, 0.0), (0.5, 0.5), (0.5, 0.0), (0.25, 0.0), (0.0, 0.0))
"""(kp scale, kd scale) of the model's gains."""


@dataclass(frozen=True)
class PlaneChoice:
    plane: str
    scale: tuple[float, float]
    passive_Ns: dict[float, float]
    """Largest recovered impulse [N*s] per direction (all four), controller off."""
    measured_Ns: dict[tuple[float, float], dict[float, float]]
    """Per candidate scale of this plane's gains, per direction, the largest recovered impulse [N*s]."""
    beside: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The other planes' scales while these were tried."""

    @property
    def chosen_Ns(self) -> dict[float, float]:
        return self.measured_Ns[self.scale]


def _scaled(config: RobotConfig, scales: dict[str, tuple[float, float]]) -> Gains:
    base = Gains.defaults(config).to_dict()
    out = {}
    for k, v in base.items():
        kp, kd = scales.get(k.split(".")[0], (1.0, 1.0))
        out[k] = {"kp": v["kp"] * kp, "kd": v["kd"] * kd}
    return Gains(config, out)


def choose_scales(config: RobotConfig, *, workers: int = 1,
                  progress: Callable[[str], None] | None = None) -> list[PlaneChoice]:
    """The candidate scale of each plane's first gains that recovers best in all four directions:
    the sagittal one first with the lateral gains off, then the lateral one beside it, then the
    sagittal one again beside that (a push in one plane also stirs the other plane's laws: on
    the OP3 the sagittal gains cost a little sideways, which the lateral gains then make up).
    One choice per plane, in PLANES order, each from the last pass that chose it."""
    lim = capture_limits(config, duration_s=0.1)
    tolerance = max(0.02, 0.01 * min(d.ankle_Ns for d in lim.directions))
    directions = (0.0, 90.0, 180.0, 270.0)

    def envelope(sets: tuple[str, ...], gains: Gains | None) -> dict[float, float]:
        env = compute_envelope(config, directions=directions, strategy_sets=sets, gains=gains,
                               tolerance_Ns=tolerance, workers=workers)
        return {r["direction_deg"]: r["recovered_Ns"] for r in env["rows"]}

    if progress:
        progress("passive (controller off)")
    passive = envelope(("off",), None)
    planes = [p for p in PLANES if any(k.startswith(p) for k in config.group_keys)]
    scales = {p: (0.0, 0.0) for p in planes}
    chosen: dict[str, PlaneChoice] = {}
    for plane in planes + planes[:1] * (len(planes) > 1):
        measured = {}
        for candidate in CANDIDATES:
            if progress:
                progress(f"{plane}: first gains kp x{candidate[0]:g}, kd x{candidate[1]:g}")
            measured[candidate] = envelope(("ankle+hip+arm",), _scaled(config, {**scales, plane: candidate}))
        worst = {s: min(measured[s][d] / max(passive[d], tolerance) for d in directions) for s in CANDIDATES}
        best = max(CANDIDATES, key=lambda s: (round(worst[s], 3), s))  # ties: the larger gains
        scales[plane] = best
        chosen[plane] = PlaneChoice(plane=plane, scale=best, passive_Ns=passive, measured_Ns=measured,
                                    beside={p: v for p, v in scales.items() if p != plane})
    return [chosen[p] for p in planes]
