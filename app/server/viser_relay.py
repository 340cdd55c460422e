"""The viser dashboard on the server's one port: ``/viser/`` (its page) and ``/viser`` (its
WebSocket), relayed to a viser server that only this process can use.

viser serves its client and its WebSocket on a port of its own and accepts any connection.
Here it listens on 127.0.0.1 at a port the kernel picks, and refuses every request that does
not carry this process's relay secret (a header a browser cannot be made to send, and a
value no other process knows). The FastAPI app serves viser's client page itself and relays
the WebSocket after its own checks (the token, the same origin), so a remote user needs the
one port, and an SSH tunnel to it (``ssh -L 8000:127.0.0.1:8000 robot``) gives the whole
dashboard.

viser builds its WebSocket server inside :class:`viser.ViserServer` and offers no hook for
this, so :func:`open_viser` adds the check to that one ``websockets`` ``serve`` call (the
call is wrapped while the constructor runs, and only calls whose request handler is viser's
own are changed).
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import io
import logging
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import viser
import websockets
import websockets.asyncio.client
import websockets.asyncio.server
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, RedirectResponse, Response

from app.server.origin import same_origin

log = logging.getLogger("pushlab.dashboard")

RELAY_HEADER = "X-Pushlab-Relay"
CLIENT_PAGE = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
"""viser's own limit on a message (a mesh, a rendered image)."""


@contextlib.contextmanager
def _guarded_serve(secret: str) -> Iterator[None]:
    original = websockets.asyncio.server.serve

    def serve(*args: Any, **kwargs: Any) -> Any:
        viser_handler = kwargs.get("process_request")
        if viser_handler is None or "viser" not in getattr(viser_handler, "__qualname__", ""):
            return original(*args, **kwargs)

        def process_request(connection: Any, request: Any) -> Any:
            if not secrets.compare_digest(request.headers.get(RELAY_HEADER, ""), secret):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "use the pushlab server's /viser/\n")
            return viser_handler(connection, request)

        return original(*args, **{**kwargs, "process_request": process_request})

    websockets.asyncio.server.serve = serve  # type: ignore[misc,assignment]
    try:
        yield
    finally:
        websockets.asyncio.server.serve = original  # type: ignore[misc]


def open_viser(label: str) -> tuple[viser.ViserServer, str]:
    """A viser server on 127.0.0.1 that answers only the relay; returns it and its secret.

    Its banner (which names the internal port, useless to anyone) is not printed, and its
    share-URL feature is off: a browser could otherwise ask viser to publish the dashboard
    through viser's public tunnel service, around the token.
    """
    secret = secrets.token_urlsafe(32)
    with _guarded_serve(secret), contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, label=label, verbose=False)

    def no_share_url(verbose: bool = True) -> None:
        log.warning("a browser asked for a viser share URL: refused (the dashboard is served at /viser/ only)")

    server.request_share_url = no_share_url  # type: ignore[method-assign]  # viser's handler calls this
    server.gui.configure_theme(show_share_button=False)
    return server, secret


router = APIRouter(include_in_schema=False)


@router.get("/viser")
def viser_slash() -> RedirectResponse:
    return RedirectResponse("/viser/", status_code=307)


@router.get("/viser/")
def viser_page() -> Response:
    """viser's client; it opens its WebSocket at this URL without the slash."""
    return FileResponse(CLIENT_PAGE, media_type="text/html; charset=utf-8",
                        headers={"Cache-Control": "no-cache"})


@router.websocket("/viser")
async def viser_socket(ws: WebSocket) -> None:
    """Relay one browser's viser WebSocket (the token is checked before this runs)."""
    if not same_origin(ws.headers, "https" if ws.url.scheme == "wss" else "http"):
        await ws.accept()
        await ws.close(code=4403, reason="cross-origin WebSocket refused")
        return
    dashboard = getattr(ws.app.state, "dashboard", None)
    if dashboard is None:
        await ws.accept()
        await ws.close(code=1013, reason="the dashboard is not running (pushlab serve --no-browser-ui)")
        return
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    protocol = next((p for p in offered if p.startswith("viser-v")), None)
    try:
        upstream = await websockets.asyncio.client.connect(
            f"ws://127.0.0.1:{dashboard.viser_port}", additional_headers={RELAY_HEADER: dashboard.relay_secret},
            subprotocols=[websockets.Subprotocol(protocol)] if protocol else None, max_size=MAX_MESSAGE_BYTES,
            compression=None, open_timeout=10)
    except (OSError, websockets.exceptions.WebSocketException, TimeoutError) as exc:
        await ws.accept()
        await ws.close(code=1011, reason=f"the dashboard did not answer: {exc}"[:120])
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close()
