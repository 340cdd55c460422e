"""Same-origin only, on every bind: a web page elsewhere must not drive the robot.

A browser sends ``Origin`` with every cross-site request and every WebSocket handshake, and
lets a page POST a form or ``text/plain`` body anywhere without asking first. So:

- a state-changing request (POST, PUT, PATCH, DELETE) whose ``Origin`` is not this server's
  own (nor one given with ``--cors-origin``) is refused with 403;
- a body on a state-changing request must be ``application/json``: a form or ``text/plain``
  body is refused with 415, before anything reads it;
- a WebSocket whose ``Origin`` is not this server's own is closed with code 4403.

Scripts and ``curl`` send no ``Origin`` and are not affected; the token, where one is
required, is checked as before.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}


def same_origin(headers: Mapping[str, str], scheme: str, allowed: Iterable[str] = ()) -> bool:
    """Whether a request's ``Origin`` (if it has one) is the server's own, as the ``Host`` it
    was sent to says, or one of ``allowed``."""
    origin = headers.get("origin")
    if origin is None:
        return True
    host = headers.get("host", "")
    return origin in (f"{scheme}://{host}", *allowed)


class SameOrigin:
    """ASGI middleware applying the rules above to HTTP requests (the WebSocket routes check
    :func:`same_origin` themselves, so they can close with a reason)."""

    def __init__(self, app: ASGIApp, allowed_origins: Iterable[str] = ()) -> None:
        self.app = app
        self.allowed = tuple(allowed_origins)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in UNSAFE:
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        scheme = "https" if scope.get("scheme") == "https" else "http"
        if not same_origin(headers, scheme, self.allowed):
            await JSONResponse({"detail": f"cross-origin request refused (Origin {headers['origin']})"},
                               status_code=403)(scope, receive, send)
            return
        has_body = headers.get("content-length", "0") not in ("", "0") or "transfer-encoding" in headers
        kind = headers.get("content-type", "").split(";")[0].strip().lower()
        if has_body and kind != "application/json":
            await JSONResponse({"detail": f"a request body must be application/json, not {kind or 'untyped'}"},
                               status_code=415)(scope, receive, send)
            return
        await self.app(scope, receive, send)
