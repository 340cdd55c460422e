"""How far calibrate's leg swings may go before the robot tips: the feet's centre of pressure.

The zero swings (:mod:`app.lab.calibrate_zero`) hold a group's goals (the thigh swing the
ankles') while the torso travels over the feet, and a robot's sway on its ankles adds to that
travel: in the simulation the 20 mm thigh swing at 0.5 Hz takes the nominal surena_mini's
centre of mass 39 mm either way and its centre of pressure 52, 0.7 of the way to its heel.
Its sway on soft ankles is slower and swings wider: random:8989's (0.66 of the model's
stiffness) resonates near 0.85 Hz, its centre of pressure moves 5.9 mm per mm of the torso's
travel at 0.5 Hz (the nominal plant's 2.5), and the 20 mm thigh swing tipped it over (random:11
too; `research/zero_tip.py`).

So each swing is sized from a short small one first (:func:`fitting_size`), and stopped where
the centre of pressure comes near the soles' edge all the same (:func:`tip_watch`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import mujoco
import numpy as np

from app.lab.trace import Trace
from controller.model import RobotModel
from controller.types import Observation

TIP_PLAN = 0.75
"""A swing's travel is the one whose centre of pressure, as the small swing scales up, comes
this share of the way to the soles' edge at most (or the full travel, when less)."""
TIP_SHARE = 0.9
"""A swing stops where the centre of pressure comes this share of the way to the soles' edge,
before a foot rocks onto it. In the simulation the 20 mm swings reach 0.5-1.0 on thirteen
random surena_mini plants and 0.1-0.8 on the OP3's; the two that fell passed 1.5."""
PROBE_SHARE = 0.25
"""The small swing's travel, a share of the full one (5 mm on surena_mini)."""
PROBE_CYCLES = 2
"""Its whole cycles after the ramp: the sway has settled in one (its damping ratio, a position
servo's, near 0.1-0.2 on a kid-size robot)."""
SWING_TRIES = 3
SWING_SHRINK = 0.6
"""A swing stopped is made again at this share of its travel, at most ``SWING_TRIES`` times in all."""
MORE_CYCLES = 3.0
"""A swing made smaller than the full one is made for more cycles, by the square of how much
smaller (its lock-ins are noise-limited), up to this factor."""
RETURN_S = 0.5
"""From where a stopped swing left the legs back to the stand [s]: soon, before the sway carries it further."""
SETTLE_S = 2.0
G = 9.81


def smoothstep(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * (3.0 - 2.0 * s)


class TipGauge:
    """Where the feet's centre of pressure is, ahead of the ankles, from the ankles' pitch servos:
    each holds the ground's moment about its axis. Their present current says how much; where it
    is not read, their stiffness (the model's) times how far each stands off its goal, which
    reads high on a servo softer than the model's (random:8989's ankles 1.5 times). The weight's
    mean over the feet, the feet's own weight left out: in the simulation 0.85-0.95 of what the
    contacts say on surena_mini and the OP3."""

    def __init__(self, rm: RobotModel) -> None:
        m = rm.model
        d = mujoco.MjData(m)
        d.qpos[:] = rm.standing_pose().qpos
        mujoco.mj_forward(m, d)
        feet = rm.foot_body_ids.tolist()
        across = d.xpos[feet[0]] - d.xpos[feet[-1]]
        across[2] = 0.0
        across /= max(float(np.linalg.norm(across)), 1e-9)
        ahead = np.cross(across, [0.0, 0.0, 1.0])
        index = {int(j): k for k, j in enumerate(rm.joint_ids)}
        corners = rm.sole_corners_world(d)
        self.joints: list[int] = []
        signs, heel, toe = [], [], []
        for f, body in enumerate(feet):
            while body > 0:  # up from the foot, to the first joint that pitches it
                adr, num = int(m.body_jntadr[body]), int(m.body_jntnum[body])
                pitch = [j for j in range(adr, adr + num) if j in index and abs(float(d.xaxis[j] @ across)) > 0.9]
                if pitch:
                    j = pitch[-1]
                    along = (corners[rm.sole_foot == f].reshape(-1, 3) - d.xanchor[j]) @ ahead
                    self.joints.append(index[j])
                    signs.append(float(np.sign(d.xaxis[j] @ across)))
                    heel.append(float(along.min()))
                    toe.append(float(along.max()))
                    break
                body = int(m.body_parentid[body])
        self.signs = np.array(signs)
        self.heel, self.toe = (min(heel), max(toe)) if heel else (-math.inf, math.inf)
        """The soles' reach behind and ahead of the ankles [m]."""
        self.stiffness = m.actuator_gainprm[rm.actuator_ids[self.joints], 0].copy()
        self.weight = float(np.sum(m.body_mass)) * G

    def ahead(self, q: np.ndarray, held: np.ndarray, torque: np.ndarray | None = None) -> float:
        """The centre of pressure ahead of the ankles [m] (behind: negative) for the joints'
        physical readings, the goals they hold and their torques [N*m] (NaN or None: not read)."""
        k = self.joints
        if not k:
            return 0.0
        held_up = torque[k] if torque is not None and np.all(np.isfinite(torque[k])) else self.stiffness * (held[k] - q[k])
        return float(np.sum(self.signs * held_up)) / self.weight

    def share(self, x: float) -> float:
        """How far ``x`` (:meth:`ahead`) is toward the edge it is nearer: 0 over the ankles, 1 at the toe or the heel."""
        return x / self.toe if x > 0 else x / self.heel if x < 0 else 0.0


def tip_watch(gauge: TipGauge, flip: np.ndarray,
              limit: float | None = None) -> Callable[[Observation, np.ndarray, np.ndarray], str | None]:
    """A watch for :meth:`~app.lab.identify.Experimenter.run`: whether the centre of pressure
    comes past ``limit`` (default :data:`TIP_SHARE`, read when called) of the way to the soles'
    edge (``flip``: -1 for a joint that reads reversed)."""
    limit = TIP_SHARE if limit is None else limit

    def watch(obs: Observation, held: np.ndarray, torque: np.ndarray) -> str | None:
        share = gauge.share(gauge.ahead(flip * obs.q, flip * held, flip * torque))
        return f"the centre of pressure {share:.0%} of the way to the soles' edge" if share > limit else None

    return watch


def fitting_size(gauge: TipGauge, probe: Trace, flip: np.ndarray, small: float, full: float, ramp_s: float,
                 plan: float | None = None) -> float | None:
    """The travel of a swing like ``probe`` (a swing of ``small`` travel, ramped over ``ramp_s``
    up and down) whose centre of pressure, scaled up from the probe's whole cycles about their
    mean, comes ``plan`` of the way to the soles' edge at most; ``full`` where that is less;
    None where even ``small`` goes past. ``plan`` defaults to :data:`TIP_PLAN` (read when called)."""
    plan = TIP_PLAN if plan is None else plan
    held = np.where(np.isfinite(probe.held), probe.held, probe.goal) if probe.held is not None else probe.goal
    keep = (probe.t >= ramp_s) & (probe.t <= probe.t[-1] - ramp_s)  # its whole cycles
    if keep.sum() < 10:
        return None
    x = np.array([gauge.ahead(flip * q, flip * h, flip * tau)
                  for q, h, tau in zip(probe.q[keep], held[keep], probe.torque[keep], strict=True)])
    mean = float(np.mean(x))
    per_m = float(np.max(np.abs(x - mean))) / small  # the centre of pressure's reach per metre of travel
    room = min(plan * gauge.toe - mean, mean - plan * gauge.heel)
    if room <= per_m * small:
        return None
    return full if per_m <= 0.0 else min(full, room / per_m)  # a robot without pitching ankles: no gauge
