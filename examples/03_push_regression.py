"""Push regression for CI: start ``pushlab serve`` headless, run a set of pushes through
``/api/experiments``, print a table, and exit 1 when a push the gains should survive is
not recovered.

    python examples/03_push_regression.py                      # the robot's default gains
    python examples/03_push_regression.py --gains my_gains.toml
    python examples/03_push_regression.py --pushes 0:1.2,180:1.0,90:1.4

Each push is DIRECTION_DEG:IMPULSE_NS (0.1 s long). Exit codes: 0 all recovered, 1 a
regression, 2 the server could not be started or a request failed. Shows
:func:`app.lab.serving.start_server` and ``POST /api/experiments``, which runs a push test
apart from the live robot with the gains it is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import tomllib
from pathlib import Path

import httpx

from app.lab.serving import start_server, stop_server

DEFAULT_PUSHES = "0:1.2,180:1.1,90:1.4,270:1.4"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="surena_mini")
    p.add_argument("--model", default=None)
    p.add_argument("--gains", default=None, help="gains file (TOML or JSON) to test")
    p.add_argument("--pushes", default=DEFAULT_PUSHES)
    p.add_argument("--pushlab", default=os.environ.get("PUSHLAB", "pushlab"), help="the pushlab command")
    args = p.parse_args()
    pushes = [(float(d), float(j)) for d, j in (x.split(":") for x in args.pushes.split(","))]
    robot = ["--robot", args.robot, *(["--model", args.model] if args.model else [])]
    try:
        server, base = start_server(tempfile.mkdtemp(prefix="pushlab-ci-"), *robot, command=args.pushlab.split())
    except RuntimeError as exc:
        print(f"pushlab serve: {exc}", file=sys.stderr)
        return 2
    try:
        gains = None
        if args.gains:
            text = Path(args.gains).read_text()
            gains = json.loads(text) if args.gains.endswith(".json") else tomllib.loads(text)
            gains = gains.get("gains", gains)
        print(f"{'direction':>9} {'impulse':>8} {'recovered':>9} {'max CP err':>10} {'settle':>7}")
        failures = 0
        for direction, impulse in pushes:
            body = {"push": {"impulse_Ns": impulse, "duration_s": 0.1, "direction_deg": direction}, "seconds": 3.5}
            if gains is not None:
                body["gains"] = gains
            response = httpx.post(base + "/api/experiments", json=body, timeout=120)
            if response.status_code != 200:
                print(f"request failed: {response.status_code} {response.text}", file=sys.stderr)
                return 2
            r = response.json()
            ok = bool(r["recovered"])
            failures += not ok
            settle = "-" if r["settle_time_s"] is None else f"{r['settle_time_s']:.2f}"
            print(f"{direction:>9g} {impulse:>8.2f} {'yes' if ok else 'NO':>9} {r['max_cp_error_m']:>10.3f} {settle:>7}")
        print(f"{len(pushes) - failures}/{len(pushes)} pushes recovered")
        return 1 if failures else 0
    finally:
        stop_server(server)


if __name__ == "__main__":
    sys.exit(main())
