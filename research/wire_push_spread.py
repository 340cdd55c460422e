"""The spread of one push over the wire: the end-to-end trial of ``tests/test_dynamixel.py``, repeated.

    python -m research.wire_push_spread [--runs 5] [--hogs 0] [--impulse 0.8]

Each run starts ``pushlab virtual-robot`` and ``pushlab serve`` on its pseudo-terminal (as the
test does: each in a session of its own), arms, starts a 6 s trial, pushes over the virtual
robot's console and prints the trial's peak CP error and tilt beside what each side says of its
timing: the server loop's worst period and ticks over 20 ms in the trial, and the wall time the
simulated robot lost (steps that started late). ``--hogs N`` runs N ``while True: pass``
processes beside it, as ``tests/under_load.py`` does.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

import httpx

from app.lab.serving import start_server, stop_server


def one_run(impulse: float, gains: str, poll_s: float) -> dict:
    robot = subprocess.Popen([sys.executable, "-m", "app.cli", "virtual-robot"], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert robot.stdin is not None and robot.stdout is not None
    robot.stdout.readline()
    device = robot.stdout.readline().strip()
    server, base = start_server(tempfile.mkdtemp(prefix="pushlab-spread-"), "--backend", "dynamixel",
                                "--device", device, "--gains", gains)
    try:
        c = httpx.Client(base_url=base, timeout=10)
        arm = c.post("/api/arm")
        if arm.status_code != 200:
            return {"arm_refused": arm.text, "state": c.get("/api/state").json().get("error")}
        time.sleep(1.0)
        robot.stdin.write("state\n")
        robot.stdin.flush()
        before = robot.stdout.readline().strip()
        trial = c.post("/api/trials", json={"seconds": 6.0}).json()
        time.sleep(0.4)
        robot.stdin.write(f"push {impulse} 0\n")
        robot.stdin.flush()
        robot.stdout.readline()
        deadline = time.monotonic() + 30
        while (t := c.get(f"/api/trials/{trial['id']}").json())["status"] != "done":
            if t["status"].startswith("aborted"):
                return {"trial": t["status"], "state": c.get("/api/state").json().get("error")}
            if time.monotonic() > deadline:
                return {"trial": t["status"], "state": c.get("/api/state").json().get("error")}
            time.sleep(poll_s)
        loop = c.get("/api/loop", params={"seconds": 7}).json()
        robot.stdin.write("state\n")
        robot.stdin.flush()
        after = robot.stdout.readline().strip()
        return {"recovered": t["recovered"], "settle_s": t["settle_time_s"], "max_cp_error_m": round(t["max_cp_error_m"], 4), "max_tilt_rad": round(t["max_tilt_rad"], 3),
                "fell": t["fell_at_s"] is not None, "loop_max_ms": loop.get("period_max_ms"),
                "loop_over_20ms": loop.get("ticks_over_20ms"), "loop_p99_ms": loop.get("period_p99_ms"),
                "sim_before": before.split("simulation ")[-1], "sim_after": after.split("simulation ")[-1]}
    finally:
        stop_server(server)
        robot.stdin.write("quit\n")
        robot.stdin.flush()
        try:
            robot.wait(timeout=5)
        except subprocess.TimeoutExpired:
            robot.kill()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--hogs", type=int, default=0)
    p.add_argument("--impulse", type=float, default=0.8)
    p.add_argument("--poll", type=float, default=0.02, help="seconds between reads of the trial (the test's 20 ms)")
    p.add_argument("--gains", default="robots/surena_mini/gains-hardware.toml")
    args = p.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        for _ in range(args.runs):
            print(json.dumps(one_run(args.impulse, args.gains, args.poll)), flush=True)
    finally:
        for h in hogs:
            h.kill()


if __name__ == "__main__":
    main()
