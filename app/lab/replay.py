"""The robot's model at a plant estimate, replaying a recorded trace's goals: what the
identification's and the calibration's fits compare the wire with (:mod:`app.lab.identify_fit`,
:mod:`app.lab.calibrate`), and the dry run every planned experiment goes through first."""

from __future__ import annotations

import math
from collections.abc import Callable

import mujoco
import numpy as np

from app.lab.trace import Trace
from backends.plant import Plant, group_of_joint, torque_limits
from backends.plant_effects import Gears
from controller.config import RobotConfig
from controller.model import RobotModel, load_mj_model


class Replay:
    """The robot's model at a plant estimate, replaying a trace's goals from a standing start."""

    def __init__(self, config: RobotConfig, plant: Plant) -> None:
        self.config = config
        self.model = load_mj_model(config)
        self.rm = RobotModel(config, self.model)
        self.data = mujoco.MjData(self.model)
        self.groups = group_of_joint(config)
        self._robot_bodies = frozenset(int(b) for b in self.rm.robot_bodies)
        self._torso = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, config.push_body)
        self._mass0 = float(self.model.body_mass[self._torso]) if self._torso >= 0 else None
        self._inertia0 = self.model.body_inertia[self._torso].copy() if self._torso >= 0 else None
        self.plant = plant
        self.latency_s = 0.0
        """From a reading to the servos acting on the goal computed from it [s]."""
        self.host_latency_s: float | None = None
        """The same on the host's clock, where set (:meth:`applied_at`)."""
        self.play = np.zeros(self.rm.n_joints)
        """Each joint's gear play [rad] between its goal and its servo's target (as
        :class:`backends.plant_effects.Gears` applies a plant's backlash); none unless set."""
        for g, s in plant.servo.items():
            self.set_servo(g, s.stiffness_Nm_per_rad, s.damping_Nms_per_rad)
        if plant.torso_mass_kg is not None:
            self.set_torso_mass(plant.torso_mass_kg)

    @property
    def torso(self) -> int:
        """The torso's (push body's) body id; -1 where the model has none."""
        return self._torso

    def joints_of(self, group: str) -> np.ndarray:
        return np.array([k for k, j in enumerate(self.config.joints) if self.groups[j] == group])

    def set_servo(self, group: str, stiffness: float, damping: float, friction: float | None = None) -> None:
        m, idx = self.model, self.joints_of(group)
        acts, dofs = self.rm.actuator_ids[idx], self.rm.dof_adr[idx]
        m.actuator_gainprm[acts, 0] = stiffness
        m.actuator_biasprm[acts, 1] = -stiffness
        m.dof_damping[dofs] = damping
        if friction is not None:
            m.dof_frictionloss[dofs] = friction

    def set_torso_mass(self, mass: float) -> None:
        if self._torso < 0 or self._mass0 is None or self._inertia0 is None:
            return
        self.model.body_mass[self._torso] = mass
        self.model.body_inertia[self._torso] = self._inertia0 * (mass / self._mass0)
        mujoco.mj_setConst(self.model, self.data)

    def _self_contacts(self) -> set[tuple[int, int]]:
        m, d = self.model, self.data
        robot = self._robot_bodies
        out = set()
        for c in d.contact[:d.ncon]:
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if b1 in robot and b2 in robot:
                out.add((min(b1, b2), max(b1, b2)))
        return out

    def dry_run(self, trace: Trace, torque_fraction: float = 0.9) -> str | None:
        """What would go wrong with the trace's goals on the robot, if the model is right: a
        part of the robot touching another that did not while it stood, or a servo past
        ``torque_fraction`` of its limit for more than two ticks, the robot tipping over (3 deg
        more than twice the trace's step). None: nothing."""
        m, rm = self.model, self.rm
        acts = rm.actuator_ids
        limit = torque_limits(m, acts)
        standing: set[tuple[int, int]] | None = None
        over = np.zeros(len(acts), dtype=int)
        tip = 2.0 * trace.amplitude + math.radians(3.0)  # twice what the step tilts it, and then some

        def watch(k: int) -> str | None:
            nonlocal standing
            touching = self._self_contacts()
            if standing is None:
                standing = touching
            new = touching - standing
            if new:
                a, b = next(iter(new))
                return f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, a)} touches {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)}"
            up = self.data.xmat[self.rm.root_body].reshape(3, 3)[2, 2]
            if up < math.cos(tip):
                return f"the robot tips over {math.degrees(tip):.0f} deg"
            over[:] = np.where(np.abs(self.data.actuator_force[acts]) > torque_fraction * limit, over + 1, 0)
            if over.max() > 2:
                j = int(np.argmax(over))
                return f"{self.config.joints[j]} over {torque_fraction:.0%} of its torque limit"
            return None

        return self.run(trace, watch=watch)[2]

    def applied_at(self, trace: Trace) -> np.ndarray:
        """When each goal acts, on the trace's (the robot's) clock: ``latency_s`` after the
        reading it followed; or, with ``host_latency_s`` set and the host's clock recorded,
        that long after the reading on the host's clock, carried onto the robot's through the
        readings (the two clocks drift apart by milliseconds over seconds on a busy host)."""
        if self.host_latency_s is None or trace.t_host is None:
            return trace.t + self.latency_s
        return np.interp(trace.t_host + self.host_latency_s, trace.t_host, trace.t,
                         right=float(trace.t[-1] + self.host_latency_s))

    def run(self, trace: Trace, settle_s: float = 0.5, watch: Callable[[int], str | None] | None = None
            ) -> tuple[np.ndarray, np.ndarray, str | None]:
        """The joints' positions and actuator torques at the trace's reading times, each goal
        applied when :meth:`applied_at` says (the bus writes it within a physics step);
        ``watch(k)`` after each reading stops the replay with what it returns, if anything."""
        m, d, rm = self.model, self.data, self.rm
        mujoco.mj_resetData(m, d)
        d.qpos[:] = rm.standing_pose().qpos
        acts, qadr = rm.actuator_ids, rm.qpos_adr
        gears = Gears(np.ones(rm.n_joints), np.zeros(rm.n_joints), np.zeros(rm.n_joints), self.play)
        d.ctrl[acts] = gears.target(trace.goal[0])
        dt = m.opt.timestep
        mujoco.mj_step(m, d, nstep=max(1, int(round(settle_s / dt))))
        n = len(trace.t)
        q, tau = np.empty((n, rm.n_joints)), np.empty((n, rm.n_joints))
        # Readings and goals in the order they happen (a goal before the reading it follows: never).
        applied = np.maximum(self.applied_at(trace), trace.t)
        events = sorted([(float(trace.t[k]), 0, k) for k in range(n)] + [(float(applied[k]), 1, k) for k in range(n)])
        steps_done = 0
        for at, kind, k in events:
            due = int(round((at - trace.t[0]) / dt))
            if due > steps_done:
                mujoco.mj_step(m, d, nstep=due - steps_done)
                steps_done = due
            if kind == 1:
                d.ctrl[acts] = gears.target(trace.goal[k])
                continue
            q[k] = d.qpos[qadr]
            tau[k] = d.actuator_force[acts]
            if watch is not None:
                problem = watch(k)
                if problem:
                    return q, tau, problem
        return q, tau, None
