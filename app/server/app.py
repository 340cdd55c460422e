"""The FastAPI application: ``create_app(settings, runtime)``."""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import anyio
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.server import viser_relay
from app.server.api import (
    analysis,
    backend,
    control,
    experiments,
    gains,
    plant,
    presets,
    status,
    telemetry,
    trials,
    ws,
)
from app.server.auth import TokenGate
from app.server.launch import BackendMaker, backend_factory
from app.server.origin import SameOrigin
from app.server.plants import Plants
from app.server.presets import ActivePreset, PresetStore
from app.server.runtime import Runtime
from app.server.settings import Settings
from backends.base import Backend
from backends.mujoco_backend import build_model

# In a source checkout the pages are in static/ at the top; a wheel carries them in app/static.
_HERE = Path(__file__).resolve()
STATIC_DIR = next((p for p in (_HERE.parents[1] / "static", _HERE.parents[2] / "static") if p.is_dir()),
                  _HERE.parents[1] / "static")


class BodySizeLimit:
    """Refuse request bodies over ``limit`` bytes with a 413, before anything parses them."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.limit):
            return await self._refuse(scope, receive, send)
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise _TooLarge
            return message

        try:
            return await self.app(scope, limited_receive, send)
        except _TooLarge:
            return await self._refuse(scope, receive, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = JSONResponse({"detail": f"request body larger than {self.limit} bytes"}, status_code=413)
        await response(scope, receive, send)


class _TooLarge(Exception):
    pass


def _json_safe(value: Any) -> Any:
    """Validation errors echo the input; a NaN or inf there must not turn a 422 into a 500."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


async def validation_error(request: Request, exc: Exception) -> JSONResponse:
    """A 422 naming every bad field (registered for :class:`RequestValidationError` only)."""
    errors = exc.errors() if isinstance(exc, RequestValidationError) else [{"msg": str(exc)}]
    return JSONResponse({"detail": _json_safe(errors)}, status_code=422)


def create_app(settings: Settings, runtime: Runtime, *, make_backend: BackendMaker | None = None,
               plants: Plants | None = None) -> FastAPI:
    """Build the app around a started (or about to start) runtime.

    ``make_backend(name, device)`` returns a backend factory for ``POST /api/backend``; by
    default it builds the simulation (on the plant ``plants`` chose) and the Dynamixel bus of
    the runtime's robot. ``plants``: the identified plant, if any (by default none, kept in
    the data directory).
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # The first request that runs in AnyIO's thread pool imports its asyncio backend (38
        # modules); under the soak's load that held the interpreter for a 1.03 s control tick.
        # Start the pool (and import it) before the first request instead.
        await anyio.to_thread.run_sync(lambda: None)
        yield
        pool = getattr(app.state, "experiment_pool", None)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="pushlab", version="0.1.0", lifespan=lifespan,
                  description="Tune and test capture-point push recovery on position-controlled humanoids. "
                              "Every action of the dashboard is an HTTP call here.")
    app.add_exception_handler(RequestValidationError, validation_error)
    app.state.settings = settings
    app.state.runtime = runtime
    app.state.presets = PresetStore(settings.data_dir, runtime.config)
    app.state.active_preset = ActivePreset(settings.data_dir, runtime.config)
    if plants is None:
        plants = Plants(runtime.config, build_model(runtime.config, shared=True), data_dir=settings.data_dir)
    app.state.plants = plants
    if make_backend is None:
        def make_backend(name: str, device: str | None) -> Callable[[], Backend]:
            return backend_factory(runtime.config, name, device=device, plants=plants)
    app.state.make_backend = make_backend
    for router in (status.router, gains.router, gains.priority_router, control.router, backend.router, trials.router,
                   telemetry.router, experiments.router, analysis.router, presets.router, plant.router, ws.router,
                   viser_relay.router):
        app.include_router(router)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"])
    app.add_middleware(BodySizeLimit, limit=settings.max_body_bytes)
    app.add_middleware(SameOrigin, allowed_origins=settings.cors_origins)
    app.add_middleware(TokenGate, settings=settings)  # outermost: nothing runs for a request without it

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(STATIC_DIR / "index.html")

        @app.get("/favicon.ico", include_in_schema=False)
        def favicon() -> FileResponse:
            return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    return app
