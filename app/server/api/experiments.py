"""Headless push tests in their own simulation, in a worker process, leaving the live one untouched."""

from __future__ import annotations

import asyncio
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

from fastapi import APIRouter, HTTPException, Request, status

from app.lab.pushtest import run_push_test_plain
from app.server.api.deps import RuntimeDep, TokenDep
from app.server.api.gains import validate_gains
from app.server.api.models import ExperimentIn
from controller.gains import Gains

router = APIRouter(prefix="/api/experiments", tags=["experiments"])


def die_with_parent() -> None:
    """Pool initializer: on Linux, the worker gets SIGTERM when the server process dies, so a
    killed server leaves no simulation running on its own."""
    import contextlib
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def experiment_pool(request: Request) -> ProcessPoolExecutor:
    pool = getattr(request.app.state, "experiment_pool", None)
    if pool is None:
        # spawn: the worker never inherits the server's threads (uvicorn, the control loop).
        pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=die_with_parent)
        request.app.state.experiment_pool = pool
    return pool


@router.post("", dependencies=[TokenDep])
async def run_experiment(request: Request, runtime: RuntimeDep, body: ExperimentIn) -> dict:
    """Run one push test (the ``pushlab push-test`` JSON comes back) on the simulation the live one
    runs (nominal or identified: ``GET /api/plant``). Gains default to the live ones."""
    config = runtime.config
    gains = (Gains(config, validate_gains(config, body.gains, whole=True)) if body.gains is not None
             else runtime.gains)
    push = None
    if body.push is not None:
        push = {"impulse": body.push.impulse_Ns, "force": body.push.force_N, "duration": body.push.duration_s,
                "direction_deg": body.push.direction_deg, "body": body.push.body, "point": body.push.point}
    ball = None
    if body.ball is not None:
        ball = {"mass": body.ball.mass_kg, "length": body.ball.length_m, "angle_deg": body.ball.angle_deg,
                "direction_deg": body.ball.direction_deg}
    loop = asyncio.get_running_loop()
    try:
        return await loop.run_in_executor(experiment_pool(request), run_push_test_plain, config, push, ball,
                                          body.controller, list(body.strategies), gains.to_dict(), body.seconds,
                                          request.app.state.plants.active())
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
