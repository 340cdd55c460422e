"""``pushlab bench sim``: the headless push test's throughput against raw ``mj_step`` on the
same model (the perfect simulation, and realism on as the tuner runs it), and the step costs."""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import mujoco
import numpy as np

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from backends.mujoco_backend import MuJoCoBackend, Realism
from controller.balance import BalanceController
from controller.config import RobotConfig


def bench_sim(config: RobotConfig, *, seconds: float = 20.0, rounds: int = 3) -> dict:
    """Headless push-test throughput against raw ``mj_step`` on the same model, and step costs.

    All in this process, in ``rounds`` alternating rounds (raw physics standing, the push test,
    the step costs in a closed loop with the same push, and ``mj_step`` alone replaying that
    loop's controls and push; ``seconds`` split between the rounds) so that a slow moment of a
    shared machine lands on both sides of a ratio; the medians over the rounds are reported.
    """
    per_round = seconds / rounds
    # The first push test of a process loads the compiled loop and kernels (numba's cache; the
    # first ever run compiles them): timed apart, not in the rounds.
    t0 = time.perf_counter()
    run_push_test(config, PushTestSpec(push=PushRequest(impulse=1.0), seconds=1.0))
    first_s = time.perf_counter() - t0
    backend = MuJoCoBackend(config)
    m, d = backend.model, backend.data
    ctrl = BalanceController(config, robot_model=backend.rm)
    stepping = None if config.stepping is None else BalanceController(
        config, robot_model=backend.rm, strategies="ankle,hip,arm,step")
    raw_rates, test_rates, replay_rates, step_us, est_us, stepping_us = [], [], [], [], [], []
    realism_rates: list[float] = []
    for _ in range(rounds):
        # (a) raw physics: the same compiled model, standing, mj_step only.
        backend.reset()
        n_steps = int(per_round / m.opt.timestep)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
        raw_rates.append(n_steps * m.opt.timestep / (time.perf_counter() - t0))
        # (a) the full headless push test: controller, estimator, backend, ground truth, scoring.
        push = PushRequest(impulse=1.0)
        spec = PushTestSpec(push=push, seconds=per_round)
        t0 = time.perf_counter()
        run_push_test(config, spec)
        test_rates.append(per_round / (time.perf_counter() - t0))
        # (a) the same with realism on, as the tuner runs its push tests.
        t0 = time.perf_counter()
        run_push_test(config, replace(spec, realism=Realism.typical(seed=len(realism_rates))))
        realism_rates.append(per_round / (time.perf_counter() - t0))
        # (b) the controller's step (estimator included), in the loop with the physics, with
        # the push test's push; the controls it sent are kept for the replay below.
        obs = backend.reset()
        ctrl.reset(obs.q)
        n_ticks = int(per_round / config.control_period_s)
        push_tick = round(spec.settle_s / config.control_period_s)
        sent = np.empty((n_ticks, m.nu))
        for k in range(n_ticks):
            if k == push_tick:
                backend.push(push)
            t0 = time.perf_counter()
            out = ctrl.step(obs)
            step_us.append((time.perf_counter() - t0) * 1e6)
            obs = backend.step(out.command)
            sent[k] = d.ctrl
        est = ctrl.estimator
        for _ in range(n_ticks):
            t0 = time.perf_counter()
            est.update(obs)
            est_us.append((time.perf_counter() - t0) * 1e6)
        # (a) the same motion as physics alone: those controls and that push replayed with
        # mj_step only (a moving, pushed robot costs the solver more than a standing one).
        backend.reset()
        t0 = time.perf_counter()
        for k in range(n_ticks):
            if k == push_tick:
                backend.push(push)
            d.ctrl[:] = sent[k]
            if backend._push_steps_left > 0 or backend._wrench_on:
                for _ in range(backend.n_substeps):
                    backend._apply_push()
                    mujoco.mj_step(m, d)
            else:
                mujoco.mj_step(m, d, backend.n_substeps)
        replay_rates.append(n_ticks * config.control_period_s / (time.perf_counter() - t0))
        # (c) the controller's step while the stepping strategy steps and then balances on the
        # new feet (a 0.1 s, 1.9 N*s push forward, which both shipped robots step for).
        if stepping is not None:
            obs = backend.reset()
            stepping.reset(obs.q)
            for k in range(max(n_ticks, 300)):
                if k == push_tick:
                    backend.push(PushRequest(impulse=1.9, duration=0.1))
                t0 = time.perf_counter()
                out = stepping.step(obs)
                dt_us = (time.perf_counter() - t0) * 1e6
                if stepping.stepper is not None and stepping.stepper.phase != "idle":
                    stepping_us.append(dt_us)
                obs = backend.step(out.command)
    ratios = [t / r for t, r in zip(test_rates, raw_rates, strict=True)]
    raw = statistics.median(raw_rates)
    return {
        "robot": config.name, "simulated_seconds": seconds, "rounds": rounds,
        "raw_mj_step_sim_s_per_wall_s": round(raw, 2),
        "push_test_sim_s_per_wall_s": round(statistics.median(test_rates), 2),
        "throughput_ratio": round(statistics.median(ratios), 3),
        "throughput_ratio_per_round": [round(x, 3) for x in ratios],
        "push_test_realism_sim_s_per_wall_s": round(statistics.median(realism_rates), 2),
        "throughput_ratio_realism": round(statistics.median(
            [t / r for t, r in zip(realism_rates, raw_rates, strict=True)]), 3),
        "first_push_test_in_process_s": round(first_s, 3),
        "replay_mj_step_sim_s_per_wall_s": round(statistics.median(replay_rates), 2),
        "throughput_ratio_vs_replay": round(statistics.median(
            [t / r for t, r in zip(test_rates, replay_rates, strict=True)]), 3),
        "physics_per_control_tick_us": round(1e6 * config.control_period_s / raw, 1),
        "controller_step_p50_us": round(float(np.percentile(step_us, 50)), 1),
        "controller_step_p99_us": round(float(np.percentile(step_us, 99)), 1),
        "estimator_p50_us": round(float(np.percentile(est_us, 50)), 1),
        "estimator_p99_us": round(float(np.percentile(est_us, 99)), 1),
        **({} if not stepping_us else {
            "stepping_controller_step_p50_us": round(float(np.percentile(stepping_us, 50)), 1),
            "stepping_controller_step_p99_us": round(float(np.percentile(stepping_us, 99)), 1),
            "stepping_over_plain_p50": round(float(np.percentile(stepping_us, 50) / np.percentile(step_us, 50)), 1),
        }),
    }


def format_sim(r: dict) -> str:
    return "\n".join([
        f"{r['robot']}: headless push test {r['push_test_sim_s_per_wall_s']} sim s/wall s, raw mj_step "
        f"{r['raw_mj_step_sim_s_per_wall_s']} sim s/wall s -> ratio {r['throughput_ratio']}",
        f"  with realism on, as pushlab tune runs them: {r['push_test_realism_sim_s_per_wall_s']} sim s/wall s "
        f"-> ratio {r['throughput_ratio_realism']}",
        f"  against mj_step replaying the same push and controls ({r['replay_mj_step_sim_s_per_wall_s']} sim s/wall s): "
        f"ratio {r['throughput_ratio_vs_replay']}",
        f"  the first push test of a process (1 s, loading the compiled code): {r['first_push_test_in_process_s']} s",
        f"  physics per 10 ms tick {r['physics_per_control_tick_us']} us; controller step (with estimator) "
        f"p50 {r['controller_step_p50_us']} us, p99 {r['controller_step_p99_us']} us; estimator p50 "
        f"{r['estimator_p50_us']} us, p99 {r['estimator_p99_us']} us",
        *([] if "stepping_controller_step_p50_us" not in r else [
            f"  controller step while stepping (swing, landing, balancing on the new feet) p50 "
            f"{r['stepping_controller_step_p50_us']} us, p99 {r['stepping_controller_step_p99_us']} us "
            f"({r['stepping_over_plain_p50']}x the plain step's p50)"]),
    ])
