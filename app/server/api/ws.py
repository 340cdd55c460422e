"""``/ws/telemetry``: the snapshot as JSON frames, at ``ws_rate_hz`` (50 Hz by default); the
first frame and each frame after a gain change also carry ``gains``."""

from __future__ import annotations

import asyncio
import contextlib
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from app.server.api.deps import websocket_token_ok
from app.server.origin import same_origin

router = APIRouter(tags=["stream"])

SEND_TIMEOUT_S = 1.0
"""A client that cannot take a frame within this time is dropped, so it cannot hold others back."""


@router.websocket("/ws/telemetry")
async def telemetry_stream(ws: WebSocket) -> None:
    await ws.accept()
    if not same_origin(ws.headers, "https" if ws.url.scheme == "wss" else "http", ws.app.state.settings.cors_origins):
        await ws.close(code=4403, reason="cross-origin WebSocket refused")
        return
    if not websocket_token_ok(ws):
        # Accept first so the client sees why: close code 4401 (an HTTP 401 in WebSocket terms).
        await ws.close(code=4401, reason="a valid token is required")
        return
    runtime = ws.app.state.runtime
    period = 1.0 / ws.app.state.settings.ws_rate_hz
    last = None
    try:
        while True:
            # A new tick, or a new state without one (a halted backend publishes its error once):
            # either way a new immutable snapshot object.
            snap = runtime._snapshot  # noqa: SLF001 - the latest immutable value
            if snap is not None and snap is not last:
                text = snap.to_json()
                if last is None or snap.gains_version != last.gains_version:
                    # The gains themselves ride along when they change, so a page's sliders
                    # follow an API change without a second request.
                    text = text[:-1] + ',"gains":' + json.dumps(runtime.gains.to_dict()) + "}"
                last = snap
                await asyncio.wait_for(ws.send_text(text), SEND_TIMEOUT_S)
            await asyncio.sleep(period)
    except (WebSocketDisconnect, TimeoutError, RuntimeError):
        pass
    finally:
        with contextlib.suppress(RuntimeError):
            await ws.close()
