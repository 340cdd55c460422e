"""Gain presets saved as files (written atomically)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from fastapi import APIRouter, HTTPException, Request, status

from app.server.api.deps import PresetsDep, RuntimeDep, TokenDep, run_command
from app.server.api.gains import validate_gains
from app.server.api.models import PresetIn
from app.server.presets import PresetError, PresetNotFound
from controller.gains import Gains

router = APIRouter(prefix="/api/presets", tags=["presets"])


T = TypeVar("T")


def _check(fn: Callable[[], T]) -> T:
    try:
        return fn()
    except PresetNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from None
    except PresetError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            [{"loc": ["path", "name"], "type": "value_error", "msg": str(exc)}]) from None


@router.get("")
def list_presets(presets: PresetsDep) -> list[str]:
    return presets.names()


@router.get("/{name}")
def get_preset(presets: PresetsDep, name: str) -> dict:
    gains = _check(lambda: presets.load(name))
    return {"name": name, "gains": gains.to_dict()}


@router.put("/{name}", dependencies=[TokenDep])
def put_preset(presets: PresetsDep, runtime: RuntimeDep, name: str, body: PresetIn | None = None) -> dict:
    """Save the given gains (or the live ones) under ``name``."""
    if body is not None and body.gains is not None:
        gains = Gains(runtime.config, validate_gains(runtime.config, body.gains, whole=True))
    else:
        gains = runtime.gains
    _check(lambda: presets.save(name, gains))
    return {"name": name, "gains": gains.to_dict()}


@router.delete("/{name}", dependencies=[TokenDep], status_code=status.HTTP_204_NO_CONTENT)
def delete_preset(presets: PresetsDep, name: str) -> None:
    _check(lambda: presets.delete(name))


@router.post("/{name}/load", dependencies=[TokenDep])
async def load_preset(request: Request, presets: PresetsDep, runtime: RuntimeDep, name: str) -> dict:
    """Make a preset the live gains."""
    gains = _check(lambda: presets.load(name))
    version = await run_command(runtime.set_gains(gains, source=f"preset:{name}"))
    request.app.state.active_preset.set(name)
    return {"name": name, "version": version, "gains": gains.to_dict()}
