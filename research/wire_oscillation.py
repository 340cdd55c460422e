"""How still the robot stands on the wire: the virtual Dynamixel robot, ``pushlab serve`` on it.

    python -m research.wire_oscillation [--gains robots/surena_mini/gains-hardware.toml] [--seconds 3]

Starts ``pushlab virtual-robot`` and a server on its pseudo-terminal, arms it, waits 4 s and
reads the last ``--seconds`` of telemetry: the CP error's mean and standard deviation, its
dominant frequency, and each joint group's output spread. A robot that stands still has a CP
error of a millimetre or two and no dominant frequency worth the name.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

import httpx
import numpy as np

from app.lab.serving import start_server, stop_server


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gains", default="robots/surena_mini/gains-hardware.toml")
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args()
    robot = subprocess.Popen([sys.executable, "-m", "app.cli", "virtual-robot"], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    assert robot.stdin is not None and robot.stdout is not None
    robot.stdout.readline()
    device = robot.stdout.readline().strip()
    server, base = start_server(tempfile.mkdtemp(prefix="pushlab-wire-"), "--backend", "dynamixel",
                                "--device", device, "--gains", args.gains)
    try:
        httpx.post(base + "/api/arm", timeout=10).raise_for_status()
        time.sleep(4.0)
        csv = httpx.get(base + "/api/telemetry", params={"seconds": args.seconds, "format": "csv"}, timeout=10).text
    finally:
        stop_server(server)
        robot.stdin.write("quit\n")
        robot.stdin.flush()
        robot.wait(10)
    lines = csv.splitlines()
    cols = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    t = data[:, 0]
    err = data[:, cols.index("cp_est_x")] - data[:, cols.index("cp_ref_x")]
    freq = np.fft.rfftfreq(len(err), d=float(np.median(np.diff(t))))
    power = np.abs(np.fft.rfft(err - err.mean()))
    print(f"CP error x over {args.seconds:g} s: mean {1000 * err.mean():.1f} mm, std {1000 * err.std():.1f} mm, "
          f"dominant frequency {freq[int(np.argmax(power[1:])) + 1]:.1f} Hz")
    for c in (c for c in cols if c.startswith("offset_")):
        print(f"  {c[7:]:<20} output std {data[:, cols.index(c)].std():.4f} rad")


if __name__ == "__main__":
    main()
