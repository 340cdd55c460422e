"""``pushlab serve``: the runtime, the HTTP API and (unless told not to) the dashboard, in one process."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger("pushlab.serve")


def add_serve_parser(sub) -> None:  # noqa: ANN001
    from app.cli import _add_robot_args

    p = sub.add_parser("serve", help="the live server: runtime, HTTP API, telemetry stream, dashboard")
    _add_robot_args(p)
    p.add_argument("--backend", choices=("mujoco", "dynamixel"), default="mujoco")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default loopback only)")
    p.add_argument("--port", default="8000",
                   help="HTTP port; with --backend dynamixel a device path here (--port /dev/ttyUSB0) is the bus")
    p.add_argument("--device", default=None, help="the Dynamixel bus (default: the robot config's port)")
    p.add_argument("--read-only", action="store_true", help="dynamixel: read everything, write nothing")
    p.add_argument("--latency-timer-ms", type=float, default=None,
                   help="dynamixel: the SDK's latency timer (default from the robot config; 4 for the virtual robot)")
    p.add_argument("--viser-port", type=int, default=8080)
    p.add_argument("--no-browser-ui", action="store_true", help="no viser dashboard (headless API only)")
    p.add_argument("--token", default=None, help="API token (generated and printed for a non-loopback bind)")
    p.add_argument("--data-dir", default=None, help="presets, trials and recordings (default ~/.pushlab)")
    p.add_argument("--cors-origin", action="append", default=[], help="allow this browser origin (repeatable)")
    p.add_argument("--gains", help="initial gains file (TOML or JSON)")
    p.add_argument("--realism", action="store_true", help="simulate encoder quantisation, IMU noise, latency")
    p.add_argument("--loop-nice", type=int, default=LOOP_NICE,
                   help=f"nice value of the control thread when allowed (root; default {LOOP_NICE}, lower runs first)")
    p.add_argument("--lock-reserve-ms", type=float, default=LOCK_RESERVE_MS,
                   help="take Python's interpreter lock this long before each tick (default %(default)s; 0: off)")
    p.set_defaults(func=cmd_serve)


def backend_factory(config, name: str, *, device: str | None = None, realism: bool = False,  # noqa: ANN001, ANN201
                    read_only: bool = False, latency_timer_ms: float | None = None):
    """A zero-argument callable that builds the named backend (called in the runtime thread)."""
    from app.cli import UsageError

    if name == "mujoco":
        from backends.mujoco_backend import MuJoCoBackend, Realism

        return lambda: MuJoCoBackend(config, realism=Realism.typical() if realism else Realism())
    if name == "dynamixel":
        from backends.dynamixel.backend import DynamixelBackend
        from backends.dynamixel.config import dynamixel_config

        dx = dynamixel_config(config, port=device)  # check the [dynamixel] table now, not in the loop
        if latency_timer_ms is not None:
            from dataclasses import replace

            dx = replace(dx, latency_timer_ms=latency_timer_ms)
        return lambda: DynamixelBackend(config, dx, read_only=read_only)
    raise UsageError(f"unknown backend {name!r}; valid: mujoco, dynamixel")


def build_runtime(config, *, backend: str, realism: bool, gains, data_dir: Path,  # noqa: ANN001, ANN201
                  device: str | None = None, read_only: bool = False, latency_timer_ms: float | None = None,
                  loop_nice: int | None = None, lock_reserve_ms: float = 0.0):
    from app.runtime import Runtime
    from app.trials import TrialBook

    factory = backend_factory(config, backend, device=device, realism=realism, read_only=read_only,
                              latency_timer_ms=latency_timer_ms)
    runtime = Runtime(config, factory, gains=gains, trials=TrialBook(data_dir / "trials" / config.name),
                      backend_name=backend, loop_nice=loop_nice,
                      lock_reserve_s=lock_reserve_ms / 1000.0)
    runtime.set_event_sink(JsonLines(data_dir / "events" / f"{config.name}.jsonl"))
    return runtime


class JsonLines:
    """Append one JSON object per line, flushed at once: readable after any crash."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("a", buffering=1)

    def __call__(self, record: dict) -> None:
        import json

        self._file.write(json.dumps(record) + "\n")


LOOP_NICE = -10
"""The control thread's nice value where the process may raise priority (root, CAP_SYS_NICE):
ahead of the load generators, browsers and compilers that share the computer."""

LOCK_RESERVE_MS = 1.0
"""The control thread wakes this early, takes the interpreter lock and waits out the rest of
the period holding it (see app.runtime.RateLimiter). Measured under the server benchmark's
load: loop period p99 10.6-11.6 ms without, 10.2-10.5 ms with 1 ms; 2 ms was no better."""

SERVER_NICE = 5
"""How much lower than the control loop the web server, the dashboard and the experiment
workers run (Linux nice). Lowering is always allowed; raising the loop would need root."""


def _yield_to_the_control_loop() -> None:
    """Lower this (main) thread's CPU priority once the control thread has started: uvicorn,
    viser and the experiment pool are started from here and inherit it, so on a busy machine
    the control loop gets the CPU first. Linux sets nice per thread; elsewhere a no-op."""
    import os
    import threading

    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), SERVER_NICE)
    except (AttributeError, OSError) as exc:  # not Linux, or not allowed: run as is
        log.info("could not lower the server's priority: %s", exc)


def _freeze_start_up_objects() -> None:
    """Move everything built at start-up (modules, the model, FastAPI's and numba's objects) out
    of the garbage collector's reach. A full collection otherwise walks all of it, with the
    interpreter lock held, and the control thread waits: 20-80 ms on this server, a stall of
    several ticks. What is allocated later is still collected as usual."""
    import gc

    gc.collect()
    gc.freeze()


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.cli import UsageError, _load_gains, _robot
    from app.presets import ActivePreset, PresetStore
    from app.recording import Recorder
    from app.server import create_app
    from app.settings import Settings

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # The control thread waits for the GIL whenever a server thread holds it; Python hands it
    # over every 5 ms by default, half a control period. 0.2 ms keeps the wait small
    # (measured: loop period p99 11.3 -> 10.6-11.1 ms under the server benchmark's load).
    sys.setswitchinterval(0.0002)
    config = _robot(args)
    device = args.device
    if args.port.isdigit():
        http_port = int(args.port)
    elif args.backend == "dynamixel" and device is None:
        http_port, device = 8000, args.port  # pushlab serve --backend dynamixel --port /dev/ttyUSB0
    else:
        raise UsageError(f"--port: expected an HTTP port number, got {args.port!r}")
    settings = Settings(host=args.host, port=http_port, viser_port=args.viser_port,
                        browser_ui=not args.no_browser_ui, token=args.token,
                        cors_origins=args.cors_origin,
                        **({"data_dir": Path(args.data_dir)} if args.data_dir else {}))
    token = settings.ensure_token()
    gains = _load_gains(config, args.gains)
    active = ActivePreset(settings.data_dir, config)
    if gains is None and active.get():
        # A restarted server comes back with the preset that was live last.
        try:
            gains = PresetStore(settings.data_dir, config).load(active.get())
            log.info("starting with the last active preset %r", active.get())
        except Exception as exc:  # noqa: BLE001 - a deleted or broken preset: start from the defaults
            log.warning("last active preset %r not loaded: %s", active.get(), exc)
    runtime = build_runtime(config, backend=args.backend, realism=args.realism,
                            gains=gains, data_dir=settings.data_dir, device=device,
                            read_only=args.read_only, latency_timer_ms=args.latency_timer_ms,
                            loop_nice=args.loop_nice, lock_reserve_ms=args.lock_reserve_ms)
    try:
        runtime.start()
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    _yield_to_the_control_loop()

    def make_backend(name: str, dev: str | None):  # noqa: ANN202
        return backend_factory(config, name, device=dev or device, realism=args.realism, read_only=args.read_only,
                               latency_timer_ms=args.latency_timer_ms)

    app = create_app(settings, runtime, make_backend=make_backend)
    recorder = Recorder(runtime.telemetry, settings.data_dir / "recordings", config.name)
    recorder.start()
    dashboard = None
    if settings.browser_ui:
        try:
            from app.dashboard import Dashboard
        except ImportError as exc:
            log.warning("dashboard unavailable (%s); serving the API only", exc)
        else:
            dashboard = Dashboard(runtime, settings, make_backend=make_backend)
            dashboard.start()
            app.state.dashboard = dashboard
    print(f"pushlab: {config.name} on {args.backend}; API http://{settings.host}:{settings.port}/ "
          f"(docs at /docs)", flush=True)
    if token and settings.require_token():
        print(f"pushlab: API token {token}  (send it as 'Authorization: Bearer <token>')", flush=True)
    _freeze_start_up_objects()
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        if dashboard is not None:
            dashboard.stop()
        recorder.stop()
        runtime.stop()
    return 0


if __name__ == "__main__":  # pragma: no cover
    from app.cli import main

    sys.exit(main(["serve", *sys.argv[1:]]))
