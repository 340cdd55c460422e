"""One headless push test: stand, push, score (``pushlab push-test``).

The run stands the robot for ``settle_s`` with the controller running, applies
the push (a force/impulse or the swinging ball), and runs until ``seconds``.
Recovery is scored on the simulation's ground truth; the trace holds the
estimates beside it.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.lab.metrics import feet_tolerance_m, score_recovery
from backends.base import BackendError, BallPush, PushRequest
from backends.mujoco_backend import MuJoCoBackend, Realism
from backends.mujoco_loop import run_push_ticks
from backends.plant import Plant
from backends.plant_effects import in_the_loop
from controller.balance import BalanceController, parse_strategies
from controller.config import STEP, STRATEGIES, RobotConfig
from controller.errors import RequestError
from controller.gains import Gains
from controller.model import convex_hull_xy
from controller.types import Observation


@dataclass(frozen=True)
class PushTestSpec:
    """What to run. Exactly one of ``push`` and ``ball``."""

    push: PushRequest | None = None
    ball: BallPush | None = None
    controller: bool = True
    strategies: frozenset[str] = frozenset(STRATEGIES)
    gains: Gains | None = None
    seconds: float = 4.0
    settle_s: float = 0.5
    realism: Realism = field(default_factory=Realism)
    priority: bool = False
    plant: Plant | None = None
    """The robot as identified (``pushlab identify``): the simulation's servos and torso are its;
    the controller keeps the configuration's model, as it does on the robot."""

    def __post_init__(self) -> None:
        if (self.push is None) == (self.ball is None):
            raise RequestError("give exactly one of a push or a ball")
        if self.realism is None:
            raise RequestError("realism: give a Realism (Realism() for the perfect simulation)")
        if not (math.isfinite(self.seconds) and self.settle_s + 0.5 <= self.seconds <= 120):
            raise RequestError(f"seconds must be in [{self.settle_s + 0.5}, 120], got {self.seconds}")

    @property
    def direction_deg(self) -> float:
        """Where the push (or the ball) comes from [deg]: 0 pushes the robot forward."""
        if self.push is not None:
            return self.push.direction_deg
        assert self.ball is not None
        return self.ball.direction_deg


@dataclass(frozen=True)
class PushTestResult:
    """One push test's outcome; :meth:`to_dict` is the JSON of ``pushlab push-test --json``.

    The recovery metrics are those of :class:`app.lab.metrics.RecoveryScore` (metres, radians,
    seconds; None where a value does not exist, e.g. ``fell_at_s`` of a recovery).
    """

    robot: str
    controller: str
    """"on" or "off"."""
    strategies: list[str]
    priority: bool
    recovered: bool
    fell_at_s: float | None
    max_cp_error_m: float | None
    settle_time_s: float | None
    max_tilt_rad: float | None
    cop_max_excursion_m: float | None
    cmp_max_excursion_m: float | None
    cp_max_outside_m: float | None
    cop_max_outside_m: float | None
    cmp_max_outside_m: float | None
    feet_displacement_m: float | None
    impulse_Ns: float | None
    force_N: float | None
    direction_deg: float
    duration_s: float | None
    ball: dict[str, float] | None
    """The swinging ball (``mass_kg``, ``length_m``, ``angle_deg``) of a ball push."""
    seconds: float
    push_at_s: float
    unstable: str | None
    """Why the simulation became unstable, when it did (then it counts as a fall)."""
    steps: int
    cp_estimate_error_standing_max_m: float | None
    cp_estimate_error_after_push_max_m: float | None
    gains: dict[str, dict[str, float]]
    reason: str | None = None
    """Why the push was not recovered (None when it was); an unstable simulation says so."""
    cp_error_integral_m_s: float = 0.0
    """The CP's distance from the reference integrated from the push on [m*s]."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def outcome(self) -> str:
        """"recovered", "fell", or "stood" (neither: it did not fall and did not settle)."""
        return "recovered" if self.recovered else ("fell" if self.fell_at_s is not None else "stood")

    def summary(self) -> str:
        """Two lines for a terminal: the verdict, and the CP error, tilt, settling and steps."""
        if self.recovered:
            verdict = "RECOVERED"
        elif self.fell_at_s is not None:
            verdict = f"FELL at {self.fell_at_s:.2f} s"
        else:
            verdict = "NOT RECOVERED"
        if self.reason and not self.recovered and self.fell_at_s is None:
            verdict += f" ({self.reason})"
        imp = "None" if self.impulse_Ns is None else f"{self.impulse_Ns:.3f}"
        settle = "never" if self.settle_time_s is None else f"after {self.settle_time_s:.2f} s"
        steps = f", {self.steps} step{'s' if self.steps != 1 else ''}" if "step" in self.strategies else ""
        how = " ".join(["controller", self.controller, ",".join(self.strategies)]).rstrip()
        return (f"push {imp} N*s at {self.direction_deg:g} deg, {how}: {verdict}\n"
                f"  max CP error {self.max_cp_error_m or 0.0:.3f} m, max tilt {math.degrees(self.max_tilt_rad or 0.0):.1f}"
                f" deg, settled {settle}{steps}")


TRACE_LAYOUT: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("t", ("t",)), ("com", ("com_x", "com_y", "com_z")), ("cp_est", ("cp_est_x", "cp_est_y")),
    ("cp_true", ("cp_true_x", "cp_true_y")), ("cp_ref", ("cp_ref_x", "cp_ref_y")), ("cop", ("cop_x", "cop_y")),
    ("cmp_est", ("cmp_est_x", "cmp_est_y")), ("cmp_true", ("cmp_true_x", "cmp_true_y")), ("tilt", ("tilt",)),
    ("fallen", ("fallen",)), ("push_force", ("push_fx", "push_fy")),
)
"""The trace's leading columns, by quantity (world frame, SI units); the joint groups' offsets
[rad] (``offset_<plane>.<group>``) follow."""

TRACE: dict[str, slice] = {}
_at = 0
for _name, _cols in TRACE_LAYOUT:
    TRACE[_name] = slice(_at, _at + len(_cols))
    _at += len(_cols)
TRACE["offsets"] = slice(_at, None)
del _at, _name, _cols


def trace_columns(config: RobotConfig) -> list[str]:
    """The names of a push test's trace columns (``--trace``), in order."""
    return [c for _, cols in TRACE_LAYOUT for c in cols] + [f"offset_{k}" for k in config.group_keys]


def _build(config: RobotConfig, spec: PushTestSpec) -> tuple[MuJoCoBackend, BalanceController, Observation]:
    backend = MuJoCoBackend(config, realism=spec.realism, ball=spec.ball, shared_model=True, plant=spec.plant)
    # The controller's model is the configuration's: on the robot it knows no identified mass.
    ctrl = BalanceController(config, gains=spec.gains, strategies=spec.strategies, enabled=spec.controller,
                             robot_model=backend.rm if spec.plant is None else None)
    if spec.priority:

        ctrl.priority = dataclasses.replace(ctrl.priority, enabled=True)
    obs = backend.reset()
    ctrl.reset(obs.q)
    return backend, ctrl, obs


def compilable(spec: PushTestSpec) -> bool:
    """Whether the compiled loop (:mod:`backends.mujoco_loop`) covers this test: a force push
    (with or without realism) without strategy priority or stepping, on a plant (if any) whose
    values all live in the model (no gears, IMU board or command latency in the loop)."""
    return (spec.push is not None and not spec.priority and not (spec.controller and STEP in spec.strategies)
            and not in_the_loop(spec.plant))


def run_push_test(config: RobotConfig, spec: PushTestSpec, *, trace: str | Path | None = None,
                  compiled: bool = True, plot: str | Path | None = None) -> PushTestResult:
    """Run one push test (:func:`run_push_test_traced`), writing its trace to ``trace`` and a
    picture of it (:func:`app.lab.plots.plot_recovery`) to ``plot`` if given."""
    feet: list[list[np.ndarray]] = []
    result, cols, rows = run_push_test_traced(config, spec, compiled=compiled, feet=feet if plot else None)
    if trace is not None:
        write_trace(trace, cols, rows)
    if plot is not None:
        from app.lab.plots import plot_recovery  # matplotlib is the [plot] extra

        plot_recovery(result, cols, rows, feet[0], feet[1], plot)
    return result


def foot_outlines(backend: MuJoCoBackend) -> list[np.ndarray]:
    """Where each foot's sole is now, as the simulation has it: its outline on the floor, (k, 2) each."""
    rm = backend.rm
    corners = rm.sole_corners_world_flat(backend.data)
    foot_of = np.repeat(rm.sole_foot, 8)
    return [convex_hull_xy(corners[foot_of == f, :2]) for f in range(len(rm.foot_body_ids))]


def run_push_test_traced(config: RobotConfig, spec: PushTestSpec, *, compiled: bool = True,
                         feet: list[list[np.ndarray]] | None = None) -> tuple[PushTestResult, list[str], np.ndarray]:
    """Run one push test; its result's ``to_dict()`` is the push-test JSON, returned with the
    trace's columns and rows (:func:`trace_columns`). A ``feet`` list gets the feet's outlines
    (:func:`foot_outlines`) as they stood before the test and as they stand after it.

    With ``compiled`` (the default) the ticks run in the compiled loop where it covers the
    test, else (or when it gives up on the way) in the Python loop; both give the same trace.
    """
    n_ticks = round(spec.seconds / config.control_period_s)
    push_tick = round(spec.settle_s / config.control_period_s)
    rows = np.full((n_ticks, len(trace_columns(config))), np.nan)
    unstable = None
    n_done = None
    if compiled and compilable(spec) and spec.push is not None:
        backend, ctrl, obs = _build(config, spec)
        standing_feet = foot_outlines(backend) if feet is not None else []
        n_done = run_push_ticks(backend, ctrl, spec.push, rows, push_tick)
    if n_done is None:
        rows[:] = np.nan
        backend, ctrl, obs = _build(config, spec)
        standing_feet = foot_outlines(backend) if feet is not None else []
        n_done, unstable = _run_python(backend, ctrl, obs, spec, rows, push_tick)
    if feet is not None:
        feet[:] = [standing_feet, foot_outlines(backend)]
    steps = ctrl.steps_taken
    stand_polygon = backend.rm.standing_pose().support_polygon
    rows = rows[:n_done]
    cols = trace_columns(config)
    c = {name: i for i, name in enumerate(cols)}

    def xy(name: str) -> np.ndarray:
        return rows[:, [c[f"{name}_x"], c[f"{name}_y"]]]

    t = rows[:, c["t"]]
    fallen = rows[:, c["fallen"]] > 0.5
    if unstable is not None:
        fallen[-1:] = True
    onset = push_tick * config.control_period_s
    score = score_recovery(
        t=t, cp=xy("cp_true"), cp_ref=xy("cp_ref") if len(rows) else np.zeros(2),
        tilt=rows[:, c["tilt"]], fallen=fallen, onset_s=onset,
        polygon=stand_polygon, settle_radius_m=config.settle_radius_m,
        feet_displacement_m=backend.ground_truth().feet_displacement,
        feet_tolerance_m=feet_tolerance_m(config, spec.strategies if spec.controller else (),
                                          steps),
        cop=xy("cop"), cmp=xy("cmp_true"),
        cp_est=xy("cp_est") if steps else None,
    )
    est_err = np.linalg.norm(xy("cp_est") - xy("cp_true"), axis=1)
    before = t < onset
    push = spec.push
    result = PushTestResult(
        robot=config.name, controller="on" if spec.controller else "off",
        strategies=sorted(spec.strategies) if spec.controller else [], priority=spec.priority,
        **{**score.to_dict(), **({"reason": f"the simulation became unstable: {unstable}"} if unstable else {})},
        impulse_Ns=push.impulse_ns if push else backend.ball_impulse,
        force_N=push.force_n if push else None,
        direction_deg=spec.direction_deg,
        duration_s=push.duration if push else None,
        ball=None if spec.ball is None else {"mass_kg": spec.ball.mass, "length_m": spec.ball.length,
                                             "angle_deg": spec.ball.angle_deg},
        seconds=spec.seconds, push_at_s=spec.settle_s, unstable=unstable, steps=steps,
        # The estimator (encoders + IMU) against the simulation's true CP.
        cp_estimate_error_standing_max_m=float(np.nanmax(est_err[before][5:])) if before.sum() > 5 else None,
        cp_estimate_error_after_push_max_m=float(np.nanmax(est_err[~before])) if (~before).any() else None,
        gains=(spec.gains or ctrl.gains).to_dict(),
    )
    backend.close()
    return result, cols, rows


def _run_python(backend: MuJoCoBackend, ctrl: BalanceController, obs: Observation, spec: PushTestSpec,
                rows: np.ndarray, push_tick: int) -> tuple[int, str | None]:
    """The push test's ticks in Python. Returns (ticks done, why the simulation became unstable)."""
    n_done = 0
    for k in range(len(rows)):
        if k == push_tick:
            if spec.push is not None:
                backend.push(spec.push)
            else:
                backend.release_ball()
        step = ctrl.step(obs)
        try:
            obs = backend.step(step.command)
        except BackendError as exc:
            return n_done, str(exc)
        gt = backend.ground_truth()
        est = step.estimate
        row = rows[k]
        row[TRACE["t"]] = obs.time
        row[TRACE["com"]] = gt.com
        if est is not None:  # None until a first good reading: the trace keeps NaN there
            row[TRACE["cp_est"]] = est.cp
            row[TRACE["cmp_est"]] = est.cmp
        row[TRACE["cp_true"]] = gt.cp
        row[TRACE["cp_ref"]] = step.cp_ref
        row[TRACE["cop"]] = gt.cop
        row[TRACE["cmp_true"]] = gt.cmp
        row[TRACE["tilt"]] = gt.tilt
        row[TRACE["fallen"]] = gt.fallen
        row[TRACE["push_force"]] = gt.push_force[:2]
        row[TRACE["offsets"]] = step.group_u
        n_done = k + 1
        if gt.fallen and k > push_tick + 50:
            break  # fallen for good; no need to watch it lie there
    return n_done, None


def write_trace(path: str | Path, columns: Iterable[str], rows: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(columns))
        for r in rows:
            w.writerow([f"{v:.6g}" for v in r])


def run_push_test_plain(config: RobotConfig, push: Mapping[str, Any] | None, ball: Mapping[str, Any] | None,
                        controller: bool, strategies: Sequence[str], gains: Mapping[str, Any] | None,
                        seconds: float, plant: Plant | None = None) -> dict[str, Any]:
    """:func:`run_push_test` from plain, picklable values (for a worker process)."""
    spec = PushTestSpec(
        push=PushRequest(**push) if push is not None else None,
        ball=BallPush(**ball) if ball is not None else None,
        controller=controller, strategies=parse_strategies(strategies),
        gains=Gains.from_dict(config, gains) if gains is not None else None, seconds=seconds, plant=plant,
    )
    return run_push_test(config, spec).to_dict()


def recovery_map_plain(config: RobotConfig, gains: dict, strategies: list[str], controller: bool,
                       directions: list[float], impulses: list[float], duration: float, seconds: float,
                       plant: Plant | None = None) -> list[dict]:
    """One push test per (direction, impulse) with these gains (on ``plant``, if any): the cells
    of a recovery map."""
    g = Gains.from_dict(config, gains)
    cells = []
    for d in directions:
        for j in impulses:
            r = run_push_test(config, PushTestSpec(
                push=PushRequest(impulse=j, duration=duration, direction_deg=d), controller=controller,
                strategies=parse_strategies(strategies) if controller else frozenset(STRATEGIES),
                gains=g, seconds=seconds, plant=plant))
            cells.append({"direction_deg": d, "impulse_Ns": j, "recovered": r.recovered, "fell_at_s": r.fell_at_s,
                          "max_cp_error_m": r.max_cp_error_m, "settle_time_s": r.settle_time_s})
    return cells
