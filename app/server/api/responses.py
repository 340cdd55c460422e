"""What the API answers, as pydantic models: ``/openapi.json`` describes each response.

World frame, SI units: positions [m] as ``[x, y]`` (or ``[x, y, z]``), angles [rad], times [s].
A value the robot does not have (the simulation's truth on hardware, a NaN) is null.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from app.server.timing import LoopStats

XY = list[float]


class StepOut(BaseModel):
    """A step under way (the stepping strategy)."""

    phase: str = Field(description="swing or landing")
    swing_foot: int = Field(description="index into the robot's feet")
    target_xy: XY
    foot_polygon: list[XY]
    progress: float = Field(description="0..1 through the phase")
    steps: int = Field(description="steps since the last reset")


class StateOut(BaseModel):
    """The latest snapshot of the robot, the controller and the loop (``GET /api/state``, and
    each frame of ``/ws/telemetry``)."""

    time: float = Field(description="simulation or robot time [s]")
    tick: int
    com: list[float] | None = Field(description="centre of mass [m], (3,)")
    cp_est: XY | None = Field(description="estimated capture point (encoders + IMU)")
    cp_true: XY | None = Field(description="the simulation's true CP; null on hardware")
    cp_ref: XY | None
    cop: XY | None = Field(description="true centre of pressure (simulation)")
    cmp_est: XY | None
    cmp_true: XY | None
    support_polygon: list[XY] | None
    support_polygon_true: list[XY] | None
    fallen: bool
    tilt: float = Field(description="trunk tilt [rad]")
    controller_enabled: bool
    strategies: list[str]
    gains_version: int
    estop: bool
    push_force: list[float] | None = Field(description="the push acting now [N], (3,)")
    group_output: dict[str, float] = Field(description="each joint group's law output [rad]")
    loop: LoopStats = Field(description="the control loop's timing")
    backend: str
    status: str = Field(description="standing, recovering, fell, e-stop, disarmed, halted, sensor fault")
    error: str | None
    trial: dict[str, Any] | None = Field(description="the trial being recorded, or the one just done")
    armed: bool | None = Field(description="hardware: torque on; null in simulation")
    backend_status: dict[str, Any] | None = Field(description="hardware: the bus's counters and errors")
    blend: float = Field(description="weight of hip and arms under strategy priority")
    capture_region: list[XY] | None
    step: StepOut | None


class GroupOut(BaseModel):
    key: str
    plane: str
    name: str
    strategy: str
    joints: dict[str, float] = Field(description="joint -> sign")
    kp: dict[str, float] = Field(description="default, min, max [rad/m]")
    kd: dict[str, float] = Field(description="default, min, max [rad*s/m]")


class JointOut(BaseModel):
    name: str
    min_rad: float
    max_rad: float
    nominal_rad: float


class RobotOut(BaseModel):
    """The loaded robot: joints, joint groups, the standing foot polygon, limits, stepping."""

    model_config = {"extra": "allow"}

    name: str
    description: str
    control_period_s: float
    mass_kg: float
    com_height_m: float
    joints: list[JointOut]
    groups: list[GroupOut]
    foot_polygon: list[XY]
    capture_limits: dict[str, Any]
    stepping: dict[str, Any] | None


class TrialOut(BaseModel):
    """A scored trial (its summary; ``GET /api/trials/{id}`` adds the gains and the trace)."""

    model_config = {"extra": "allow"}

    id: int
    label: str
    status: str = Field(description="recording, done, or aborted: <why>")
    seconds: float
    start_time: float
    onset_s: float | None = Field(description="when the push was detected, from the CP error")
    gains_version: int
    strategies: list[str]
    controller: str
    pushes: list[dict[str, Any]]
    wall_time: float
    recovered: bool | None = None
    fell_at_s: float | None = None
    max_cp_error_m: float | None = None
    settle_time_s: float | None = None
    push_detected: bool | None = None
