"""Do these gains stand still on a real bus? The robot unpushed in the simulation with a few
milliseconds of command latency.

Gains tuned in a simulation that acts on each command at once can have no delay margin: with
the 3-4 ms a Dynamixel bus puts between a reading and the servos acting (docs/hardware.md) the
controller and the robot go into a limit cycle, unpushed, the arms swinging (``surena_mini``'s
defaults: 0.5 mm of CP at 4 ms, 6.9 mm at 6 ms in the simulation, 16-18 mm on the virtual
robot's wire; ``research/latency_limit_cycle.py``). The check stands the robot
:data:`STAND_S` with :data:`LATENCY_S` (the wire's latency and a margin) through the plant's
command latency, exact sensors, in an unpushed push test, and reads the estimated CP error's standard deviation over the
second half and the group output that swings the most.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.lab.pushtest import TRACE, PushTestSpec, run_push_test_traced
from backends.base import PushRequest
from backends.mujoco_backend import build_model
from backends.plant import plant_from_dict
from controller.config import RobotConfig
from controller.gains import Gains

LATENCY_S = 0.006
"""The command latency the check stands the robot with: 3-4 ms measured on the virtual robot's
wire (its elbow's step matched 4 ms best), and a margin."""
STAND_S = 4.0
STILL_M = 0.003
"""A CP error standard deviation over this is a limit cycle (gains that hold read a millimetre
or less: ``gains-hardware.toml`` 0.0-1.2 mm at 4 and 10 ms)."""


@dataclass(frozen=True)
class DelayCheck:
    latency_s: float
    cp_std_m: float
    """The estimated CP error's standard deviation over the second half, the larger axis [m]."""
    group: str
    """The group whose output swings the most."""
    output_std: float
    """Its output's standard deviation [rad]."""

    @property
    def still(self) -> bool:
        return self.cp_std_m <= STILL_M

    def message(self) -> str:
        head = (f"with {1000 * self.latency_s:.0f} ms of command latency (a Dynamixel bus's 3-4 ms and a margin) "
                f"unpushed, the CP error's std is {1000 * self.cp_std_m:.1f} mm")
        if self.still:
            return f"{head}: the gains stand still"
        return (f"{head} and {self.group}'s output swings {self.output_std:.2f} rad: these gains go into a limit "
                "cycle on a real bus; use gains tuned with the latency (pushlab tune, realism on, or --plant "
                "an identified plant), as surena_mini's gains-hardware.toml was")


def delay_check(config: RobotConfig, gains: Gains | None = None, *, latency_s: float = LATENCY_S,
                seconds: float = STAND_S) -> DelayCheck:
    plant = plant_from_dict({"bus": {"command_latency_s": latency_s}}, config, build_model(config, shared=True))
    result, names, rows = run_push_test_traced(config, PushTestSpec(
        push=PushRequest(impulse=0.0, duration=0.1), gains=gains, seconds=seconds, plant=plant))
    if result.fell_at_s is not None:
        return DelayCheck(latency_s, math.inf, "", math.inf)
    col = {n: k for k, n in enumerate(names)}
    half = rows[len(rows) // 2:]
    err = half[:, [col["cp_est_x"], col["cp_est_y"]]] - half[:, [col["cp_ref_x"], col["cp_ref_y"]]]
    outputs = half[:, TRACE["offsets"]]
    stds = np.nanstd(outputs, axis=0)
    k = int(np.argmax(stds))
    return DelayCheck(latency_s, float(np.max(np.nanstd(err, axis=0))), config.group_keys[k], float(stds[k]))
