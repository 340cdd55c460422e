#!/usr/bin/env python3
"""Push regression for CI: start ``pushlab serve`` headless, run a set of pushes through
``/api/experiments``, print a table, and exit 1 when a push the gains should survive is
not recovered.

    python examples/push_regression.py                      # the robot's default gains
    python examples/push_regression.py --gains my_gains.toml
    python examples/push_regression.py --pushes 0:1.2,180:1.0,90:1.2

Each push is DIRECTION_DEG:IMPULSE_NS (0.1 s long). Exit codes: 0 all recovered, 1 a
regression, 2 the server could not be started or a request failed.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

DEFAULT_PUSHES = "0:1.2,180:1.1,90:1.4,270:1.4"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def call(base: str, method: str, path: str, body: dict | None = None, timeout: float = 120) -> dict:
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(base + path, data=data, method=method,
                                 headers={"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return json.loads(r.read() or b"null")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="surena_mini")
    p.add_argument("--model", default=None)
    p.add_argument("--gains", default=None, help="gains file (TOML or JSON) to test")
    p.add_argument("--pushes", default=DEFAULT_PUSHES)
    p.add_argument("--pushlab", default=os.environ.get("PUSHLAB", "pushlab"), help="the pushlab command")
    args = p.parse_args()
    pushes = [(float(d), float(j)) for d, j in (x.split(":") for x in args.pushes.split(","))]
    port = free_port()
    data_dir = tempfile.mkdtemp(prefix="pushlab-ci-")
    cmd = [*args.pushlab.split(), "serve", "--no-browser-ui", "--port", str(port), "--data-dir", data_dir,
           "--robot", args.robot]
    if args.model:
        cmd += ["--model", args.model]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(300):
            try:
                if call(base, "GET", "/api/health", timeout=1)["status"] == "ok":
                    break
            except (urllib.error.URLError, ConnectionError, OSError):
                pass
            if server.poll() is not None:
                print(f"server exited: {server.stderr.read()}", file=sys.stderr)
                return 2
            time.sleep(0.1)
        else:
            print("server did not become healthy", file=sys.stderr)
            return 2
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
            try:
                r = call(base, "POST", "/api/experiments", body)
            except urllib.error.HTTPError as exc:
                print(f"request failed: {exc.code} {exc.read().decode()}", file=sys.stderr)
                return 2
            ok = bool(r["recovered"])
            failures += not ok
            settle = "-" if r["settle_time_s"] is None else f"{r['settle_time_s']:.2f}"
            print(f"{direction:>9g} {impulse:>8.2f} {'yes' if ok else 'NO':>9} {r['max_cp_error_m']:>10.3f} {settle:>7}")
        print(f"{len(pushes) - failures}/{len(pushes)} pushes recovered")
        return 1 if failures else 0
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    sys.exit(main())
