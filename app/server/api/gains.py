"""Gains: read, replace the whole set, change some groups; every change is versioned."""

from __future__ import annotations

from dataclasses import replace

from fastapi import APIRouter, Body, HTTPException, status
from pydantic import Field

from app.server.api.deps import RuntimeDep, TokenDep, run_command
from app.server.api.models import GroupGainsIn, Strict
from app.server.runtime import Runtime
from controller.config import RobotConfig
from controller.errors import ConfigError
from controller.gains import Gains

router = APIRouter(prefix="/api/gains", tags=["gains"])


def gains_view(runtime: Runtime) -> dict:
    config = runtime.config
    return {
        "version": runtime.gains_version,
        "gains": runtime.gains.to_dict(),
        "bounds": {g.key: {"kp": [0.0, g.kp_max], "kd": [0.0, g.kd_max]} for g in config.groups},
    }


def validate_gains(config: RobotConfig, body: dict[str, GroupGainsIn], *, whole: bool) -> dict:
    """Check every field against its bounds; a 422 names each bad one; nothing is half-applied.

    Returns the changes as ``{group: {kp?, kd?}}``; ``whole`` demands every group and field (PUT).
    """
    errors = []
    keys = set(config.group_keys)
    for key, value in body.items():
        if key not in keys:
            errors.append({"loc": ["body", key], "type": "unknown_group",
                           "msg": f"unknown joint group {key!r}; valid: {', '.join(config.group_keys)}"})
            continue
        g = config.group(key)
        for field, hi in (("kp", g.kp_max), ("kd", g.kd_max)):
            v = getattr(value, field)
            if v is None:
                if whole:
                    errors.append({"loc": ["body", key, field], "type": "missing", "msg": "Field required"})
                continue
            if v > hi:
                errors.append({"loc": ["body", key, field], "type": "less_than_equal",
                               "msg": f"{key}.{field} = {v:g} is outside its bounds [0, {hi:g}]"})
    if whole:
        for key in config.group_keys:
            if key not in body:
                errors.append({"loc": ["body", key], "type": "missing", "msg": "Field required (PUT takes the "
                               "whole set; use PATCH for some groups)"})
    if errors:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, errors)
    return {k: {f: v for f, v in (("kp", m.kp), ("kd", m.kd)) if v is not None} for k, m in body.items()}


@router.get("")
def get_gains(runtime: RuntimeDep) -> dict:
    """Current gains, their version, and each group's bounds."""
    return gains_view(runtime)


@router.put("", dependencies=[TokenDep])
async def put_gains(runtime: RuntimeDep, body: dict[str, GroupGainsIn] = Body(...)) -> dict:  # noqa: B008
    """Replace the whole set."""
    gains = Gains(runtime.config, validate_gains(runtime.config, body, whole=True))
    await run_command(runtime.set_gains(gains, source="api:put"))
    return gains_view(runtime)


@router.patch("", dependencies=[TokenDep])
async def patch_gains(runtime: RuntimeDep, body: dict[str, GroupGainsIn] = Body(...)) -> dict:  # noqa: B008
    """Change some groups (and some of kp/kd); the rest stay."""
    changes = validate_gains(runtime.config, body, whole=False)
    await run_command(runtime.patch_gains(changes, source="api:patch"))
    return gains_view(runtime)


@router.get("/log")
def gains_log(runtime: RuntimeDep) -> list[dict]:
    """Every change: version, simulation/robot time [s], wall time, source, gains."""
    return [c.__dict__ for c in list(runtime.gains_log)]


priority_router = APIRouter(prefix="/api/priority", tags=["gains"])


class PriorityIn(Strict):
    enabled: bool | None = None
    start_m: float | None = Field(None, ge=0, le=0.2, allow_inf_nan=False)
    full_m: float | None = Field(None, ge=0, le=0.2, allow_inf_nan=False)


@priority_router.get("")
def get_priority(runtime: RuntimeDep) -> dict:
    """Strategy priority: ankle alone deep inside the polygon, hip and arms blended in near its edge."""
    return runtime.controller.priority.__dict__.copy()


@priority_router.patch("", dependencies=[TokenDep])
async def patch_priority(runtime: RuntimeDep, body: PriorityIn) -> dict:
    current = runtime.controller.priority
    try:
        new = replace(current, **{k: v for k, v in body.model_dump().items() if v is not None})
    except ConfigError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            [{"loc": ["body", "full_m"], "type": "value_error", "msg": str(exc)}]) from None
    return await run_command(runtime.set_priority(new))
