"""Run a command beside CPU-bound processes, as on a busy laptop, and say how long it took.

    python tests/under_load.py [--hogs 2] -- python -m pytest

Starts ``--hogs`` processes that each spin a core (``while True: pass``), runs the command,
stops them whatever happens, prints the command's wall time, and exits with the command's
exit code. The suite must pass like this as it passes alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hogs", type=int, default=2, help="CPU-bound processes to run beside the command")
    p.add_argument("command", nargs=argparse.REMAINDER, help="the command, after --")
    args = p.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        p.error("give the command after --")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    start = time.monotonic()
    try:
        code = subprocess.call(command)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    print(f"under_load: {' '.join(command)} took {time.monotonic() - start:.0f} s beside {args.hogs} "
          f"CPU-bound processes (exit {code})", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
