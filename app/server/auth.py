"""One token for everything, on a server reachable beyond loopback.

Every HTTP route but ``/api/health`` (the pages, the API, ``/docs`` and ``/openapi.json``,
the downloads) and every WebSocket (the telemetry stream and the viser dashboard's) needs
the token. Scripts send ``Authorization: Bearer <token>`` (or ``X-Pushlab-Token``). A
browser gives it once: ``/?token=<token>`` sets an HttpOnly, SameSite=Strict cookie and
redirects to the clean URL, so the token is neither in the address bar nor in the page's
scripts, and every later request and WebSocket of the page carries it. Compared in constant
time. A request without it gets 401 (a WebSocket is closed with 4401).

On a loopback server with no token configured, nothing is asked.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from starlette.responses import HTMLResponse, JSONResponse, RedirectResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from app.server.settings import Settings

COOKIE = "pushlab_token"
OPEN_PATHS = frozenset({"/api/health", "/favicon.ico"})

_LOGIN_PAGE = """<!doctype html><meta charset="utf-8"><title>pushlab: token needed</title>
<body style="font-family: system-ui, sans-serif; max-width: 40em; margin: 3em auto">
<h1>This pushlab server needs its token</h1>
<p>Open the address that <code>pushlab serve</code> printed when it started
(<code>http://HOST:PORT/?token=&hellip;</code>) once; the browser keeps the token in a cookie
for this server.</p>
<p>Scripts send <code>Authorization: Bearer &lt;token&gt;</code>.</p>
</body>"""


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}


def presented_token(headers: Mapping[str, str]) -> str | None:
    """The token a request carries: its Authorization header, X-Pushlab-Token, or the cookie."""
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    if headers.get("x-pushlab-token"):
        return headers["x-pushlab-token"]
    cookie = SimpleCookie()
    try:
        cookie.load(headers.get("cookie", ""))
    except Exception:  # noqa: BLE001 - a malformed cookie header is no token
        return None
    morsel = cookie.get(COOKIE)
    return morsel.value if morsel is not None else None


def token_matches(settings: Settings, given: str | None) -> bool:
    if not settings.require_token():
        return True
    return given is not None and settings.token is not None and secrets.compare_digest(given.encode(),
                                                                                      settings.token.encode())


class TokenGate:
    """ASGI middleware enforcing the rules above."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not self.settings.require_token():
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        headers = _headers(scope)
        if scope["type"] == "http" and path == "/" and b"token=" in scope.get("query_string", b""):
            await self._exchange(scope, receive, send)
            return
        if path in OPEN_PATHS or token_matches(self.settings, presented_token(headers)):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.accept"})
            await send({"type": "websocket.close", "code": 4401, "reason": "a valid token is required"})
            return
        if path in ("/", "/viser/") and "text/html" in headers.get("accept", ""):
            response: HTMLResponse | JSONResponse = HTMLResponse(_LOGIN_PAGE, status_code=401)
        else:
            response = JSONResponse({"detail": "a valid token is required (Authorization: Bearer <token>; "
                                               "in a browser open /?token=<token> once)"},
                                    status_code=401, headers={"WWW-Authenticate": "Bearer"})
        await response(scope, receive, send)

    async def _exchange(self, scope: Scope, receive: Receive, send: Send) -> None:
        """``/?token=...``: a good token becomes the cookie, and the browser goes to ``/``."""
        given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [None])[0]
        if not token_matches(self.settings, given):
            await HTMLResponse(_LOGIN_PAGE, status_code=401)(scope, receive, send)
            return
        response = RedirectResponse("/", status_code=303)
        response.set_cookie(COOKIE, given or "", httponly=True, samesite="strict", path="/",
                            secure=scope.get("scheme") == "https")
        response.headers["Cache-Control"] = "no-store"
        response.headers["Referrer-Policy"] = "no-referrer"
        await response(scope, receive, send)
