"""Each balance group's sign, checked by its response in closed loop (docs/control.md, "Signs").

A group's sign makes its law answer a CP error by moving the CP back to the reference. On a
position-controlled robot the quickest reaction (the CoP or CMP in the first ticks) can point
the other way from what the group achieves over the recovery, so the sign is judged by the
outcome: the group, with the ankles of its plane (the ankles alone for an ankle group), answers
a small push both ways, once with its signs as configured and once flipped, and the CP error
integrated over the run says which sign brings the CP back; a fall counts as endless error.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from app.lab.pushtest import PushTestSpec, run_push_test
from backends.base import PushRequest
from controller.config import RobotConfig
from controller.gains import Gains
from controller.limits import capture_limits

PUSH_SHARE = 0.5
"""The push, as a share of the ankle-only limit of its direction (0.1 s pushes)."""
GAIN_SHARE = 1.0
"""The groups' gains, as a share of the configured defaults (a group with no gains is not judged)."""
SECONDS = 2.5
CLEAR = 1.1
"""One sign is clearly better when its error is this many times smaller (or the other fell)."""


@dataclass(frozen=True)
class SignResponse:
    group: str
    error_configured: float
    """CP error integrated over the run [m*s], both push directions, signs as configured (inf: fell)."""
    error_flipped: float
    """The same with every sign of the group flipped."""
    push_Ns: float

    @property
    def agrees(self) -> bool:
        """Whether the configured signs do at least as well as the flipped ones."""
        return self.error_configured <= self.error_flipped

    @property
    def clear(self) -> bool:
        """Whether the two differ enough to tell (one fell, or CLEAR times the error)."""
        lo, hi = sorted((self.error_configured, self.error_flipped))
        return math.isinf(hi) and not math.isinf(lo) or (not math.isinf(hi) and hi > CLEAR * max(lo, 1e-12))


def _error(config: RobotConfig, gains: Gains, push: PushRequest) -> float:
    result = run_push_test(config, PushTestSpec(push=push, gains=gains, seconds=SECONDS))
    return math.inf if result.fell_at_s is not None else result.cp_error_integral_m_s


def check_group(config: RobotConfig, key: str) -> SignResponse:
    """The closed-loop response of group ``key``, its signs as configured and flipped."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a model without a floor was reported where it was loaded
        return _check_group(config, key)


def _check_group(config: RobotConfig, key: str) -> SignResponse:
    group = config.group(key)
    ankle = f"{group.plane}.ankle"
    active = {key, ankle} & set(config.group_keys)
    defaults = Gains.defaults(config).to_dict()
    gains_of = {k: ({"kp": GAIN_SHARE * v["kp"], "kd": GAIN_SHARE * v["kd"]} if k in active else {"kp": 0.0, "kd": 0.0})
                for k, v in defaults.items()}
    directions = (0.0, 180.0) if group.plane == "sagittal" else (90.0, 270.0)
    lim = capture_limits(config, directions_deg=directions, duration_s=0.1)
    pushes = [PushRequest(impulse=PUSH_SHARE * d.ankle_Ns, duration=0.1, direction_deg=d.direction_deg)
              for d in lim.directions]
    errors = []
    for flip in (1, -1):
        flipped = config.with_signs_flipped(key, flip)
        gains = Gains(flipped, gains_of)
        errors.append(sum(_error(flipped, gains, p) for p in pushes))
    return SignResponse(group=key, error_configured=errors[0], error_flipped=errors[1],
                        push_Ns=float(np.mean([p.impulse_ns for p in pushes])))


def sign_order(config: RobotConfig) -> list[str]:
    """The groups, ankles first (the others are checked beside them)."""
    return sorted(config.group_keys, key=lambda k: (not k.endswith(".ankle"), config.group_keys.index(k)))


def measure_signs(config: RobotConfig) -> list[SignResponse]:
    """Every group's closed-loop response, ankles first."""
    return [check_group(config, key) for key in sign_order(config)]
