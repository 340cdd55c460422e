"""Dependencies shared by the routers: the runtime, the settings, the token check."""

from __future__ import annotations

import asyncio
from concurrent.futures import Future
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, WebSocket, status

from app.server.auth import presented_token, token_matches
from app.server.presets import PresetStore
from app.server.runtime import Runtime
from app.server.settings import Settings
from backends.base import BackendError
from controller.errors import GainsError, SafetyError

COMMAND_TIMEOUT_S = 2.0


def get_runtime(request: Request) -> Runtime:
    return request.app.state.runtime


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_presets(request: Request) -> PresetStore:
    return request.app.state.presets


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
PresetsDep = Annotated[PresetStore, Depends(get_presets)]


def token_ok(settings: Settings, headers: Any) -> bool:
    return token_matches(settings, presented_token(headers))


def require_token(request: Request) -> None:
    """Guard for every state-changing call when the server is reachable beyond loopback (the
    :class:`app.server.auth.TokenGate` in front already refuses every request without the token;
    this keeps a route safe if it is ever mounted without it)."""
    if not token_ok(request.app.state.settings, request.headers):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "a valid token is required "
                            "(Authorization: Bearer <token>, X-Pushlab-Token, or the browser's cookie)",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_token_ok(ws: WebSocket) -> bool:
    return token_ok(ws.app.state.settings, ws.headers)


TokenDep = Depends(require_token)


async def run_command(fut: Future, timeout: float = COMMAND_TIMEOUT_S) -> Any:
    """Wait for a runtime command; map its errors to HTTP statuses."""
    try:
        return await asyncio.wait_for(asyncio.wrap_future(fut), timeout)
    except TimeoutError:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the control loop did not answer in time") from None
    except SafetyError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except BackendError as exc:  # the bus failed during the command (e.g. arming)
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    except GainsError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
