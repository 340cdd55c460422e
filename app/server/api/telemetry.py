"""Recorded telemetry of the last seconds as CSV, JSON or MCAP (Foxglove)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import PlainTextResponse, Response, StreamingResponse

from app.server.api.deps import RuntimeDep
from app.server.recording import complete_length, read_bytes
from app.server.telemetry import iter_json, to_csv, to_mcap

router = APIRouter(prefix="/api", tags=["telemetry"])


@router.get("/telemetry")
def telemetry(runtime: RuntimeDep, seconds: float = Query(10.0, gt=0, le=600, allow_inf_nan=False),
              format: Literal["csv", "json", "mcap"] = "json") -> Response:  # noqa: A002
    n = int(round(seconds / runtime.config.control_period_s))
    rows = runtime.telemetry.last(n)
    cols = runtime.telemetry.columns
    name = f"pushlab-{runtime.config.name}-telemetry"
    if format == "csv":
        return PlainTextResponse(to_csv(cols, rows), media_type="text/csv",
                                 headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})
    if format == "mcap":
        return Response(to_mcap(cols, rows, robot=runtime.config.name), media_type="application/octet-stream",
                        headers={"Content-Disposition": f'attachment; filename="{name}.mcap"'})
    # Streamed in chunks: one big json.dumps would hold the interpreter lock (and the control
    # loop) for milliseconds.
    return StreamingResponse(iter_json(cols, rows), media_type="application/json")


@router.get("/recordings")
def recordings(request: Request) -> list[dict]:
    """Telemetry recordings on disk (written as they happen; newest last)."""
    directory = request.app.state.settings.data_dir / "recordings"
    files = sorted(directory.glob("*.csv"), key=lambda p: p.stat().st_mtime) if directory.is_dir() else []
    return [{"name": p.name, "bytes": p.stat().st_size} for p in files]


@router.get("/recordings/{name}")
def recording(request: Request, name: str) -> Response:
    directory = request.app.state.settings.data_dir / "recordings"
    path = directory / name
    if "/" in name or name.startswith(".") or not name.endswith(".csv") or not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no recording {name!r}")
    # The recorder may be appending to this file now: serve it as it is at this moment, up to
    # its last complete row, with a Content-Length that matches what is sent.
    f = path.open("rb")
    length = complete_length(f)
    return StreamingResponse(read_bytes(f, length), media_type="text/csv",
                             headers={"Content-Length": str(length),
                                      "Content-Disposition": f'attachment; filename="{name}"'})
