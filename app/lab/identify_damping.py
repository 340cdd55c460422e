"""The servos' damping and Coulomb friction, from a sway and the steps' ring-downs (``pushlab identify``).

**The sway.** Each joint group is swayed by a sinusoid at two amplitudes (:func:`sway`). In a
servo's torque (its present current) the part in phase with the joint's velocity is ``b w A``
from its damping and ``4 f / pi`` from its Coulomb friction (their first harmonics); the part in
phase with its position (inertia, weight) drops out. Between the two amplitudes the slope is the
damping and what is left the friction (:func:`sway_figure`). Current and position come in one
read, so the robot's clock does not enter; a leg's figure also holds the rest of its closed
chain through the floor, so each group's damping and friction are those that give a replay (the
robot's MuJoCo model on the servos found so far) the wire's figures (:func:`fit_damping`).

**When the goals act.** The goals are a staircase held a control period each, from when the
servos take them. Where in its hold a reading samples the current reads as damping: every
millisecond of error in when the replay applies its goals moves the figure by the servo's
stiffness times a millisecond (0.024 N*m*s/rad on ``surena_mini``'s servos, about 6 % of their
damping). The host cannot time its goals' arrival that well, but the steps' ring-downs do
not depend on it: after a step the goal stands still and the joint rings on its own, and a
free joint's ring (a damped oscillator with Coulomb friction, :func:`ring_damping`) gives its
damping whatever the bus did. So the replay's goal latency is the one at which the free joints
(those not in a leg's chain) come out of the sway as damped as their rings say, and the legs
are fitted at that latency.

The sway's goals are rounded to :attr:`~app.lab.identify.Excitation.sway_grid_deg`, more than
a servo's deadband, so that every change of goal is one the servo acts on.

A group's values are taken only where its sway shows its own servos (:func:`identified`): an
ankle's sway moves the whole robot, and a knee's own damping is a fifth to a half of its
sway's rate; there the model's values stand, and identification says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from app.lab.identify import Experimenter
    from app.lab.replay import Replay
    from app.lab.trace import Recording, Trace

SENSITIVITY_MIN = 0.5
"""A group's damping is identified where its sway's figure moves by at least this much of a
change in it (in the replay): below, the figure is the rest of the chain's and the floor's."""
OWN_SHARE_MIN = 0.6
"""... and where its own servos' damping makes at least this share of its sway's rate (the rest
is its chain's through the floor, which the replay must then get right: below 0.45, a leg's
damping came out 0.61-1.34 of the hidden plant's; above 0.5, within 0.90-1.18)."""
RATE_MATCH = 0.05
"""The replay's sway rate on the values found is within this share of the wire's, or they are
not taken (the model lacks what the wire's sway shows)."""
FRICTION_MATCH = 0.004
"""... and its friction figure within this share of the servo's torque limit (0.01 N*m on a
2.5 N*m servo)."""
FRICTION_MAX = 0.08
"""A friction fitted stays within this share of the servo's torque limit (0.5-2 % of stall
torque is typical: :data:`backends.plant.RANGES`)."""
DAMPING_TIME_S = 0.01
"""Where the model has no damping, the fit starts from this time constant times the servo's
stiffness (``surena_mini``'s servos: 0.018 s)."""
RING_H = 0.0005
"""The ring-down model's integration step [s]."""


def identified(entry: dict[str, float]) -> bool:
    """Whether a ``sway <group>`` entry of the fit is a damping and friction found."""
    return (entry["sensitivity"] >= SENSITIVITY_MIN and entry.get("friction_sensitivity", 1.0) >= SENSITIVITY_MIN
            and entry.get("own_share", 1.0) >= OWN_SHARE_MIN and bool(entry.get("matched", 0.0)))


# -- the experiment --------------------------------------------------------------------------------

def sway_plan(q_nominal: np.ndarray, joints: np.ndarray, signs: np.ndarray, amplitude: float, hz: float,
              cycles: int, ratio: float, grid: float
              ) -> tuple[Callable[[float], np.ndarray], float, list[tuple[float, float]]]:
    """The sway's goals at ``t``, its length [s], and its two windows (``cycles`` whole cycles at
    ``amplitude``, then at ``ratio`` of it): a cycle ramps up, one changes amplitude, one ramps down."""
    period = 1.0 / hz
    w = 2.0 * math.pi * hz
    first = (period, period + cycles * period)
    second = (first[1] + period, first[1] + period + cycles * period)
    seconds = second[1] + period

    def smooth(s: float) -> float:
        s = min(1.0, max(0.0, s))
        return s * s * (3 - 2 * s)

    def envelope(t: float) -> float:
        if t < first[1]:
            return smooth(t / period)
        if t < second[1]:
            return 1.0 + (ratio - 1.0) * smooth((t - first[1]) / period)
        return ratio * (1.0 - smooth((t - second[1]) / period))

    def plan(t: float) -> np.ndarray:
        g = q_nominal.copy()
        g[joints] += signs * grid * np.round(amplitude * envelope(t) * math.sin(w * t) / grid)
        return g

    return plan, seconds + 0.2, [first, second]


def sway(exp: Experimenter, group: str, joints: np.ndarray, signs: np.ndarray) -> Trace | None:
    """The group's sway at the step's amplitude, or half or a quarter of it, the first that the
    dry run finds safe; None when none is (or its smaller amplitude is under four grid steps)."""
    ex = exp.ex
    grid = math.radians(ex.sway_grid_deg)
    top = max(abs(v) for v in exp.step_levels(joints)[0])
    name = f"sway {group}"
    for amp in (top, 0.5 * top, 0.25 * top):
        if ex.sway_ratio * amp < 4.0 * grid:
            break
        plan, seconds, marks = sway_plan(exp.q_nominal, joints, signs, amp, ex.sway_hz, ex.sway_cycles,
                                         ex.sway_ratio, grid)
        problem = exp.dry(name, group, plan, seconds, amp)
        if problem:
            exp.log(f"identify: {name} {amp:.3f} rad: {problem} in the dry run")
            continue
        trace = exp.run(name, plan, seconds, group=group, marks=marks)
        trace.amplitude = amp
        return trace
    return None


# -- the sway's figure -----------------------------------------------------------------------------

def _phasor(t: np.ndarray, y: np.ndarray, w: float) -> np.ndarray:
    """(2, ...): the sine and cosine coefficients of ``y`` read at ``t``, beside an offset."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    return np.linalg.lstsq(basis, y, rcond=None)[0][:2]


def sway_figure(trace: Trace, q: np.ndarray, torque: np.ndarray, idx: np.ndarray, hz: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per joint of ``idx``: the slope of the torque's part in phase with the velocity over the
    velocity's amplitude between the sway's two windows [N*m*s/rad], and what is left at no
    velocity, as a Coulomb friction [N*m]. Each window's whole cycles on the robot's clock."""
    w = 2.0 * math.pi * hz
    clock = trace.t_host if trace.t_host is not None else trace.t
    parts = []
    for start, end in trace.marks:
        inside = np.flatnonzero((clock >= start) & (clock < end))
        t0 = trace.t[inside[0]]
        whole = int((trace.t[inside[-1]] - t0) * hz) / hz
        sel = inside[trace.t[inside] - t0 <= whole]
        qq = _phasor(trace.t[sel], q[sel][:, idx], w)
        tt = _phasor(trace.t[sel], torque[sel][:, idx], w)
        amp = np.maximum(np.hypot(qq[0], qq[1]), 1e-12)
        parts.append(((tt[0] * -qq[1] + tt[1] * qq[0]) / amp, w * amp))
    (a1, v1), (a2, v2) = parts
    slope = (a1 - a2) / np.where(np.abs(v1 - v2) > 1e-9, v1 - v2, np.nan)
    return slope, (a1 - slope * v1) * math.pi / 4.0


def _group_figure(trace: Trace, q: np.ndarray, torque: np.ndarray, idx: np.ndarray, hz: float) -> np.ndarray:
    slope, friction = sway_figure(trace, q, torque, idx, hz)
    return np.array([np.nanmean(slope), np.nanmean(friction)])


# -- the steps' ring-downs -------------------------------------------------------------------------

def ring_segments(trace: Trace, q: np.ndarray, idx: np.ndarray, skip: int = 3, least: int = 10
                  ) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(times from its start, positions, goal) of each stretch of a step trace where a joint's
    goal stood still, from ``skip`` readings after it moved (the servo acting on it) to the next move."""
    out = []
    for j in idx:
        goal = trace.goal[:, j]
        moves = np.flatnonzero(np.abs(np.diff(goal)) > 1e-9)
        for a, e in zip(moves, [*moves[1:], len(goal) - 1], strict=True):
            s0 = a + skip
            if e - s0 >= least:
                out.append((trace.t[s0:e + 1] - trace.t[s0], q[s0:e + 1, j], float(goal[a + 1])))
    return out


def ring_damping(segments: list[tuple[np.ndarray, np.ndarray, float]], stiffness: float, damping: float,
                 friction: float, iterations: int = 20, fit_friction: bool = False) -> float | None:
    """The damping [N*m*s/rad] of a joint ringing on its own about a still goal: a damped
    oscillator ``J q'' = k (goal + c - q) - b q' - f sign(q')`` (``k`` known; ``J``, ``b``, ``f``
    shared, an offset ``c`` and a start velocity per stretch) fitted to every stretch at once,
    from ``damping`` and the inertia that rings best at 2-32 Hz; the friction held at
    ``friction`` (the sway's: a ring alone trades it for damping) unless ``fit_friction``."""
    m = len(segments)
    if m == 0:
        return None
    n = max(len(s[0]) for s in segments)
    q_w = np.full((m, n), np.nan)
    at = np.full((m, n), -1, dtype=int)
    for i, (t, q, _) in enumerate(segments):
        q_w[i, :len(q)] = q
        at[i, :len(t)] = np.round(t / RING_H).astype(int)
    goal = np.array([s[2] for s in segments])
    q0 = q_w[:, 0].copy()
    seen = ~np.isnan(q_w)
    steps = int(at.max()) + 1
    take = [np.argwhere(at == s) for s in range(steps)]

    def residuals(p: np.ndarray) -> np.ndarray:  # p: (batch, 3 + 2m)
        inertia, damping, friction = (np.exp(p[:, k:k + 1]) for k in range(3))
        target = goal + p[:, 3:3 + m]
        v = p[:, 3 + m:].copy()
        q = np.broadcast_to(q0, v.shape).copy()
        out = np.zeros((len(p), m, n))
        for s in range(steps):
            for i, c in take[s]:
                out[:, i, c] = q[:, i]
            acc = (stiffness * (target - q) - damping * v - friction * np.tanh(v / 0.002)) / inertia
            v += RING_H * acc
            q += RING_H * v
        return np.where(seen, out - q_w, 0.0).reshape(len(p), -1) / 0.01

    b0, f0 = max(damping, 1e-3), max(friction, 1e-3)
    spread = 10.0 if fit_friction else 1.0 + 1e-9  # the friction free, or held where the sway put it
    lo = np.concatenate([[math.log(stiffness / (2 * math.pi * 64) ** 2), math.log(0.1 * b0), math.log(f0 / spread)],
                         np.full(m, -0.02), np.full(m, -3.0)])
    hi = np.concatenate([[math.log(stiffness / (2 * math.pi * 1) ** 2), math.log(10.0 * b0), math.log(f0 * spread)],
                         np.full(m, 0.02), np.full(m, 3.0)])
    starts = np.array([np.concatenate([[math.log(stiffness / (2 * math.pi * hz) ** 2), math.log(b0), math.log(f0)],
                                       np.zeros(2 * m)]) for hz in (2.0, 4.0, 8.0, 16.0, 32.0)])
    with np.errstate(over="ignore", invalid="ignore"):
        start_costs = np.nan_to_num(np.sum(residuals(starts) ** 2, axis=1), nan=np.inf)
    p = starts[int(np.argmin(start_costs))]
    h = np.concatenate([[0.01, 0.01, 0.01], np.full(m, 1e-5), np.full(m, 1e-3)])
    r = residuals(p[None])[0]
    cost, lam = float(r @ r), 1e-2
    eye = np.eye(len(p))
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(iterations):
            rs = residuals(np.vstack([p] + [np.clip(p + h[i] * eye[i], lo, hi) for i in range(len(p))]))
            jac = ((rs[1:] - rs[0]) / h[:, None]).T
            a, g = jac.T @ jac, jac.T @ rs[0]
            moved = False
            while lam < 1e6:
                step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g)
                trial = np.clip(p + step, lo, hi)
                rt = residuals(trial[None])[0]
                ct = float(rt @ rt)
                if np.isfinite(ct) and ct < cost:
                    p, cost, lam, moved = trial, ct, max(lam / 3, 1e-7), True
                    break
                lam *= 4
            if not moved or np.max(np.abs(step[:3])) < 1e-3:
                break
    return float(math.exp(p[1]))


# -- the fit ---------------------------------------------------------------------------------------

def _match(replay: Replay, trace: Trace, group: str, idx: np.ndarray, k: float, wire: np.ndarray,
           damping: float, friction: float, damping_scale: float, torque: float, hz: float
           ) -> tuple[float, float, np.ndarray]:
    """One Newton step of (damping, friction) towards the replay's figure being the wire's;
    returns them and the figures' sensitivities to them (rate, friction figure by damping,
    friction)."""
    figures = []
    db, df = 0.3 * damping, 0.1 * FRICTION_MAX * torque
    for b, f in ((damping, friction), (damping + db, friction), (damping, friction + df)):
        replay.set_servo(group, k, b, f)
        q, tau, _ = replay.run(trace)
        figures.append(_group_figure(trace, q, tau, idx, hz))
    jac = np.column_stack([(figures[1] - figures[0]) / db, (figures[2] - figures[0]) / df])
    if _sees(jac):
        step = np.linalg.solve(jac, wire - figures[0])
        damping = float(np.clip(damping + step[0], 0.3 * damping_scale, 3.0 * damping_scale))
        friction = float(np.clip(friction + step[1], 0.0, FRICTION_MAX * torque))
    replay.set_servo(group, k, damping, friction)
    return damping, friction, jac


def _sees(jac: np.ndarray) -> bool:
    """Whether a group's sway shows its own servos: its rate moves with their damping and its
    friction figure with their friction, each by at least :data:`SENSITIVITY_MIN` of it."""
    return bool(np.all(np.isfinite(jac)) and jac[0, 0] >= SENSITIVITY_MIN and jac[1, 1] >= SENSITIVITY_MIN
                and abs(np.linalg.det(jac)) > 1e-9)


def fit_damping(rec: Recording, replay: Replay, stiffness: dict[str, float], backlash: dict[str, float],
                free: set[str], passes: int = 2, log: Callable[[str], None] = lambda s: None
                ) -> dict[str, dict[str, float]]:
    """Each swayed group's damping and friction (see the module's docstring), as ``sway <group>``
    entries of the fit's report; the replay is left on them (its play and latency as they were).
    ``stiffness``, ``backlash``: per
    group, from the steps; ``free``: the groups whose joints move free of the floor."""
    hz = rec.excitation.sway_hz
    sways = {n[5:]: tr for n, tr in rec.traces.items() if n.startswith("sway ") and len(tr.marks) == 2}
    idx = {g: replay.joints_of(g) for g in sways}
    sways = {g: tr for g, tr in sways.items() if g in stiffness and np.all(np.isfinite(tr.torque[:, idx[g]]))}
    if not sways:
        return {}
    nominal = {g: replay.plant.servo[g] for g in sways}
    # Each group's scales from its servos: the model's damping (or a time constant of its
    # stiffness where the model has none) and its torque limit (or a tenth of a radian's torque).
    scale = {g: nominal[g].damping_Nms_per_rad or DAMPING_TIME_S * stiffness[g] for g in sways}
    torque = {g: nominal[g].torque_limit_Nm if math.isfinite(nominal[g].torque_limit_Nm) else 0.1 * stiffness[g]
              for g in sways}
    play0 = replay.play.copy()  # the sways replay with the play found; the caller's replay gets its own back
    for g, b in backlash.items():
        replay.play[replay.joints_of(g)] = b
    wire = {g: _group_figure(tr, tr.q, tr.torque, idx[g], hz) for g, tr in sways.items()}
    damping = dict(scale)
    friction = {g: float(np.clip(wire[g][1], 0.0, FRICTION_MAX * torque[g])) if g in free else nominal[g].friction_Nm
                for g in sways}
    for g in sways:
        replay.set_servo(g, stiffness[g], damping[g], friction[g])

    # The free joints' rings, each against the same in the replay (what the ring's model lacks,
    # the replay has: the body it turns against).
    rings: dict[str, float] = {}
    for g in sorted(free & set(sways)):
        step = rec.traces.get(f"step {g}")
        if step is None:
            continue
        found = ring_damping(ring_segments(step, step.q, idx[g]), stiffness[g], damping[g], friction[g])
        aux = []
        for b in (damping[g], 1.3 * damping[g]):
            replay.set_servo(g, stiffness[g], b, friction[g])
            aux.append(ring_damping(ring_segments(step, replay.run(step)[0], idx[g]), stiffness[g], b, friction[g]))
        replay.set_servo(g, stiffness[g], damping[g], friction[g])
        if found is None or None in aux or not aux[1] - aux[0] > 0.1 * 0.3 * damping[g]:  # type: ignore[operator]
            continue
        rings[g] = damping[g] + (found - aux[0]) * 0.3 * damping[g] / (aux[1] - aux[0])  # type: ignore[operator]

    # The replay's goal latency: where the free joints' sways agree with their rings, from the
    # host's own count of its goals' going out (after the reading's start) and half a servo cycle.
    sent = float(np.median(rec.command_latency_s)) if rec.command_latency_s else 0.003
    replay.host_latency_s = start = sent + 0.001
    if rings:
        ratios = []
        trial = (start, start + 0.002)
        for lat in trial:
            replay.host_latency_s = lat
            got = []
            for g in rings:
                b, _, _ = _match(replay, sways[g], g, idx[g], stiffness[g], wire[g], damping[g], friction[g],
                                 scale[g], torque[g], hz)
                got.append(b / rings[g])
                replay.set_servo(g, stiffness[g], damping[g], friction[g])
            ratios.append(float(np.median(got)))  # a ring gone wrong (one in eight, seen) must not move it
        slope = (ratios[1] - ratios[0]) / 0.002
        if abs(slope) > 1e-6:
            replay.host_latency_s = float(np.clip(start + (1.0 - ratios[0]) / slope, 0.0, 2.0 * rec.control_period_s))
        log(f"identify: the sways' goal latency {replay.host_latency_s * 1e3:.1f} ms (the free joints' rings: "
            f"{', '.join(f'{g} {b:.3g}' for g, b in rings.items())} N*m*s/rad)")

    out: dict[str, dict[str, float]] = {}
    for _ in range(passes):
        for g, tr in sways.items():
            damping[g], friction[g], jac = _match(replay, tr, g, idx[g], stiffness[g], wire[g], damping[g],
                                                   friction[g], scale[g], torque[g], hz)
            out[f"sway {g}"] = {"damping_Nms_per_rad": round(damping[g], 5), "friction_Nm": round(friction[g], 5),
                                "sensitivity": round(float(jac[0, 0]), 3),
                                "friction_sensitivity": round(float(jac[1, 1]), 3),
                                "wire_rate_Nms_per_rad": round(float(wire[g][0]), 5),
                                "amplitude_rad": round(tr.amplitude, 5), "latency_s": round(replay.host_latency_s, 5)}
            if g in rings:
                out[f"sway {g}"]["ring_damping_Nms_per_rad"] = round(rings[g], 5)
    # What the replay on the values found gives, against the wire: a figure the model cannot
    # give (friction pinned at a bound, a rate it cannot reach) is not a damping found.
    for g, tr in sways.items():
        rate, fric = _group_figure(tr, *replay.run(tr)[:2], idx[g], hz)
        e = out[f"sway {g}"]
        e["replay_rate_Nms_per_rad"], e["replay_friction_Nm"] = round(float(rate), 5), round(float(fric), 5)
        e["wire_friction_Nm"] = round(float(wire[g][1]), 5)
        e["own_share"] = round(e["sensitivity"] * damping[g] / max(abs(float(wire[g][0])), 1e-9), 3)
        e["matched"] = float(abs(rate - wire[g][0]) <= RATE_MATCH * abs(wire[g][0])
                             and abs(fric - wire[g][1]) <= FRICTION_MATCH * torque[g])
    for g in sways:  # what the figure does not see stays the model's
        if not identified(out[f"sway {g}"]):
            replay.set_servo(g, stiffness[g], nominal[g].damping_Nms_per_rad, nominal[g].friction_Nm)
    replay.host_latency_s = None
    replay.play[:] = play0
    for name, e in out.items():
        if identified(e):
            log(f"identify: {name}: damping {e['damping_Nms_per_rad']:.3g} N*m*s/rad, friction {e['friction_Nm']:.3g} N*m")
        elif e["own_share"] < OWN_SHARE_MIN:
            log(f"identify: {name}: its servos make {e['own_share']:.0%} of its sway's rate, the rest its chain's "
                "through the floor; the model's damping and friction stand")
        elif e["sensitivity"] < SENSITIVITY_MIN or e["friction_sensitivity"] < SENSITIVITY_MIN:
            log(f"identify: {name}: its servos do not show in its sway (sensitivity to their damping "
                f"{e['sensitivity']:.2f}, to their friction {e['friction_sensitivity']:.2f}); the model's stand")
        else:
            log(f"identify: {name}: no damping and friction give the replay the wire's sway (rate "
                f"{e['wire_rate_Nms_per_rad']:.3g} against {e['replay_rate_Nms_per_rad']:.3g}, friction "
                f"{e['wire_friction_Nm']:.3g} against {e['replay_friction_Nm']:.3g}); the model's stand")
    return out
