"""Scored trials: record a window, find the push onset, score recovery."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from app.server.api.deps import RuntimeDep, TokenDep, run_command
from app.server.api.models import TrialIn
from app.server.api.responses import TrialOut

router = APIRouter(prefix="/api/trials", tags=["trials"])


@router.post("", dependencies=[TokenDep], status_code=status.HTTP_201_CREATED, response_model=TrialOut)
async def start_trial(runtime: RuntimeDep, body: TrialIn) -> dict:
    """Start recording now for ``seconds``; push the robot (by hand, or POST /api/push) meanwhile."""
    return await run_command(runtime.start_trial(body.seconds, body.label))


@router.get("", response_model=list[TrialOut])
def list_trials(runtime: RuntimeDep) -> list[dict]:
    return runtime.trials.summaries()


@router.get("/{trial_id}", response_model=TrialOut)
def get_trial(runtime: RuntimeDep, trial_id: int) -> dict:
    """Metrics and the recorded trace."""
    trial = runtime.trials.get(trial_id)
    if trial is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no trial {trial_id}")
    return trial.full()
