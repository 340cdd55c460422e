"""What the runtime publishes each tick: an immutable :class:`Snapshot` and gain changes."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

import numpy as np

from app.server.timing import LoopStats
from controller.stepping import StepPlan


@dataclass(frozen=True)
class Snapshot:
    """The latest state, immutable. Arrays are world frame, SI units."""

    time: float
    tick: int
    com: np.ndarray
    cp_est: np.ndarray
    cp_true: np.ndarray | None
    cp_ref: np.ndarray
    cop: np.ndarray | None
    cmp_est: np.ndarray
    cmp_true: np.ndarray | None
    support_polygon: np.ndarray
    support_polygon_true: np.ndarray | None
    fallen: bool
    tilt: float
    controller_enabled: bool
    strategies: tuple[str, ...]
    gains_version: int
    estop: bool
    push_force: np.ndarray | None
    group_output: dict[str, float]
    q: np.ndarray
    loop: LoopStats
    backend: str
    status: str
    error: str | None
    trial: dict | None
    body_poses: np.ndarray | None = None
    armed: bool | None = None
    backend_status: dict | None = None
    blend: float = 1.0
    capture_region: np.ndarray | None = None
    step: dict | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready dict (computed once per snapshot)."""
        cached = self._cache.get("dict")
        if cached is not None:
            return cached

        def arr(a: np.ndarray | None) -> list | None:
            if a is None:
                return None
            a = np.asarray(a, dtype=float)
            if not np.all(np.isfinite(a)):
                return None
            return a.round(6).tolist()

        out = {
            "time": round(self.time, 4), "tick": self.tick, "com": arr(self.com), "cp_est": arr(self.cp_est),
            "cp_true": arr(self.cp_true), "cp_ref": arr(self.cp_ref), "cop": arr(self.cop),
            "cmp_est": arr(self.cmp_est), "cmp_true": arr(self.cmp_true),
            "support_polygon": arr(self.support_polygon), "support_polygon_true": arr(self.support_polygon_true),
            "fallen": self.fallen, "tilt": round(self.tilt, 5), "controller_enabled": self.controller_enabled,
            "strategies": list(self.strategies), "gains_version": self.gains_version, "estop": self.estop,
            "push_force": arr(self.push_force), "group_output": {k: round(v, 5) for k, v in self.group_output.items()},
            "loop": self.loop.__dict__, "backend": self.backend, "status": self.status, "error": self.error,
            "trial": self.trial, "armed": self.armed, "backend_status": self.backend_status,
            "blend": round(self.blend, 3), "capture_region": arr(self.capture_region), "step": self.step,
        }
        self._cache["dict"] = out
        return out

    def to_json(self) -> str:
        """The JSON text of :meth:`to_dict` (computed once per snapshot, shared by all clients)."""
        cached = self._cache.get("json")
        if cached is None:
            cached = self._cache["json"] = json.dumps(self.to_dict(), separators=(",", ":"))
        return cached


@dataclass(frozen=True)
class GainsChange:
    version: int
    time: float
    wall_time: float
    source: str
    gains: dict


def fault_kind(fault: str | None) -> str | None:
    """A sensor fault without its measured values: "encoder jump on joint 4: 0.371 rad in one
    tick" and the same joint's 0.398 rad next tick are one fault, logged once, and so are the
    counts of a frozen IMU (a new event each tick would flush the event log in seconds)."""
    return None if fault is None else re.sub(r"[-+]?\d+\.\d+|\d+ identical", "#", fault)




def status_of_backend(backend: object) -> dict | None:
    """A hardware backend's bus status (failed cycles, servo errors), or None."""
    status = getattr(backend, "status", None)
    return status() if callable(status) else None


def status_of(*, fault: bool, estop: bool, armed: bool | None, fallen: bool, recovering: bool) -> str:
    """The one word the dashboard and ``/api/state`` show, most urgent first."""
    if fault:
        return "sensor fault"
    if estop:
        return "e-stop"
    if armed is False:
        return "disarmed"
    if fallen:
        return "fell"
    return "recovering" if recovering else "standing"


def step_dict(plan: StepPlan | None) -> dict | None:
    """A step under way as JSON (world frame, metres), or None."""
    if plan is None:
        return None
    return {"phase": plan.phase, "swing_foot": plan.swing_foot,
            "target_xy": [round(float(v), 4) for v in plan.target_xy],
            "foot_polygon": plan.foot_polygon.round(4).tolist(), "progress": round(plan.progress, 3),
            "steps": plan.steps}
