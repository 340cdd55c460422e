"""``pushlab serve``: the runtime, the HTTP API and (unless told not to) the dashboard, in one process."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import anyio
import uvicorn

from app.cli.args import load_gains_file, robot_from_args
from app.lab.delay_margin import delay_check
from app.server.app import create_app
from app.server.dashboard import Dashboard
from app.server.datadir import hold_data_dir
from app.server.launch import (
    backend_factory,
    build_runtime,
    freeze_start_up_objects,
    limit_malloc_arenas,
    yield_to_the_control_loop,
)
from app.server.plants import Plants
from app.server.presets import ActivePreset, PresetStore
from app.server.recording import Recorder
from app.server.settings import Settings
from app.server.viser_relay import MAX_MESSAGE_BYTES
from backends.base import Backend
from backends.mujoco_backend import build_model, warm_up
from backends.plant import load_plant_with_report, unsimulated
from controller.config import RobotConfig
from controller.errors import PushlabError, UsageError

log = logging.getLogger("pushlab.serve")

SWITCH_INTERVAL_S = 0.0002
"""The control thread waits for the GIL whenever a server thread holds it; Python hands it over
every 5 ms by default, half a control period. 0.2 ms keeps the wait small (measured: loop
period p99 11.3 -> 10.6-11.1 ms under the server benchmark's load)."""


def _token(args: argparse.Namespace) -> str | None:
    """The token from --token-file, --token or PUSHLAB_TOKEN (None: generated if needed)."""
    if args.token_file:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            raise UsageError(f"--token-file {args.token_file}: {exc.strerror}") from None
        if len(token) < 16:
            raise UsageError(f"--token-file {args.token_file}: a token of at least 16 characters is needed")
        return token
    return args.token or os.environ.get("PUSHLAB_TOKEN") or None


def _import_if_present(name: str) -> None:
    """Import ``name`` now if this version of its package has it."""
    with contextlib.suppress(ImportError):
        importlib.import_module(name)


def _plants(args: argparse.Namespace, config: RobotConfig, data_dir: Path) -> Plants:
    """The identified plant the simulation may run on: ``--plant`` (then it does), else the one
    the last server kept (and the simulation it ran)."""
    plants = Plants(config, build_model(config, shared=True), realism=args.realism, data_dir=data_dir)
    if args.plant:
        plant, report = load_plant_with_report(args.plant, config, plants.model)
        plants.load(plant, report, origin=args.plant)
        plants.start_on("identified")
        left = unsimulated(plant)
        log.info("simulating the plant %s%s", args.plant, f" (not simulated: {', '.join(left)})" if left else "")
    elif plants.restore():
        log.info("the plant kept from the last run: %s; simulating the %s one", plants.origin, plants.simulation)
    return plants


def serve(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets.server").setLevel(logging.WARNING)  # viser's internal port: nobody's to use
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    limit_malloc_arenas()  # before any thread starts
    config = robot_from_args(args)
    device = args.device
    if args.port.isdigit():
        http_port = int(args.port)
    elif args.backend == "dynamixel" and device is None:
        http_port, device = 8000, args.port  # pushlab serve --backend dynamixel --port /dev/ttyUSB0
    else:
        raise UsageError(f"--port: expected an HTTP port number, got {args.port!r}")
    where: dict[str, Any] = {"data_dir": Path(args.data_dir)} if args.data_dir else {}
    settings = Settings(host=args.host, port=http_port, browser_ui=not args.no_browser_ui, token=_token(args),
                        cors_origins=args.cors_origin, **where)
    _data_dir_lock = hold_data_dir(settings.data_dir)  # held for the life of the process
    token = settings.ensure_token()
    gains = load_gains_file(config, args.gains)
    active = ActivePreset(settings.data_dir, config)
    last = active.get()
    if gains is None and last:
        # A restarted server comes back with the preset that was live last.
        try:
            gains = PresetStore(settings.data_dir, config).load(last)
            log.info("starting with the last active preset %r", last)
        except PushlabError as exc:  # a deleted or broken preset: start from the defaults
            log.warning("last active preset %r not loaded: %s", last, exc)
    if args.backend == "dynamixel":  # gains without a delay margin swing the robot on a bus
        bus = delay_check(config, gains)
        source = args.gains or (f"preset {last}" if gains is not None else "the configuration's defaults")
        (log.info if bus.still else log.warning)("gains %s: %s", source, bus.message())
    plants = _plants(args, config, settings.data_dir)
    runtime = build_runtime(config, backend=args.backend, realism=args.realism,
                            gains=gains, data_dir=settings.data_dir, device=device,
                            read_only=args.read_only, latency_timer_ms=args.latency_timer_ms,
                            loop_nice=args.loop_nice,
                            loop_rt_priority=args.loop_rt_priority, lock_reserve_ms=args.lock_reserve_ms,
                            plants=plants)

    def make_backend(name: str, dev: str | None) -> Callable[[], Backend]:
        return backend_factory(config, name, device=dev or device, realism=args.realism, read_only=args.read_only,
                               latency_timer_ms=args.latency_timer_ms, plants=plants)

    app = create_app(settings, runtime, make_backend=make_backend, plants=plants)
    # uvicorn imports its HTTP and WebSocket protocols (h11, websockets) when it loads its
    # configuration: here, before the loop starts (in uvicorn.run that import held a 32 ms tick).
    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning",
                                           ws_max_size=MAX_MESSAGE_BYTES))
    server.config.load()
    # AnyIO imports its asyncio backend (13 modules) when a loop first uses it; in the app's
    # lifespan, once the control loop ticked, that import held a 45 ms tick. A loop of its own,
    # here, imports it first.
    anyio.run(anyio.to_thread.run_sync, lambda: None)
    # The rest that a 600 s soak (2026-12-23) still saw imported once the loop ran, 22 ms in one
    # tick: uvicorn's event loop factory (server.run imports it) and FastAPI's lifespan wrapper.
    server.config.get_loop_factory()
    _import_if_present("fastapi.telemetry._runtime")
    warm_up(config)  # the simulation's compiled kernels, loaded now rather than in the first ticks
    freeze_start_up_objects()  # before the loop starts: the full collection is a stall once it runs
    try:
        runtime.start()
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    yield_to_the_control_loop()
    recorder = Recorder(runtime.telemetry, settings.data_dir / "recordings", config.name)
    recorder.start()
    dashboard = None
    if settings.browser_ui:
        dashboard = Dashboard(runtime, settings, make_backend=make_backend, plants=plants)
        dashboard.start()
        app.state.dashboard = dashboard
    print(f"pushlab: {config.name} on {args.backend}; API http://{settings.host}:{settings.port}/ "
          f"(docs at /docs)", flush=True)
    if token and settings.require_token():
        shown = "the token from " + ("--token-file" if args.token_file else "PUSHLAB_TOKEN / --token") \
            if args.token_file or args.token or os.environ.get("PUSHLAB_TOKEN") else token
        print(f"pushlab: token needed: open http://{settings.host}:{settings.port}/?token=<token> once in a browser, "
              f"send 'Authorization: Bearer <token>' from scripts; token: {shown}", flush=True)
    freeze_start_up_objects(collect=False)
    try:
        server.run()
    finally:
        if dashboard is not None:
            dashboard.stop()
        recorder.stop()
        runtime.stop()
    return 0
