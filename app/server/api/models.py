"""Pydantic models of the HTTP edge. Inside, frozen dataclasses carry the values."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from backends.base import BallPush, PushRequest

Finite = Field(allow_inf_nan=False)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class GroupGainsIn(Strict):
    kp: float | None = Field(None, ge=0, allow_inf_nan=False, description="[rad/m]")
    kd: float | None = Field(None, ge=0, allow_inf_nan=False, description="[rad*s/m]")


class PushIn(Strict):
    """A push: give ``impulse_Ns`` or ``force_N``; 0 deg pushes the robot forward."""

    impulse_Ns: float | None = Field(None, ge=0, le=100, allow_inf_nan=False)
    force_N: float | None = Field(None, ge=0, le=1000, allow_inf_nan=False)
    duration_s: float = Field(0.1, ge=0.001, le=5, allow_inf_nan=False)
    direction_deg: float = Field(0.0, ge=-360, le=360, allow_inf_nan=False)
    body: str | None = Field(None, max_length=100)
    point: tuple[float, float, float] | None = None

    @model_validator(mode="after")
    def _one_of(self) -> PushIn:
        if (self.impulse_Ns is None) == (self.force_N is None):
            raise ValueError("give exactly one of impulse_Ns or force_N")
        if self.point is not None and not all(math.isfinite(v) and abs(v) < 10 for v in self.point):
            raise ValueError("point must be three finite numbers in metres")
        return self

    def to_request(self) -> PushRequest:
        return PushRequest(impulse=self.impulse_Ns, force=self.force_N, duration=self.duration_s,
                           direction_deg=self.direction_deg, body=self.body, point=self.point)


class BallIn(Strict):
    mass_kg: float = Field(ge=0.01, le=10, allow_inf_nan=False)
    length_m: float = Field(ge=0.1, le=3, allow_inf_nan=False)
    angle_deg: float = Field(gt=0, le=120, allow_inf_nan=False)
    direction_deg: float = Field(0.0, ge=-360, le=360, allow_inf_nan=False)

    def to_ball(self) -> BallPush:
        return BallPush(mass=self.mass_kg, length=self.length_m, angle_deg=self.angle_deg,
                        direction_deg=self.direction_deg)


StrategyName = Literal["ankle", "hip", "arm", "step"]
PAPER_STRATEGIES: tuple[StrategyName, ...] = ("ankle", "hip", "arm")
"""The paper's three and our stepping strategy (experimental)."""


class ControllerIn(Strict):
    enabled: bool | None = None
    strategies: list[StrategyName] | None = Field(None, max_length=4)


class TrialIn(Strict):
    seconds: float = Field(4.0, ge=0.5, le=30, allow_inf_nan=False)
    label: str = Field("", max_length=100)


class ExperimentIn(Strict):
    """A headless push test in its own simulation (the push-test CLI's options)."""

    push: PushIn | None = None
    ball: BallIn | None = None
    controller: bool = True
    strategies: list[StrategyName] = Field(default_factory=lambda: list(PAPER_STRATEGIES), max_length=4)
    gains: dict[str, GroupGainsIn] | None = Field(None, description="whole set; the live gains when omitted")
    seconds: float = Field(4.0, ge=1.0, le=30, allow_inf_nan=False)

    @model_validator(mode="after")
    def _one_push(self) -> ExperimentIn:
        if (self.push is None) == (self.ball is None):
            raise ValueError("give exactly one of push or ball")
        return self


class PresetIn(Strict):
    gains: dict[str, GroupGainsIn] | None = Field(None, description="the live gains when omitted")
