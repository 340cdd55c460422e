"""Actions: push, reset, e-stop, controller on/off and strategies."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from app.server.api.deps import RuntimeDep, TokenDep, run_command
from app.server.api.models import ControllerIn, PushIn

router = APIRouter(prefix="/api", tags=["control"], dependencies=[TokenDep])


@router.post("/push")
async def push(runtime: RuntimeDep, body: PushIn) -> dict:
    """Push the simulated robot (409 on hardware: pushes there are physical)."""
    if not runtime.is_simulation:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            "this is a real robot: pushes are physical (push it by hand or with a ball); "
                            "start a trial with POST /api/trials to score one")
    try:
        request = body.to_request()
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    if request.body is not None and not runtime.has_body(request.body):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            [{"loc": ["body", "body"], "type": "value_error",
                              "msg": f"no robot body named {request.body!r}"}])
    return await run_command(runtime.push(request))


@router.post("/reset")
async def reset(runtime: RuntimeDep) -> dict:
    """Stand the simulated robot up again in its nominal pose."""
    return await run_command(runtime.reset())


@router.post("/estop")
async def estop(runtime: RuntimeDep) -> dict:
    """Stop driving now: hold position (simulation) or torque off (hardware)."""
    return await run_command(runtime.estop())


@router.post("/estop/release")
async def estop_release(runtime: RuntimeDep) -> dict:
    return await run_command(runtime.estop_release())


@router.post("/controller")
async def controller(runtime: RuntimeDep, body: ControllerIn) -> dict:
    """Turn the controller on or off and choose the strategies (ankle, hip, arm)."""
    strategies = frozenset(body.strategies) if body.strategies is not None else None
    return await run_command(runtime.set_controller(body.enabled, strategies))
