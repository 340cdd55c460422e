"""The landing's balance gains with a real robot's imperfections: which ``landing_kp`` /
``landing_kd`` keep a stepped robot standing.

    python -m research.landing_gains [--robot surena_mini] [--gains FILE] [--kp 0.4,0.7,1.0,1.62]
        [--kd 0,0.12] [--impulses 1.5,1.6,...] [--duration 0.1] [--seeds p,0,1,2,3] [--workers 2]

After touch-down the legs keep balancing on the new stance: the CP error moves the pelvis
against it (:func:`controller.stepping.landing.land`, ``landing_kp`` [m/m], ``landing_kd``
[m/(m/s)]). The shipped profiles' values were searched in the perfect simulation. Every push
here runs with the step, forward, in the perfect simulation (``p``) and with
``Realism.typical(seed)`` for each seed (encoders, IMU noise and bias, a tick of latency,
deadband); the table counts the pushes recovered, each row's pushes in the order impulse by
impulse, seed by seed (R: recovered).

Measured 2026-12-24 on surena_mini, 0.1 s pushes 1.5-2.3 N*s, seeds p,0,1,2,3 (45 pushes a
row, 2 min for 8 rows with ``--workers 2``):

* the shipped 1.62 / 0.12: 16 of 45; the perfect simulation recovers 1.5-2.2;
* kd 0: 22 (kp 1.62), 25 (1.0), 26 (0.7), 26 (0.4), 23 (0.2); the perfect simulation's band
  is the same 1.5-2.2 at kp 0.7 and over, 0.55 loses 2.2;
* kd 0.03 costs 0-5 pushes at every kp; 0.12 at kp 1.0 costs 3.

With realism the derivative term acts on a CP rate that carries the IMU's noise and a tick's
latency, and the pelvis shift goes bang-bang between its limits (the CoP from toe to heel of
the new stance), a limit cycle that grows until the robot falls 1-3 s after the landing. At
kp 0.7, kd 0: 0.05 s pushes 1.3-2.5 (seeds p,0,1,2): 10 of 28 against 8; 0.2 s: 16 of 28,
as before; with ``gains-hardware.toml`` over 0.1 s, 22 of 36 against 18.

Not adopted: every setting with kd 0 opens holes in the perfect simulation that the shipped
gains do not have (``pushlab envelope --duration 0.05 --scan 1.2:2.5:0.02``: 1.32 N*s
falls, a push ankle, hip and arms stand, on which the ungated step fires), and the compromise
kp 1.0, kd 0.06 (23 of 45 here, the perfect simulation's scans as before) lets
``tests/test_stepping.py``'s backward step on 5 N*m knees fall 1.7 s after its landing, which
the shipped gains stand. Watched 6 s (``--seconds 6``) and scanned with realism, the shipped
and the softer gains lose and save about as many pushes (docs/results/stepping.md). So what
these figures show is that the landing law's derivative term is noise-sensitive; what would
mend that (a rate the landing filters on its own, or the landing searched with realism on)
is not built.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from multiprocessing import Pool
from pathlib import Path


def _one(job: tuple) -> tuple[tuple, bool]:
    robot, model, gains_file, kp, kd, impulse, duration, seed = job
    from app.cli.args import load_gains_file
    from app.lab.pushtest import PushTestSpec, run_push_test
    from backends.base import PushRequest
    from backends.mujoco_backend import Realism
    from robots import resolve_robot

    with tempfile.TemporaryDirectory() as tmp:
        over = Path(tmp) / f"landing_{os.getpid()}.toml"
        over.write_text(f"[stepping]\nlanding_kp = {kp}\nlanding_kd = {kd}\n")
        config = resolve_robot(robot, model=model, stepping=str(over))
    gains = load_gains_file(config, gains_file) if gains_file else None
    spec = PushTestSpec(push=PushRequest(impulse=impulse, duration=duration, direction_deg=0.0),
                        strategies=frozenset({"ankle", "hip", "arm", "step"}), seconds=5.0, gains=gains,
                        realism=Realism() if seed is None else Realism.typical(seed))
    return job, run_push_test(config, spec).recovered


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="surena_mini")
    ap.add_argument("--model")
    ap.add_argument("--gains")
    ap.add_argument("--kp", default="0.4,0.7,1.0,1.62")
    ap.add_argument("--kd", default="0,0.12")
    ap.add_argument("--impulses", default="1.5,1.6,1.7,1.8,1.9,2.0,2.1,2.2,2.3")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--seeds", default="p,0,1,2,3", help="p: the perfect simulation; numbers: realism seeds")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    seeds = [None if s == "p" else int(s) for s in a.seeds.split(",")]
    jobs = [(a.robot, a.model, a.gains, kp, kd, j, a.duration, s)
            for kp in _floats(a.kp) for kd in _floats(a.kd) for j in _floats(a.impulses) for s in seeds]
    with Pool(a.workers) as pool:
        done = dict(pool.map(_one, jobs))
    print(f"{a.robot}, {a.duration:g} s pushes forward {a.impulses} N*s, seeds {a.seeds}: recovered (R)")
    for kp in _floats(a.kp):
        for kd in _floats(a.kd):
            marks = "".join("R" if done[j] else "." for j in jobs if j[3] == kp and j[4] == kd)
            print(f"landing_kp {kp:<5g} landing_kd {kd:<5g} {marks} {marks.count('R')} of {len(marks)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
