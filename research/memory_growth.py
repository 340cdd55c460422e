"""Where the server's memory goes in a soak: Python's own allocations against the process's RSS.

    python -m research.memory_growth [--seconds 300] [--every 60]

Starts ``pushlab serve`` under ``tracemalloc`` (a wrapper that snapshots the heap every
``--every`` s into a temporary directory), drives the soak's load (``app.lab.bench``: 5
WebSocket clients, 50 requests/s, pushes, gain changes, trials, downloads) for ``--seconds``,
then prints per snapshot the RSS and the traced total, and the 15 source lines whose
allocations grew most between the first snapshot and the last. Tracing slows the server:
this is for finding what grows, not for timing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import tracemalloc
from pathlib import Path

from app.lab.bench import _load, _rss_mb, _soak
from app.lab.serving import start_server, stop_server

WRAPPER = """
import json, os, sys, threading, time, tracemalloc
out, every = sys.argv[1], float(sys.argv[2])
tracemalloc.start(8)
def snap():
    k = 0
    while True:
        time.sleep(every)
        s = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
        s.dump(os.path.join(out, f"snap{k:03d}.bin"))
        with open(os.path.join(out, f"snap{k:03d}.json"), "w") as f:
            rss = int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            json.dump({"t": k * every + every, "rss_MB": rss / 2**20,
                       "traced_MB": tracemalloc.get_traced_memory()[0] / 2**20}, f)
        k += 1
threading.Thread(target=snap, daemon=True).start()
sys.argv = ["pushlab", *sys.argv[3:]]
from app.cli import main
sys.exit(main())
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=300.0)
    p.add_argument("--every", type=float, default=60.0)
    args = p.parse_args()
    out = Path(tempfile.mkdtemp(prefix="pushlab-mem-"))
    wrapper = out / "wrapper.py"
    wrapper.write_text(WRAPPER)
    proc, base = start_server(out / "data", command=[sys.executable, str(wrapper), str(out), str(args.every)],
                              timeout_s=120)
    port = int(base.rsplit(":", 1)[1])
    try:
        async def run() -> None:
            await asyncio.gather(_load(base, port, args.seconds, 5, 50.0), _soak(base, args.seconds, proc.pid))
        asyncio.run(run())
        print(f"RSS at the end {_rss_mb(proc.pid)} MB")
    finally:
        stop_server(proc)
    snaps = sorted(out.glob("snap*.bin"))
    for j in sorted(out.glob("snap*.json")):
        print(json.loads(j.read_text()))
    if len(snaps) >= 2:
        first, last = (tracemalloc.Snapshot.load(str(s)) for s in (snaps[0], snaps[-1]))
        for stat in last.compare_to(first, "lineno")[:15]:
            print(stat)
        print("-- by traceback, the top 3:")
        for stat in last.compare_to(first, "traceback")[:3]:
            print(stat)
            for line in stat.traceback.format()[-8:]:
                print("   ", line)


if __name__ == "__main__":
    main()
