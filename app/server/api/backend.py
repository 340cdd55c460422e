"""Hardware: arm/disarm, and switching backends live (simulation <-> the real bus)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import Field

from app.server.api.deps import RuntimeDep, TokenDep, run_command
from app.server.api.models import Strict
from controller.errors import PushlabError

router = APIRouter(prefix="/api", tags=["backend"])


class BackendIn(Strict):
    backend: Literal["mujoco", "dynamixel"]
    device: str | None = Field(None, max_length=200, description="the Dynamixel bus; the robot config's when omitted")


@router.get("/backend")
def get_backend(runtime: RuntimeDep) -> dict:
    snap = runtime.snapshot
    return {"backend": runtime.backend_name, "armed": snap.armed, "status": snap.backend_status,
            "error": snap.error}


@router.post("/backend", dependencies=[TokenDep])
async def switch_backend(request: Request, runtime: RuntimeDep, body: BackendIn) -> dict:
    """Stop the current backend safely and start another, keeping the gains. A hardware
    backend starts disarmed (torque off): arm it with POST /api/arm."""
    try:
        factory = request.app.state.make_backend(body.backend, body.device)
    except PushlabError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    result = await run_command(runtime.switch_backend(factory, body.backend), timeout=15.0)
    return {**result, "gains_version": runtime.gains_version}


class ServoGainsIn(Strict):
    p: int | None = Field(None, ge=0, le=16383)
    i: int | None = Field(None, ge=0, le=16383)
    d: int | None = Field(None, ge=0, le=16383)


@router.put("/servo-gains", dependencies=[TokenDep])
async def servo_gains(runtime: RuntimeDep, body: dict[str, ServoGainsIn]) -> dict:
    """The servos' own position P/I/D gains per joint group (hardware; 409 in simulation)."""
    unknown = [k for k in body if k not in runtime.config.group_keys]
    if unknown:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            [{"loc": ["body", k], "type": "unknown_group",
                              "msg": f"unknown joint group {k!r}; valid: {', '.join(runtime.config.group_keys)}"}
                             for k in unknown])
    changes = {k: {f: v for f, v in g.model_dump().items() if v is not None} for k, g in body.items()}
    return await run_command(runtime.set_servo_gains(changes), timeout=5.0)


@router.post("/arm", dependencies=[TokenDep])
async def arm(runtime: RuntimeDep) -> dict:
    """Torque on (hardware), holding the present pose first."""
    return await run_command(runtime.arm(), timeout=5.0)


@router.post("/disarm", dependencies=[TokenDep])
async def disarm(runtime: RuntimeDep) -> dict:
    """Torque off (hardware)."""
    return await run_command(runtime.disarm())
