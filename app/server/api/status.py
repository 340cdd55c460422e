"""Health, the robot description and the live state."""

from __future__ import annotations

from fastapi import APIRouter, Query, Request, Response

from app.server.api.deps import RuntimeDep
from app.server.api.responses import RobotOut, StateOut
from controller.config import RobotConfig
from controller.limits import capture_limits

router = APIRouter(prefix="/api", tags=["status"])


@router.get("/health")
def health(runtime: RuntimeDep) -> dict:
    snap = runtime._snapshot  # noqa: SLF001 - may be None while starting
    return {"status": "ok" if snap is not None and snap.error is None else ("starting" if snap is None else "error"),
            "robot": runtime.config.name, "backend": runtime.backend_name,
            "time": snap.time if snap else None, "error": snap.error if snap else None}


@router.get("/ui")
def ui(request: Request) -> dict:
    """What the page at / needs: whether the viser dashboard runs (at /viser/), whether a token is needed."""
    settings = request.app.state.settings
    dashboard = getattr(request.app.state, "dashboard", None)
    return {"viser_path": "/viser/" if dashboard is not None else None, "browser_ui": settings.browser_ui,
            "token_required": settings.require_token(),
            "dashboard_fps": round(dashboard.fps, 1) if dashboard is not None else None,
            "cameras": dashboard.cameras() if dashboard is not None else []}


@router.get("/loop")
def loop(runtime: RuntimeDep, seconds: float = Query(10.0, gt=0, le=20)) -> dict:
    """The control loop's period and step-cost statistics over the last ``seconds`` (at most 20 s)."""
    ticks = max(1, round(seconds / runtime.config.control_period_s))
    return {"seconds": seconds, **runtime.timer.window(ticks).__dict__}


@router.get("/loop/stalls")
def loop_stalls(runtime: RuntimeDep) -> dict:
    """The loop's periods over 15 ms (the last 500) with what filled each: the control step,
    publishing, a late wake-up, commands, garbage collection, page faults, the kernel; and the
    control thread's scheduling class (``fifo 10``, ``nice -10``)."""
    return {**runtime.timer.stalls.report(), "scheduling": runtime.timer.scheduling}


def _stepping_view(config: RobotConfig) -> dict | None:
    """Where the stepping strategy may put a foot, and which file's profile it runs."""
    sc = config.stepping
    if sc is None:
        return None
    back = sc.toward(back=True)
    return {"max_forward_m": sc.max_forward_m, "max_backward_m": back.max_backward_m,
            "lateral_steps": sc.lateral_steps, "max_steps": sc.max_steps, "backward_profile": sc.backward is not None,
            # A keyframed step plays a searched motion instead of planning the swing.
            "keyframed": {"forward": bool(sc.keyframes), "backward": bool(back.keyframes)},
            "file": str(config.stepping_path) if config.stepping_path else None}


@router.get("/robot", response_model=RobotOut)
def robot(request: Request, runtime: RuntimeDep) -> dict:
    """Name, joints (limits, nominal), joint groups (signs, gain bounds), foot polygon, capture limits."""
    config, rm = runtime.config, runtime.rm
    cached = getattr(request.app.state, "robot_view", None)
    if cached is None:
        limits = capture_limits(config, rm)
        cached = {
            "name": config.name,
            "description": config.description,
            "control_period_s": config.control_period_s,
            "mass_kg": rm.total_mass,
            "com_height_m": rm.standing_pose().com_height,
            "joints": [{"name": j, "min_rad": float(lo), "max_rad": float(hi), "nominal_rad": float(q0)}
                       for j, lo, hi, q0 in zip(config.joints, rm.q_min, rm.q_max, rm.q_nominal, strict=True)],
            "groups": [{"key": g.key, "plane": g.plane, "name": g.name, "strategy": g.strategy,
                        "joints": dict(zip(g.joints, g.signs, strict=True)),
                        "kp": {"default": g.kp_default, "min": 0.0, "max": g.kp_max},
                        "kd": {"default": g.kd_default, "min": 0.0, "max": g.kd_max}} for g in config.groups],
            "foot_polygon": runtime.standing_polygon().tolist(),
            "capture_limits": limits.to_dict(),
            "stepping": _stepping_view(config),
        }
        request.app.state.robot_view = cached  # computed once per server
    return cached


@router.get("/state", response_class=Response,
            responses={200: {"model": StateOut, "description": "the latest snapshot"}})
async def state(runtime: RuntimeDep) -> Response:
    """The latest snapshot (world frame, SI units).

    The JSON text is made once per snapshot and shared with the WebSocket stream; a poll
    costs the control loop almost nothing (no per-request encoding, no thread hop)."""
    return Response(content=runtime.snapshot.to_json(), media_type="application/json")


@router.get("/events")
def events(runtime: RuntimeDep, since: float = Query(0.0, allow_inf_nan=False)) -> list[dict]:
    """Falls, sensor faults, simulation resets, halts and backend switches (newest last)."""
    return [e for e in runtime.events if e["wall_time"] > since]
