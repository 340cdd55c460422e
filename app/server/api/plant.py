"""The identified plant and the switch between the nominal and the identified simulation."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, status
from pydantic import Field

from app.server.api.deps import RuntimeDep, TokenDep, run_command
from app.server.api.models import Strict
from app.server.plants import PlantError, Plants
from controller.errors import ConfigError

router = APIRouter(prefix="/api", tags=["plant"])


def get_plants(request: Request) -> Plants:
    return request.app.state.plants


PlantsDep = Annotated[Plants, Depends(get_plants)]


class PlantIn(Strict):
    """What ``pushlab identify --json`` prints: the plant, and how it was found."""

    plant: dict[str, Any] = Field(description="a plant file's keys (servo, bus, imu, joints, torso, source)")
    identified: list[str] = Field(default_factory=list, max_length=200)
    not_identified: list[str] = Field(default_factory=list, max_length=200)
    fit: dict[str, dict[str, float]] = Field(default_factory=dict, description="per experiment: its values and error")
    origin: str | None = Field(None, max_length=200, description="where it came from, for people")


class SimulationIn(Strict):
    plant: Literal["nominal", "identified"]


@router.get("/plant")
def get_plant(plants: PlantsDep) -> dict:
    """The identified plant (null if none) beside the model's values, its fit, and which simulation runs."""
    return plants.to_dict()


@router.put("/plant", dependencies=[TokenDep])
def put_plant(plants: PlantsDep, body: PlantIn) -> dict:
    """Take an identified plant (the simulation running is not switched: POST /api/simulation)."""
    data = {**body.plant, "identified": body.identified, "not_identified": body.not_identified, "fit": body.fit}
    try:
        plants.from_data(data, origin=body.origin or "PUT /api/plant")
    except ConfigError as exc:
        # plant_from_dict names the key ("plant.servo.l_knee.stiffness_Nm_per_rad: ..."); nothing changed
        where = str(exc).split(":", 1)[0]
        loc = ["body", where if where.startswith("plant") else "plant"]
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            [{"loc": loc, "type": "value_error", "msg": str(exc)}]) from None
    return plants.to_dict()


@router.post("/simulation", dependencies=[TokenDep])
async def switch_simulation(runtime: RuntimeDep, plants: PlantsDep, body: SimulationIn) -> dict:
    """Run the live simulation on the nominal model or on the identified plant, keeping the gains
    (a reset: trials running are aborted). 409 off the simulation, or with no plant."""
    try:
        fut = plants.switch(runtime, body.plant)
    except PlantError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return await run_command(fut, timeout=15.0)
