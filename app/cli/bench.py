"""``pushlab bench``: benchmarks that print numbers (ratios against a baseline of the same run)."""

from __future__ import annotations

import argparse
import json

from app.cli.args import robot_argv, robot_from_args
from app.lab.bench import bench_bus, bench_server, dashboard_available, format_bus, format_server
from app.lab.bench_sim import bench_sim, format_sim
from controller.errors import UsageError


def bench(args: argparse.Namespace) -> int:
    results: dict = {}
    dashboard = False
    if args.what in ("server", "all") and args.dashboard != "off":
        why_not = dashboard_available()
        if why_not is not None and args.dashboard == "on":
            raise UsageError(f"--dashboard on: {why_not}")
        dashboard = why_not is None
        if why_not is not None:
            results["dashboard_skipped"] = why_not
    if args.soak is not None and args.what != "server":
        raise UsageError("--soak is for pushlab bench server")
    if args.what == "ui":
        why_not = dashboard_available()
        if why_not is not None:
            raise UsageError(f"pushlab bench ui: {why_not}")
        from app.lab.bench_ui import bench_ui, format_ui

        results["ui"] = bench_ui(robot_argv(args), presses=args.presses)
        print(json.dumps(results, indent=2) if args.json else format_ui(results["ui"]))
        return 0
    if args.what == "bus":
        results["bus"] = bench_bus(robot_from_args(args))
        print(json.dumps(results, indent=2) if args.json else format_bus(results["bus"]))
        return 0
    if args.what in ("sim", "all"):
        results["sim"] = bench_sim(robot_from_args(args), seconds=args.seconds)
        if not args.json:
            print(format_sim(results["sim"]), flush=True)
    if args.what in ("server", "all"):
        robot_args = robot_argv(args)
        if args.what == "all":
            results["server_alone"] = bench_server(seconds=args.seconds, clients=0, rate=0, robot_args=robot_args)
            if not args.json:
                print(format_server(results["server_alone"]), flush=True)
        results["server"] = bench_server(seconds=args.soak or args.seconds, clients=args.clients, rate=args.rate,
                                         robot_args=robot_args, slow_client=args.slow_client, dashboard=dashboard,
                                         soak=args.soak is not None)
        if not args.json:
            print(format_server(results["server"]))
    if args.json:
        print(json.dumps(results, indent=2))
    return 0
