"""Can a step save the robot at all? The stepper with its trigger forced at push onset.

The stepping strategy's trigger waits for the CP to leave the 0-step capture region. This
experiment removes that wait: the step starts 1 or 4 ticks after the push begins, with or
without a weight shift first, to a fixed target or the planned one. If no variant recovers,
the limit is the robot (servo torque, nominal pose), not the trigger.

    python examples/stepping_oracle.py [--impulses 1.8,2.0,2.2] [--knee 0.6] [--lift 0.08 --swing 0.3]
    python examples/stepping_oracle.py --trace --impulses 2.0 --lift 0.08 --swing 0.3

``--knee`` stands the robot on more bent legs (knee at that angle, hip and ankle pitch at
minus half of it) to see whether reach is what is missing.

Prints, per variant, whether the robot stood or when it fell, how high the swing foot got
above the stance foot, and where it landed. ``--trace`` instead follows one step (started at
once, no weight shift, planned target) every 30 ms: the floor's normal force on each foot
(MuJoCo's contact sensors), the pelvis pitch, the true CP, the swing sole and the hip pitch
tracking error.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backends.base import PushRequest  # noqa: E402
from backends.mujoco_backend import MuJoCoBackend  # noqa: E402
from controller.balance import BalanceController  # noqa: E402
from robots import resolve_robot  # noqa: E402


def _stand(config, shift_s: float):  # noqa: ANN001, ANN202
    """A standing robot with the stepping strategy on (and this weight shift before a step)."""
    config = dataclasses.replace(config, stepping=dataclasses.replace(config.stepping, shift_s=shift_s))
    backend = MuJoCoBackend(config)
    obs = backend.reset()
    ctrl = BalanceController(config, robot_model=backend.rm, strategies="ankle,hip,arm,step")
    ctrl.reset(obs.q)
    return config, backend, ctrl, obs


def _force_one_step(stepper, k: int, trigger_tick: int, planned_trigger) -> None:  # noqa: ANN001
    """The stepper's trigger for tick ``k``: a step at ``trigger_tick``, no other for 0.6 s,
    then the planned trigger again."""
    if trigger_tick <= k < trigger_tick + 2:
        stepper.outside_region = lambda cp, polygon: 1.0  # step now
    elif k < trigger_tick + 60:
        stepper.outside_region = lambda cp, polygon: -1.0  # and only this one step
    else:
        stepper.outside_region = planned_trigger


def run(config, impulse: float, *, shift_s: float, target_dx: float | None, trigger_tick: int,  # noqa: ANN001
        push_tick: int = 100, ticks: int = 400) -> str:
    config, backend, ctrl, obs = _stand(config, shift_s)
    stepper = ctrl.stepper
    if target_dx is not None:
        stepper._plan_target = lambda est, anchors: anchors[stepper.swing_foot] + np.array([target_dx, 0.0])
    planned_trigger = stepper.outside_region
    sole = backend.rm.sole_geom_ids
    lift, landed = 0.0, None
    for k in range(ticks):
        if k == push_tick:
            backend.push(PushRequest(impulse=impulse, duration=0.1, direction_deg=0.0))
        _force_one_step(stepper, k, trigger_tick, planned_trigger)
        step = ctrl.step(obs)
        obs = backend.step(step.command)
        truth = backend.ground_truth()
        if stepper.phase == "swing":
            f = stepper.swing_foot
            z = backend.data.geom_xpos[sole, 2]
            lift = max(lift, float(z[f] - z[1 - f]))
        if stepper.phase == "landing" and landed is None:
            landed = backend.data.geom_xpos[sole[stepper.swing_foot], :2].round(3).tolist()
        if truth.fallen:
            return f"fell {0.01 * (k - push_tick):.2f} s after the push; lift {1000 * lift:.0f} mm; landed at {landed}"
    return f"STOOD; steps {stepper.steps}; lift {1000 * lift:.0f} mm; landed at {landed}"


def trace(config, impulse: float, push_tick: int = 100) -> None:  # noqa: ANN001
    from backends.mujoco_backend import FOOT_SENSOR

    config, backend, ctrl, obs = _stand(config, 0.0)
    m, d = backend.model, backend.data
    stepper = ctrl.stepper
    planned_trigger = stepper.outside_region
    sole = backend.rm.sole_geom_ids
    force_adr = [int(m.sensor(FOOT_SENSOR.format(f)).adr[0]) + 3 for f in config.foot_bodies]
    for k in range(push_tick + 100):
        if k == push_tick:
            backend.push(PushRequest(impulse=impulse, duration=0.1, direction_deg=0.0))
        _force_one_step(stepper, k, push_tick + 1, planned_trigger)
        step = ctrl.step(obs)
        obs = backend.step(step.command)
        truth = backend.ground_truth()
        if k >= push_tick and (k - push_tick) % 3 == 0:
            f = stepper.swing_foot if stepper.swing_foot is not None else 0
            hip_pitch = stepper.ik.joint_index[f][2]
            pitch = np.degrees(np.arcsin(-d.xmat[backend.rm.root_body][6]))
            print(f"t {0.01 * (k - push_tick):.2f} s  {stepper.phase:7s}  normal force "
                  f"{d.sensordata[force_adr[0]]:5.1f} / {d.sensordata[force_adr[1]]:5.1f} N  pelvis pitch "
                  f"{pitch:5.1f} deg  CP {truth.cp[0]:.3f} m  swing sole x {d.geom_xpos[sole[f], 0]:.3f} "
                  f"z {d.geom_xpos[sole[f], 2]:.3f} m  hip pitch lag "
                  f"{step.command.q_target[hip_pitch] - obs.q[hip_pitch]:+.2f} rad", flush=True)
        if truth.fallen:
            print(f"fell {0.01 * (k - push_tick):.2f} s after the push")
            return
    print("stood")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--impulses", default="1.8,2.0,2.2")
    ap.add_argument("--knee", type=float, default=None, help="nominal knee angle [rad] (surena_mini joint names)")
    ap.add_argument("--lift", type=float, default=None, help="step height [m] (default: the robot's [stepping])")
    ap.add_argument("--swing", type=float, default=None, help="swing time [s] (default: the robot's [stepping])")
    ap.add_argument("--trace", action="store_true", help="follow one step of the first impulse, every 30 ms")
    args = ap.parse_args()
    config = resolve_robot(args.robot)
    changes = {k: v for k, v in (("step_height_m", args.lift), ("swing_time_s", args.swing)) if v is not None}
    if changes:
        config = dataclasses.replace(config, stepping=dataclasses.replace(config.stepping, **changes))
    if args.knee is not None:
        nominal = dict(config.nominal)
        for side in ("l", "r"):
            nominal.update({f"{side}_knee": args.knee, f"{side}_hip_pitch": -args.knee / 2,
                            f"{side}_ankle_pitch": -args.knee / 2})
        config = dataclasses.replace(config, nominal=nominal)
    impulses = [float(x) for x in args.impulses.split(",")]
    if args.trace:
        trace(config, impulses[0])
        return 0
    for impulse in impulses:
        for shift_s, target_dx, trigger in itertools.product((0.0, 0.1), (0.08, 0.12, None), (101, 104)):
            target = "planned" if target_dx is None else f"{100 * target_dx:.0f} cm ahead"
            print(f"{impulse:.1f} N*s, shift {shift_s:.1f} s, target {target}, step at tick {trigger - 100}: "
                  f"{run(config, impulse, shift_s=shift_s, target_dx=target_dx, trigger_tick=trigger)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
