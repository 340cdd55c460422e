"""The servos' damping and friction from a sway and the steps' rings (app/lab/identify_damping.py).

The whole identification through the wire, against a hidden plant, is tests/test_identify.py's
(slow); here the figure's arithmetic, the sway's plan, and the fit recovering a plant from
traces its own replay made on it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.lab.identify import Excitation
from app.lab.identify_damping import fit_damping, identified, sway_figure, sway_plan
from app.lab.replay import Replay
from app.lab.trace import Recording, Trace
from backends.plant import nominal_plant
from controller.model import load_mj_model


def _trace(name: str, group: str | None, t: np.ndarray, goal: np.ndarray, q: np.ndarray, torque: np.ndarray,
           marks: list[tuple[float, float]], amplitude: float) -> Trace:
    n = len(t)
    return Trace(name=name, group=group, t=t, goal=goal, q=q, torque=torque, gyro=np.zeros((n, 3)),
                 quat=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), marks=marks, t_host=t.copy(), amplitude=amplitude)


def test_the_sway_figure_splits_a_torque_into_its_damping_and_its_friction():
    """A joint swayed at two amplitudes, its torque an inertia, a weight, a damping of 0.37 and
    a Coulomb friction of 0.03 N*m, read at an uneven rate: the figure gives back the damping
    and the friction, and nothing of the inertia or the weight."""
    hz, w = 2.0, 4.0 * math.pi
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.006, 0.014, 900))
    amp = np.where(t < 2.1, 0.06, 0.03)
    q = 0.2 + amp * np.sin(w * t)
    qd, qdd = amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)
    torque = 0.02 * qdd + 0.37 * qd + 0.03 * np.sign(qd) + 1.5 * (q - 0.2) + 0.4
    trace = _trace("sway x", "x", t, q[:, None], q[:, None], torque[:, None], [(0.5, 2.0), (2.5, 4.0)], 0.06)
    slope, friction = sway_figure(trace, trace.q, trace.torque, np.array([0]), hz)
    assert slope[0] == pytest.approx(0.37, rel=0.01)
    assert friction[0] == pytest.approx(0.03, abs=0.002)


def test_the_sways_goals_stay_on_their_grid_and_its_windows_hold_whole_cycles():
    q0 = np.array([0.1, -0.2, 0.3])
    grid = math.radians(0.25)
    plan, seconds, marks = sway_plan(q0, np.array([0, 2]), np.array([1.0, -1.0]), math.radians(4.0), 2.0, 3, 0.5, grid)
    t = np.arange(0.0, seconds, 0.01)
    g = np.array([plan(x) for x in t])
    moved = g - q0
    assert np.allclose(moved[:, 1], 0.0)  # a joint out of the group stays where it is
    assert np.allclose(moved[:, 0], -moved[:, 2])  # each joint with its group's sign
    assert np.allclose(moved / grid, np.round(moved / grid))  # every change one a servo acts on
    (a0, a1), (b0, b1) = marks
    assert a1 - a0 == pytest.approx(1.5) and b1 - b0 == pytest.approx(1.5)  # three cycles at 2 Hz
    first = np.abs(moved[(t >= a0) & (t < a1), 0]).max()
    second = np.abs(moved[(t >= b0) & (t < b1), 0]).max()
    assert first == pytest.approx(math.radians(4.0), abs=grid) and second == pytest.approx(math.radians(2.0), abs=grid)
    assert np.abs(moved[t < 0.05]).max() < 2 * grid and np.abs(moved[-25:]).max() < 2 * grid  # ramped in and out


def test_the_fit_finds_the_damping_and_friction_its_replay_was_given(surena):
    """Steps and sways of two free groups and a leg's, made by the replay on servos 1.3x as
    damped as the model's and twice as rubbing, their goals acting 4 ms after each reading: the
    fit, starting from the model's, finds the goals' latency from the free joints' rings and the
    damping within 5 % and the friction within 0.006 N*m on all three."""
    config = surena
    nominal = nominal_plant(config, load_mj_model(config))
    groups = ("head_pan", "sagittal.elbow", "sagittal.hip")
    hidden = dict(nominal.servo)
    for g in groups:
        s = nominal.servo[g]
        hidden[g] = dataclasses.replace(s, damping_Nms_per_rad=1.3 * s.damping_Nms_per_rad,
                                        friction_Nm=2.0 * s.friction_Nm)
    truth = Replay(config, dataclasses.replace(nominal, servo=hidden))
    truth.latency_s = 0.004
    for g in groups:
        truth.set_servo(g, hidden[g].stiffness_Nm_per_rad, hidden[g].damping_Nms_per_rad, hidden[g].friction_Nm)
    ex = Excitation()
    q0 = truth.rm.q_nominal
    traces: dict[str, Trace] = {}
    t = np.arange(0.0, 2.0, 0.01)
    for g in groups:
        idx = truth.joints_of(g)
        signs = np.ones(len(idx))
        d = math.radians(2.0 if g == "sagittal.hip" else ex.step_deg)
        levels = np.array([0.0, d, 0.0, -d, 0.0])[np.minimum((t / ex.hold_s).astype(int), 4)]
        goal = np.tile(q0, (len(t), 1))
        goal[:, idx] += levels[:, None] * signs
        step = _trace(f"step {g}", g, t, goal, goal, goal, [], d)
        q, tau, _ = truth.run(step)
        traces[step.name] = dataclasses.replace(step, q=q, torque=tau)
        plan, seconds, marks = sway_plan(q0, idx, signs, d, ex.sway_hz, ex.sway_cycles, ex.sway_ratio,
                                         math.radians(ex.sway_grid_deg))
        ts = np.arange(0.0, seconds, 0.01)
        goal = np.array([plan(x) for x in ts])
        sway = _trace(f"sway {g}", g, ts, goal, goal, goal, marks, d)
        q, tau, _ = truth.run(sway)
        traces[sway.name] = dataclasses.replace(sway, q=q, torque=tau)
    rec = Recording(robot=config.name, traces=traces, round_trip_s=[], control_period_s=0.01, excitation=ex,
                    command_latency_s=[0.002])  # the host's count; the fit finds the rest
    replay = Replay(config, nominal)
    out = fit_damping(rec, replay, {g: nominal.servo[g].stiffness_Nm_per_rad for g in groups},
                      {g: 0.0 for g in groups}, free={"head_pan", "sagittal.elbow"}, log=print)
    for g in groups:
        e = out[f"sway {g}"]
        print(g, e)
        assert identified(e), g
        assert e["damping_Nms_per_rad"] == pytest.approx(hidden[g].damping_Nms_per_rad, rel=0.05), g
        assert e["friction_Nm"] == pytest.approx(hidden[g].friction_Nm, abs=0.006), g
        # The replay applies a goal at its next physics step (2 ms): any latency in that step is the same.
        assert e["latency_s"] == pytest.approx(0.004, abs=0.0021)
