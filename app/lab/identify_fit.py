"""The simulation's plant fitted to an identification recording (:mod:`app.lab.identify`).

What each number comes from:

* a group's servo stiffness and its gears' backlash: its step experiment's present current,
  which a position servo makes proportional to (goal - position) less half its play in the
  direction it last moved (a linear least squares over the readings whose goal has been in
  effect for two ticks, so that the bus's timing drops out); without current, the stiffness
  is fitted to the step's trajectory instead;
* a group's damping and Coulomb friction: its sway, at two amplitudes, against a replay, with
  the goals' latency from the free joints' rings after their steps (:mod:`app.lab.identify_damping`);
  a group whose sway does not show its own servos (an ankle that sways the whole robot) keeps
  the model's, and the result names it;
* without a sway (``sway_cycles = 0``), an effective damping per group: the step's joint
  trajectories (relative to where they stood before the step, so that zero offsets drop out)
  against a replay in the robot's MuJoCo model (the same goals at the same times, from the same
  standing start, each applied the measured goal-to-servo latency after the reading it
  followed), by Levenberg-Marquardt. It lumps in the friction and play the replay lacks (1-3x
  the plant's damping on the virtual robot): it is reported with its replay error, and the
  plant keeps the model's;
* the torso's mass: the hip pitch torque (present current) in phase with a slow lean, against
  the same in the replay at two masses (the torque is affine in the mass), the replay on the
  servos just fitted; the lock-in leaves out an offset and a drift (zero offsets, a CoM
  offset, a joint settling) and what follows the lean's rate (the gears' friction and play),
  and the legs' dither keeps their friction from stiffening them (which the replay, at the
  model's friction, would not share);
* the IMU board's mounting tilt, and the torso's CoM offset across the axis of a joint of the
  IMU's own body (a waist yaw): from the gyro in that joint's steps and slow turn, against their
  replays (:mod:`app.lab.identify_imu`);
* the gyro's bias: its mean while the robot stood still; the bus's response delay: the median
  single-read round trip less the bytes' time at the baud rate; the command latency (what the
  simulation applies of the bus's timing): the median, over the experiments' ticks, of the
  backend's time from a reading's start to its goals sent.

Not identified here (the plant keeps the model's values, and the result lists them): the
damping and friction of a group its sway does not show, deadband, torque limits, the IMU's
latency, joint zero offsets and reversed joints (calibration's), the torso's CoM offset along
the turning axis's other direction; and the IMU's tilt where its body has no joint of its own
(an IMU on the floating base).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from app.lab.identify import Excitation
from app.lab.identify_damping import fit_damping
from app.lab.identify_damping import identified as damping_found
from app.lab.identify_imu import fit_imu
from app.lab.replay import Replay
from app.lab.trace import Recording, Trace
from backends.plant import Plant, ServoPlant, nominal_plant
from controller.config import RobotConfig
from controller.model import load_mj_model
from controller.stepping.reach import leg_chains

NOT_IDENTIFIED = ("servo.*.damping_Nms_per_rad", "servo.*.friction_Nm", "servo.*.deadband_rad", "servo.*.torque_limit_Nm",
                  "imu.tilt_bias_rad", "imu.noise_scale", "imu.latency_s", "joints", "torso.com_offset_m")
FACTOR_BOUNDS = (0.3, 3.0)
"""Each fitted factor stays within these multiples of the model's value."""


def levenberg_marquardt(residual: Callable[[np.ndarray], np.ndarray], p0: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray, iterations: int = 8, h: float = 0.02) -> tuple[np.ndarray, float]:
    """Least squares of ``residual`` over ``p`` within [lo, hi] (forward-difference Jacobian)."""
    p = np.clip(p0, lo, hi)
    r = residual(p)
    cost, lam = float(r @ r), 1e-2
    for _ in range(iterations):
        jac = np.column_stack([(residual(np.clip(p + h * e, lo, hi)) - r) / h for e in np.eye(len(p))])
        a, g = jac.T @ jac, jac.T @ r
        while True:
            step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g)
            trial = np.clip(p + step, lo, hi)
            rt = residual(trial)
            ct = float(rt @ rt)
            if ct < cost:
                p, r, cost, lam = trial, rt, ct, max(lam / 3, 1e-6)
                break
            lam *= 4
            if lam > 1e4:
                return p, cost
        if np.max(np.abs(step)) < 5e-3:  # half a per cent
            break
    return p, cost


@dataclass
class Fit:
    """What identification found: the plant, and how well each experiment's replay matched."""

    plant: Plant
    errors: dict[str, dict[str, float]]
    """Per experiment: its fitted values and the replay's error."""
    identified: list[str]
    not_identified: tuple[str, ...] = NOT_IDENTIFIED

    def report(self) -> dict:
        """How the plant was found, as its plant file carries it (:func:`backends.plant.fit_report`)."""
        return {"identified": list(self.identified), "not_identified": list(self.not_identified), "fit": self.errors}

    def to_dict(self) -> dict:
        return {"plant": self.plant.to_dict(), **self.report()}


def _relative(q: np.ndarray, t: np.ndarray, before_s: float) -> np.ndarray:
    """Positions less their mean before the first step (``t < before_s``)."""
    return q - q[t < before_s].mean(axis=0)


def _moves(goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per reading: the direction the goal last moved (+1, -1; 0 before any move), and how many
    readings ago it last changed (large before any change)."""
    n = len(goal)
    direction, since = np.zeros(n), np.full(n, 10**6)
    last_dir, last_k = 0.0, -(10**6)
    for k in range(1, n):
        d = goal[k - 1] - (goal[k - 2] if k >= 2 else goal[0])
        if abs(d) > 1e-9:
            last_dir, last_k = float(np.sign(d)), k - 1
        direction[k], since[k] = last_dir, k - last_k
    return direction, since


def stiffness_from_current(trace: Trace, idx: np.ndarray) -> tuple[float, float] | None:
    """The servos' stiffness [N*m/rad] and backlash [rad] from their present current: a
    position servo's torque is its stiffness times (goal - position), less half its gears'
    play in the direction it last moved. Only readings with the goal unchanged for the two
    before it count, so that when the bus delivered the goal does not matter. None without
    current."""
    rows, ys = [], []
    for n, j in enumerate(idx):
        tau = trace.torque[:, j]
        if not np.all(np.isfinite(tau)):
            return None
        if trace.held is not None and np.all(np.isfinite(trace.held[:, j])):
            # The goal the servo held at each reading (read back); not the reading it changed at.
            goal = trace.held[:, j]
            # _moves looks at the change before each entry: shifted by one, entry k is "held[k]
            # differs from held[k-1]" (since 1), so since >= 2 keeps goals held at two readings.
            direction, since = _moves(np.append(goal, goal[-1]))
            direction, since = direction[1:], since[1:]
            # held 10 ms of the servo's own time: on a starved bus (or a virtual robot starved
            # of CPU) a goal can sit in the register for readings before the servo acts on it
            changed = np.maximum(np.arange(len(goal)) - since + 1, 0)
            in_effect = trace.t - trace.t[np.minimum(changed, len(goal) - 1)] >= 0.010
            e = goal[1:] - trace.q[1:, j]
            use = ((since >= 2) & in_effect)[1:]
        else:
            direction, since = _moves(trace.goal[:, j])
            e = trace.goal[:-1, j] - trace.q[1:, j]  # the goal in effect at each reading: the one sent before it
            use = (since >= 2)[1:]
        one = np.zeros((use.sum(), len(idx)))
        one[:, n] = 1.0
        rows.append(np.column_stack([e[use], direction[1:][use], one]))
        ys.append(tau[1:][use])
    a, y = np.vstack(rows), np.concatenate(ys)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    k = float(coef[0])
    return (k, max(0.0, -2.0 * float(coef[1]) / k)) if k > 0 else None


def goal_latency(rec: Recording, threshold_Nm: float = 0.2) -> float | None:
    """From a goal sent to the servos acting on it [s]: at each step, the first reading whose
    current moved by ``threshold_Nm``, less half a tick; the median over every step."""
    out = []
    for name, trace in rec.traces.items():
        if not name.startswith("step ") or not np.all(np.isfinite(trace.torque)):
            continue
        changes = np.flatnonzero(np.any(np.abs(np.diff(trace.goal, axis=0)) > 1e-9, axis=1))  # sent after reading c
        for c in changes:
            moved = np.flatnonzero(np.any(np.abs(trace.torque[c + 1:c + 8] - trace.torque[c]) > threshold_Nm, axis=1))
            if moved.size:
                k = c + 1 + int(moved[0])
                out.append(0.5 * (trace.t[k - 1] + trace.t[k]) - trace.t[c])
    return float(np.median(out)) if out else None


def fit_servos(rec: Recording, replay: Replay, log: Callable[[str], None] = lambda s: None,
               effective: set[str] | None = None) -> dict[str, dict[str, float]]:
    """Each group's stiffness (from its current, else with the damping from its trajectory) and
    damping (from its trajectory) from its step experiment (see the module's docstring); the
    effective damping only for the groups in ``effective`` (every group: None)."""
    nominal = replay.plant
    hold = rec.excitation.hold_s
    errors: dict[str, dict[str, float]] = {}
    lo_f, hi_f = (math.log(b) for b in FACTOR_BOUNDS)
    for name, trace in rec.traces.items():
        g = trace.group
        if not name.startswith("step ") or g is None:
            continue
        idx = replay.joints_of(g)
        step = trace.amplitude
        k0, d0 = nominal.servo[g].stiffness_Nm_per_rad, nominal.servo[g].damping_Nms_per_rad
        wire = _relative(trace.q, trace.t, 0.9 * hold)[:, idx]
        measured = stiffness_from_current(trace, idx)
        fit_k, fit_d = measured is None, d0 > 0 and (effective is None or g in effective or measured is None)

        def residual(p: np.ndarray, g: str = g, idx: np.ndarray = idx, wire: np.ndarray = wire,
                     trace: Trace = trace, k0: float = k0, d0: float = d0, step: float = step,
                     k_fixed: float | None = None if measured is None else measured[0],
                     fit_d: bool = fit_d) -> np.ndarray:
            k = k0 * math.exp(p[0]) if k_fixed is None else k_fixed
            d = d0 * math.exp(p[-1]) if fit_d else d0
            replay.set_servo(g, k, d)
            q, _, _ = replay.run(trace)
            return ((_relative(q, trace.t, 0.9 * hold)[:, idx] - wire) / step).ravel()

        n = int(fit_k) + int(fit_d)
        if n:
            p, cost = levenberg_marquardt(residual, np.zeros(n), np.full(n, lo_f), np.full(n, hi_f))
        else:
            p = np.zeros(0)
            r = residual(p)
            cost = float(r @ r)
        k = k0 * math.exp(p[0]) if fit_k else measured[0]  # type: ignore[index]
        d = d0 * math.exp(p[-1]) if fit_d else d0
        replay.set_servo(g, k, d)
        rms = math.sqrt(cost / wire.size) * step
        errors[name] = {"stiffness_Nm_per_rad": round(k, 4), "rms_error_deg": round(math.degrees(rms), 4),
                        "relative_error": round(rms / step, 4)}
        if fit_d:
            errors[name]["effective_damping_Nms_per_rad"] = round(d, 5)
        if measured is not None:
            errors[name]["backlash_rad"] = round(measured[1], 6)
        log(f"identify: {name}: stiffness {k:.3g} N*m/rad ({k / k0:.2f} of the model's)"
            + (f", effective damping {d:.3g} N*m*s/rad ({d / d0 if d0 else 1:.2f})" if fit_d else "")
            + f", replay error {math.degrees(rms):.3f} deg rms")
    return errors


def fit_torso_mass(trace: Trace, replay: Replay, hips: np.ndarray, signs: np.ndarray, ex: Excitation
                   ) -> tuple[float, float] | None:
    """The torso's mass [kg] and the fit's rms torque error [N*m] from the lean experiment, or
    None without present current (see the module's docstring)."""
    if not trace.marks or not np.all(np.isfinite(trace.torque[:, hips])) or replay.plant.torso_mass_kg is None:
        return None
    clock = trace.t_host if trace.t_host is not None else trace.t  # the plan's clock, which the marks are on
    inside = (clock >= trace.marks[0][0]) & (clock < trace.marks[0][1])
    t = clock[inside]
    phase = 2.0 * math.pi * ex.lean_hz * t
    # The lean's sine, beside what is not the torso's weight: an offset and a drift (zero
    # offsets, a CoM off the model's, a knee settling), and the part in phase with the lean's
    # rate (the gears' friction and play, the servos' damping).
    basis = np.column_stack([np.sin(phase), np.ones_like(t), t - t.mean(), np.cos(phase)])

    def hip_torque(tau: np.ndarray) -> np.ndarray:
        return (tau[inside][:, hips] * signs).sum(axis=1)

    def in_phase(y: np.ndarray) -> float:
        return float(np.linalg.lstsq(basis, y, rcond=None)[0][0])

    wire = hip_torque(trace.torque)
    m0 = replay.plant.torso_mass_kg
    sims = []
    for mass in (m0, 1.25 * m0):
        replay.set_torso_mass(mass)
        sims.append(hip_torque(replay.run(trace)[1]))
    slope = (in_phase(sims[1]) - in_phase(sims[0])) / (0.25 * m0)
    mass = m0 + (in_phase(wire) - in_phase(sims[0])) / slope
    replay.set_torso_mass(mass)
    miss = wire - (sims[0] + (mass - m0) / (0.25 * m0) * (sims[1] - sims[0]))
    miss -= basis[:, 1:3] @ np.linalg.lstsq(basis[:, 1:3], miss, rcond=None)[0]  # less its offset and drift
    ticks = max(1, round(1.0 / (ex.dither_hz * float(np.median(np.diff(t))))))
    miss = np.convolve(miss, np.ones(ticks) / ticks, mode="valid")  # averaged over the dither's period
    return mass, float(np.sqrt(np.mean(miss ** 2)))


def fit(rec: Recording, config: RobotConfig, *, baudrate: int | None = None,
        log: Callable[[str], None] = lambda s: None) -> Fit:
    """The plant the recording shows (see the module's docstring)."""
    model = load_mj_model(config)
    nominal = nominal_plant(config, model)
    replay = Replay(config, nominal)
    identified: list[str] = []
    errors: dict[str, dict[str, float]] = {}
    torso_mass = nominal.torso_mass_kg
    latency = goal_latency(rec)
    if latency is not None:
        replay.latency_s = min(latency, 0.9 * rec.control_period_s)
        errors["latency"] = {"goal_to_servo_s": round(latency, 5)}
    # The servos' stiffness and play from the steps, then their damping and friction from the
    # sways (the effective damping of the steps' trajectories only where there is no sway).
    swayed = {n[5:] for n in rec.traces if n.startswith("sway ")}
    errors.update(fit_servos(rec, replay, log=log, effective=set(nominal.servo) - swayed))
    steps = {n[5:]: e for n, e in errors.items() if n.startswith("step ")}
    in_legs = {j for chain in leg_chains(replay.rm) for j in chain}
    free = {g for g in nominal.servo if not any(replay.groups[j] == g for j in in_legs)}
    damped = fit_damping(rec, replay, {g: e["stiffness_Nm_per_rad"] for g, e in steps.items()},
                         {g: e.get("backlash_rad", 0.0) for g, e in steps.items()}, free, log=log)
    errors.update(damped)
    # The mass after the servos: the lean tilts a robot on soft ankles and knees further, and
    # the hip torque it takes follows the torso's tilt, so the replay leans on the fitted servos.
    lean = rec.traces.get("lean")
    if lean is not None:
        hips_names = next((g for g in config.groups if g.key == "sagittal.hip"), None)
        if hips_names is not None:
            hips = np.array([config.joints.index(j) for j in hips_names.joints])
            found = fit_torso_mass(lean, replay, hips, np.array([float(s) for s in hips_names.signs]),
                                   rec.excitation)
            if found is not None:
                torso_mass = found[0]
                identified.append("torso.mass_kg")
                errors["lean"] = {"torso_mass_kg": round(found[0], 4), "rms_error_Nm": round(found[1], 5)}
                log(f"identify: torso mass {found[0]:.3f} kg ({found[0] / nominal.torso_mass_kg:.2f} of the "
                    f"model's), error {found[1]:.4f} N*m rms" if nominal.torso_mass_kg else "")
    servo = dict(nominal.servo)
    for name, e in errors.items():
        if name.startswith("step "):
            g = name[5:]
            # The damping fitted is an effective one: the replay has no Coulomb friction or
            # backlash, and lumps them into it (1-3x the plant's, measured): reported, not kept.
            servo[g] = replace(servo[g], stiffness_Nm_per_rad=e["stiffness_Nm_per_rad"],
                               backlash_rad=e.get("backlash_rad", servo[g].backlash_rad))
    if any(n.startswith("step ") for n in errors):
        identified.append("servo.*.stiffness_Nm_per_rad")
        if any("backlash_rad" in e for e in errors.values()):
            identified.append("servo.*.backlash_rad")
    seen = {n[5:]: e for n, e in damped.items() if damping_found(e)}
    for g, e in seen.items():
        servo[g] = replace(servo[g], damping_Nms_per_rad=e["damping_Nms_per_rad"], friction_Nm=e["friction_Nm"])
    unseen = [g for g in nominal.servo if g not in seen]
    if seen:
        identified += ["servo.*.damping_Nms_per_rad", "servo.*.friction_Nm"]
    gyro_bias = (0.0, 0.0, 0.0)
    still = rec.traces.get("still")
    if still is not None:
        gyro_bias = tuple(float(v) for v in still.gyro.mean(axis=0))  # type: ignore[assignment]
        identified.append("imu.gyro_bias_rad_s")
        errors["still"] = {"gyro_std_rad_s": round(float(still.gyro.std(axis=0).max()), 6)}
    tilt, com = (0.0, 0.0), (0.0, 0.0, 0.0)
    imu = fit_imu(rec, replay, np.asarray(gyro_bias)) if still is not None else None
    if imu is not None:
        errors["imu"] = {"tilt_roll_rad": round(imu.tilt_rad[0], 6), "tilt_pitch_rad": round(imu.tilt_rad[1], 6),
                         "tilt_sigma_rad": round(float(imu.sigma[:2].max()), 6), "com_x_m": round(imu.com_m[0], 5),
                         "com_y_m": round(imu.com_m[1], 5), "com_x_sigma_m": round(float(imu.sigma[2]), 5),
                         "com_y_sigma_m": round(float(imu.sigma[3]), 5), "ratio_rms_error": round(imu.residual, 6)}
        if imu.tilt_determined:
            tilt = imu.tilt_rad
            identified.append("imu.tilt_bias_rad")
        determined = imu.com_determined()
        com = (*(v if ok else 0.0 for v, ok in zip(imu.com_m, determined, strict=True)), 0.0)  # type: ignore[assignment]
        if any(determined):
            identified.append("torso.com_offset_m" + ("" if all(determined) else "[" + "xy"[determined.index(True)] + "]"))
        log(f"identify: IMU tilt roll {math.degrees(imu.tilt_rad[0]):+.2f}, pitch {math.degrees(imu.tilt_rad[1]):+.2f} "
            f"deg (sd {math.degrees(float(imu.sigma[:2].max())):.2f}); torso CoM {imu.com_m[0] * 1e3:+.1f}, "
            f"{imu.com_m[1] * 1e3:+.1f} mm (sd {imu.sigma[2] * 1e3:.1f}, {imu.sigma[3] * 1e3:.1f})")
    delay = 0.0
    if rec.round_trip_s:
        wire_s = (14 + 15) * 10 / baudrate if baudrate else 0.0  # a 4-byte read's two packets
        delay = max(0.0, float(np.median(rec.round_trip_s)) - wire_s)
        identified.append("bus.response_delay_s")
        errors["bus"] = {"round_trip_median_s": round(float(np.median(rec.round_trip_s)), 6),
                         "round_trip_max_s": round(float(np.max(rec.round_trip_s)), 6)}
    command_latency = 0.0
    if rec.command_latency_s:
        # From a reading's start to its goals sent; a servo's own sampling and control come on top.
        command_latency = float(np.median(rec.command_latency_s))
        identified.append("bus.command_latency_s")
        errors["bus"] = {**errors.get("bus", {}), "command_latency_median_s": round(command_latency, 6),
                         "command_latency_p99_s": round(float(np.percentile(rec.command_latency_s, 99)), 6)}
    plant = Plant(servo={g: ServoPlant(**vars(s)) for g, s in servo.items()}, response_delay_s=delay,
                  command_latency_s=command_latency, gyro_bias_rad_s=gyro_bias, tilt_bias_rad=tilt,
                  torso_mass_kg=torso_mass, torso_com_offset_m=com, source=f"identified on {rec.robot}")
    # A value found in part (the CoM across the turning axis only) stays listed as not identified too.
    # A group whose damping the sway did not see keeps the model's, and is named.
    missing = [n for n in NOT_IDENTIFIED if n not in identified]
    if seen:
        missing += [f"servo.{g}.{k}" for g in unseen for k in ("damping_Nms_per_rad", "friction_Nm")]
    return Fit(plant=plant, errors=errors, identified=identified, not_identified=tuple(missing))
