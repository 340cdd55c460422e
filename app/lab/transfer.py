"""``pushlab transfer``: does the simulation predict the robot?

One grid of pushes (impulses around the identified simulation's envelope, in several
directions; with the controller's strategies, the step among them if asked) runs three times:
on the robot over the Dynamixel bus, in the simulation with the identified plant
(``--plant``), and in the nominal simulation. The report is the outcome
agreement (recovered or not, per push) of each simulation with the wire, and how far their CP
traces are from the wire's.

On the wire the pushes come from a push rig on the bus (:mod:`backends.dynamixel.push_rig`;
the virtual robot has one), which also stands the robot up between pushes; without one the
user pushes by hand when asked, the push is found in the CP estimate (as the live trials find
it), its impulse is estimated from the CoM's velocity, and the simulations are given the push
that was measured rather than the one asked for. Every outcome, wire and simulation alike, is
scored from the controller's own estimate (what a robot without force sensors knows), with the
push-test metrics (:func:`app.lab.metrics.score_recovery`).

Safety: nothing moves without ``armed`` (the caller confirms the robot stands free); a fall
(the IMU past the configuration's ``fall_tilt_rad``) turns the torque off at once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.lab.envelope import STRATEGY_SETS, compute_envelope
from app.lab.metrics import score_recovery
from app.lab.pushtest import PushTestSpec, run_push_test_traced
from backends.base import BackendError, PushRequest
from backends.dynamixel.push_rig import PushRig
from backends.mujoco_backend import Realism
from backends.plant import Plant
from controller.balance import BalanceController
from controller.config import STEP, STRATEGIES, RobotConfig
from controller.errors import SafetyError, UsageError
from controller.gains import Gains
from controller.model import RobotModel

FRACTIONS = (0.5, 0.7, 0.9, 1.1, 1.3)
"""The grid's impulses, as fractions of each direction's envelope in the identified simulation."""
SETTLE_S = 1.0
"""Standing before each push [s]."""
SECONDS = 3.0
"""Watched after each push [s]."""
ONSET_M = 0.01
"""A hand push starts when the estimated CP error rises this far above its resting value [m]."""


@dataclass(frozen=True)
class GridPush:
    direction_deg: float
    impulse_Ns: float
    duration_s: float

    def request(self) -> PushRequest:
        return PushRequest(impulse=self.impulse_Ns, duration=self.duration_s, direction_deg=self.direction_deg)


@dataclass
class Outcome:
    """One push, scored from the estimate. ``cp_error`` is the estimated CP minus its reference
    at each control tick from the push on, (n, 2) [m]."""

    push: GridPush
    recovered: bool
    fell: bool
    reason: str | None
    max_cp_error_m: float
    cp_error: np.ndarray = field(repr=False)
    steps: int = 0
    """Steps the stepping strategy took (0 without it)."""

    def to_dict(self) -> dict[str, Any]:
        return {"direction_deg": self.push.direction_deg, "impulse_Ns": round(self.push.impulse_Ns, 4),
                "recovered": self.recovered, "fell": self.fell, "reason": self.reason,
                "max_cp_error_m": round(self.max_cp_error_m, 4), "steps": self.steps}


def strategy_set(strategies: frozenset[str]) -> str:
    """The envelope's name for a set of strategies (``ankle+hip+arm+step``), which sizes the grid;
    a set the envelope does not run is refused."""
    for name, (on, members) in STRATEGY_SETS.items():
        if on and name != "priority" and members == strategies:
            return name
    sets = "; ".join(",".join(s for s in (*STRATEGIES, STEP) if s in m) for n, (on, m) in STRATEGY_SETS.items()
                     if on and n != "priority")
    raise UsageError(f"--strategies {','.join(sorted(strategies))}: the grid is sized by an envelope of one of: {sets}")


def _score(config: RobotConfig, polygon: np.ndarray, push: GridPush, t: np.ndarray, cp: np.ndarray,
           cp_ref: np.ndarray, tilt: np.ndarray, fallen: np.ndarray, onset_s: float, steps: int = 0) -> Outcome:
    """``cp_ref`` per tick (n, 2): a step moves the reference to over the new stance."""
    s = score_recovery(t=t, cp=cp, cp_ref=cp_ref, tilt=tilt, fallen=fallen, onset_s=onset_s, polygon=polygon,
                       settle_radius_m=config.settle_radius_m, feet_displacement_m=0.0, feet_tolerance_m=math.inf)
    after = t >= onset_s - 1e-9
    return Outcome(push, s.recovered, s.fell_at_s is not None, s.reason, s.max_cp_error_m,
                   (cp - cp_ref)[after], steps)


def push_grid(config: RobotConfig, gains: Gains | None, plant: Plant | None, *, directions: Sequence[float],
              duration_s: float, fractions: Sequence[float] = FRACTIONS, workers: int = 1,
              strategies: frozenset[str] = frozenset(STRATEGIES)) -> list[GridPush]:
    """Per direction, ``fractions`` of the largest push the (identified) simulation recovers
    with these strategies (ankle, hip and arms; the step as well if asked)."""
    env = compute_envelope(config, directions=tuple(directions), duration_s=duration_s,
                           strategy_sets=(strategy_set(strategies),), gains=gains, workers=workers, plant=plant)
    grid = []
    for row in env["rows"]:
        centre = max(row["recovered_Ns"], 0.1 * row["limit_Ns"])  # a robot that recovers nothing still gets pushes
        grid += [GridPush(row["direction_deg"], round(f * centre, 3), duration_s) for f in fractions]
    return grid


def simulate(config: RobotConfig, push: GridPush, gains: Gains | None, plant: Plant | None, realism: Realism,
             *, settle_s: float = SETTLE_S, seconds: float = SECONDS, polygon: np.ndarray | None = None,
             strategies: frozenset[str] = frozenset(STRATEGIES)) -> Outcome:
    """One push of the grid in the simulation, scored from the controller's estimate as on the wire
    (``polygon``: the standing support polygon, computed here when not given)."""
    spec = PushTestSpec(push=push.request(), gains=gains, seconds=settle_s + seconds, settle_s=settle_s,
                        realism=realism, plant=plant, strategies=strategies)
    result, names, rows = run_push_test_traced(config, spec)
    cols = {name: k for k, name in enumerate(names)}
    t = rows[:, cols["t"]]
    cp = rows[:, [cols["cp_est_x"], cols["cp_est_y"]]]
    ref = rows[:, [cols["cp_ref_x"], cols["cp_ref_y"]]]
    ok = np.all(np.isfinite(cp), axis=1)
    if polygon is None:
        polygon = RobotModel(config).standing_pose().support_polygon
    return _score(config, polygon, push, t[ok], cp[ok], ref[ok], rows[ok, cols["tilt"]],
                  rows[ok, cols["fallen"]] > 0.5, settle_s, result.steps)


class WirePushes:
    """The grid's pushes on an armed Dynamixel backend (see the module's docstring)."""

    def __init__(self, backend: Any, config: RobotConfig, gains: Gains | None, *, rig: PushRig | None,
                 log: Callable[[str], None] = print, settle_s: float = SETTLE_S, seconds: float = SECONDS,
                 hand_timeout_s: float = 30.0, stand_timeout_s: float = 120.0,
                 strategies: frozenset[str] = frozenset(STRATEGIES)) -> None:
        if not backend.armed:
            raise SafetyError("transfer: the servos are not armed; arm them with the robot standing free")
        if backend.read_only:
            raise SafetyError("transfer: the backend is read-only; the grid moves the robot")
        self.backend, self.config, self.gains, self.rig, self.log = backend, config, gains, rig, log
        self.settle_s, self.seconds = settle_s, seconds
        self.strategies = strategies
        self.hand_timeout_s, self.stand_timeout_s = hand_timeout_s, stand_timeout_s
        self.period = config.control_period_s
        self.rm = RobotModel(config)
        self.polygon = self.rm.standing_pose().support_polygon
        self.mass = float(self.rm.total_mass)

    def run(self, push: GridPush) -> tuple[Outcome, GridPush]:
        """One push: the outcome, and the push as delivered (a hand push's measured impulse)."""
        b, cfg = self.backend, self.config
        if self.rig is not None:  # every push from the same standing start, as in the simulation
            b.disarm()
            self.rig.stand_up()
            b.arm()
        elif not b.armed:
            self._wait_standing()
        ctrl = BalanceController(cfg, gains=self.gains, strategies=self.strategies)
        obs = b.reset()
        ctrl.reset(obs.q)
        settle = round(self.settle_s / self.period)
        total = settle + round(self.seconds / self.period)
        t, cp, ref, tilt, fallen, vel = [], [], [], [], [], []
        onset: float | None = None
        asked_at = None
        pushes_before = self.rig.pushes_done() if self.rig is not None else 0
        t0 = time.monotonic()
        k = ticks = 0
        while k < total:
            # The control rate, on a schedule from the start (a late tick is not made up twice).
            delay = t0 + ticks * self.period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            ticks = max(ticks + 1, int((time.monotonic() - t0) / self.period))
            obs = b.sense()
            step = ctrl.step(obs)
            b.step(step.command)
            est = step.estimate
            now = time.monotonic() - t0
            if est is not None:
                t.append(now)
                cp.append(est.cp)
                ref.append(step.cp_ref)
                tilt.append(est.tilt)
                vel.append(est.com_vel[:2])
                fallen.append(est.tilt > cfg.fall_tilt_rad)
                if fallen[-1]:
                    b.disarm()  # a falling robot with its torque on breaks its servos
                    self.log(f"transfer: fell {now - (onset or now):.2f} s after the push; torque off")
                    break
            if k == settle and onset is None:
                if self.rig is not None:
                    self.rig.push(push.request())
                    onset = now
                elif asked_at is None:
                    asked_at = now
                    self.log(f"transfer: push the robot now, about {push.impulse_Ns:.2f} N*s toward "
                             f"{push.direction_deg:g} deg over {push.duration_s:.2f} s")
            if asked_at is not None and onset is None:
                onset = self._onset(t, cp, ref, asked_at)
                if onset is None:
                    if now - asked_at > self.hand_timeout_s:
                        raise SafetyError(f"transfer: no push came within {self.hand_timeout_s:g} s")
                    k = settle  # keep balancing, waiting for the push
            k += 1
        if self.rig is not None and self.rig.pushes_done() == pushes_before:
            raise BackendError(f"transfer: the push rig did not push ({push.impulse_Ns:.3f} N*s at "
                               f"{push.direction_deg:g} deg)")
        delivered = push
        if self.rig is None and onset is not None:
            delivered = self._measured(push, np.array(t), np.array(vel), onset)
        arr_t = np.array(t)
        out = _score(cfg, self.polygon, delivered, arr_t, np.array(cp), np.array(ref), np.array(tilt),
                     np.array(fallen, dtype=bool), onset if onset is not None else arr_t[-1], ctrl.steps_taken)
        return out, delivered

    def _onset(self, t: list, cp: list, ref: list, since: float) -> float | None:
        err = np.linalg.norm(np.array(cp) - np.array(ref)[0], axis=1)
        before = [e for ti, e in zip(t, err, strict=True) if ti < since]
        rest = float(np.median(before[-20:])) if before else 0.0
        return t[-1] if t[-1] >= since and err[-1] > rest + ONSET_M else None

    def _measured(self, asked: GridPush, t: np.ndarray, vel: np.ndarray, onset: float) -> GridPush:
        """A hand push from the CoM's largest horizontal velocity within 0.3 s of its onset
        (J ~ m dv: the ankle has not yet slowed the CoM much by then)."""
        sel = (t >= onset - 0.05) & (t <= onset + 0.3)
        if not sel.any():
            return asked
        before = vel[t < onset - 0.05]
        v0 = before[-10:].mean(axis=0) if len(before) else np.zeros(2)
        dv = vel[sel] - v0
        k = int(np.argmax(np.linalg.norm(dv, axis=1)))
        return GridPush(round(math.degrees(math.atan2(dv[k, 1], dv[k, 0])), 1),
                        round(self.mass * float(np.linalg.norm(dv[k])), 3), asked.duration_s)

    def _wait_standing(self) -> None:
        """After a fall without a rig: wait for the user to stand the robot up (upright and still
        for 2 s, read with the torque off), then arm it where it stands."""
        b = self.backend
        self.log("transfer: stand the robot up at its nominal pose; the grid goes on once it stands still")
        still_since, deadline = None, time.monotonic() + self.stand_timeout_s
        while time.monotonic() < deadline:
            obs = b.sense()
            x, y = float(obs.imu_quat[1]), float(obs.imu_quat[2])
            upright = 1 - 2 * (x * x + y * y) > math.cos(math.radians(5))
            still = float(np.linalg.norm(obs.gyro)) < 0.1
            now = time.monotonic()
            if upright and still:
                still_since = still_since or now
                if now - still_since > 2.0:
                    b.arm()
                    return
            else:
                still_since = None
            time.sleep(0.1)
        raise SafetyError(f"transfer: the robot was not stood up within {self.stand_timeout_s:g} s")


def agreement(wire: Sequence[Outcome], sim: Sequence[Outcome]) -> dict[str, Any]:
    """The fraction of pushes whose outcome (recovered or not) the simulation got right, and the
    RMS distance of its CP error trace from the wire's, tick by tick from the push on, over the
    pushes both recovered (a fall's trace measures how it fell)."""
    same = sum(w.recovered == s.recovered for w, s in zip(wire, sim, strict=True))
    sq, n = 0.0, 0
    for w, s in zip(wire, sim, strict=True):
        m = min(len(w.cp_error), len(s.cp_error)) if w.recovered and s.recovered else 0
        if m:
            d = w.cp_error[:m] - s.cp_error[:m]
            sq += float(np.sum(d * d))
            n += m
    return {"agreement": round(same / len(wire), 4) if wire else None, "agreed": same, "pushes": len(wire),
            "recovered": sum(s.recovered for s in sim),
            "cp_trace_rms_error_m": round(math.sqrt(sq / n), 4) if n else None}


def format_report(report: dict) -> str:
    sims = [k for k in ("identified", "nominal") if k in report["simulations"]]
    head = f"{'direction':>9} {'impulse N*s':>11} {'wire':>10}" + "".join(f" {k:>10}" for k in sims)
    lines = [f"pushlab transfer, {report['robot']}: {len(report['wire'])} pushes of {report['duration_s']:g} s "
             f"(plant {report['plant'] or 'none'}; {report.get('strategies', 'ankle+hip+arm')})", head, "-" * len(head)]

    def word(o: dict) -> str:
        said = "recovered" if o["recovered"] else ("fell" if o["fell"] else "unsettled")
        return said + (f"+{o['steps']}" if o.get("steps") else "")  # +1: after one step

    for k, w in enumerate(report["wire"]):
        lines.append(f"{w['direction_deg']:>9g} {w['impulse_Ns']:>11.3f} {word(w):>10}"
                     + "".join(f" {word(report['simulations'][s]['outcomes'][k]):>10}" for s in sims))
    lines.append("")
    lines.append(f"recovered on the wire: {sum(w['recovered'] for w in report['wire'])} of {len(report['wire'])}")
    if report.get("wire_command_latency_s") is not None:
        lines.append(f"command latency on the wire {1000 * report['wire_command_latency_s']:.1f} ms (median, reading "
                     f"to goals sent); the identified simulation applies "
                     f"{1000 * (report.get('identified_command_latency_s') or 0):.1f} ms")
    for s in sims:
        a = report["simulations"][s]
        lines.append(f"{s:>10} simulation: outcome agreement {a['agreed']}/{a['pushes']} ({100 * a['agreement']:.0f} %), "
                     f"recovered {a['recovered']}, CP trace RMS error {1000 * (a['cp_trace_rms_error_m'] or 0):.1f} mm "
                     "(pushes both recovered)")
    return "\n".join(lines)
