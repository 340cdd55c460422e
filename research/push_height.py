"""Where a push lands changes what standing can take: measured against two models.

    python -m research.push_height [--robots surena_mini,robotis_op3,g1] [--workers 2]
        [--g1-config PATH] [--duration 0.1]

The capture limits of `pushlab limits` are the paper's LIPM: a point mass at the CoM height,
pushed at the CoM. A robot is pushed higher (at its torso: 1.2-1.5 times the CoM height on
the three robots here), and a body that tips over its foot's edge as one piece turns about
that edge with its inertia about it, I_p = I_c + m z_c^2, not m z_c^2. For a push F over T at
height h, with the CoP at the edge (distance e from the CoM) and the body stiff:

    I_p theta'' = m g z_c theta + F h      ->      J_max = (m g e / h) * T / (1 - exp(-w T))

with w = sqrt(m g z_c / I_p), against the LIPM's (m g e / z_c) * T / (1 - exp(-omega T)).
Pushed at its CoM's height, a stiff body takes a little more than the LIPM says (it tips more
slowly); pushed higher, less, by about k z_c / h with k = sqrt(I_p / (m z_c^2)).

`pushlab limits` prints the stiff body's figure beside the LIPM's (its ``stiff`` column).
This measures the largest impulse each robot recovers (bisected, `app.lab.envelope`), with
its own gains and with the ankles alone, pushed at the torso (its configured point) and
lower, and prints both models beside it. ``--g1-config`` is a `pushlab robot init` draft of
../shared/robots/unitree_g1/scene.xml (none is kept here: the G1 is the robot nobody
configured).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from app.lab.envelope import EnvelopeJob, largest_recovered
from controller.config import RobotConfig
from controller.limits import capture_limits
from controller.model import RobotModel
from robots import load_robot_config, resolve_robot

OP3_MODEL = os.environ.get("PUSHLAB_OP3_MODEL", "../shared/robots/robotis_op3/scene.xml")


def models(config: RobotConfig, duration: float) -> tuple[float, float, dict[tuple[str, float], dict[str, float]]]:
    """The push's height and the CoM's, and per (strategies, direction) the LIPM's limit and the
    stiff body's (`controller.limits.stiff_body_factor`), at the configuration's push point."""
    lim = capture_limits(config, RobotModel(config), duration_s=duration)
    out = {}
    for dl in lim.directions:
        factor = dl.stiff_body_Ns / dl.ankle_hip_arm_Ns
        for name, lipm in (("ankle", dl.ankle_Ns), ("paper", dl.ankle_hip_arm_Ns)):
            out[(name, dl.direction_deg)] = {"lipm": lipm, "stiff": lipm * factor}
    return lim.push_height_m, lim.com_height_m, out


def _measure(job: EnvelopeJob) -> float:
    return largest_recovered(job)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", default="surena_mini,robotis_op3,g1")
    ap.add_argument("--g1-config", default="g1/robot.toml", help="the README's `pushlab robot init` of the G1")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    configs: list[tuple[str, RobotConfig, list[tuple[str, str | None]]]] = []
    for name in args.robots.split(","):
        if name == "g1":
            cfg = load_robot_config(Path(args.g1_config))
            lower = [("pelvis", None)]
        elif name == "robotis_op3":
            cfg = resolve_robot(name, model=Path(OP3_MODEL))
            lower = [("body_link", None)]
        else:
            cfg = resolve_robot(name)
            lower = [("pelvis", None)]
        configs.append((name, cfg, [(cfg.push_body, "configured"), *lower]))
    jobs, keys = [], []
    for name, cfg, points in configs:
        for v, (body, point) in enumerate(points):
            c = cfg if point == "configured" else dataclasses.replace(cfg, push_body=body, push_point=None, push_site=None)
            for sset in ("ankle+hip+arm", "ankle"):
                for deg in (0.0, 90.0, 180.0):
                    jobs.append(EnvelopeJob(c, sset, deg, args.duration, 0.05, None, 3.0))
                    keys.append((name, v, sset, deg))
    with ProcessPoolExecutor(args.workers) as pool:
        found = dict(zip(keys, pool.map(_measure, jobs), strict=True))
    print(f"{args.duration} s pushes; largest recovered [N*s] and the two models' limits (LIPM | stiff body)")
    for name, cfg, points in configs:
        for v, (body, point) in enumerate(points):
            c = cfg if point == "configured" else dataclasses.replace(cfg, push_body=body, push_point=None, push_site=None)
            h, z_c, mod = models(c, args.duration)
            print(f"{name}, pushed at {body} (h = {h:.3f} m = {h / z_c:.2f} z_c)")
            for sset, key in (("ankle+hip+arm", "paper"), ("ankle", "ankle")):
                for deg in (0.0, 90.0, 180.0):
                    got, m = found[(name, v, sset, deg)], mod[(key, deg)]
                    print(f"  {sset:14s} {deg:5.0f} deg  measured {got:6.2f}   LIPM {m['lipm']:6.2f} ({got / m['lipm']:.2f})"
                          f"   stiff {m['stiff']:6.2f} ({got / m['stiff']:.2f})")


if __name__ == "__main__":
    main()
