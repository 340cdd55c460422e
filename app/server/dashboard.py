"""The viser dashboard: the robot in 3D with CP/CoP/CMP/CoM overlays, and the set-up controls.

The page at ``/`` (``static/``) hosts the status line, the e-stop, pushes, reset, trials,
the gain sliders and the plots; this viser panel, shown in a frame of that page at
``/viser/``, the 3D view and the set-up controls (controller and strategies, strategy
priority, backend and arming, the simulation's plant, servo gains, presets). Each control appears once.

It is a client of the runtime like the HTTP API: GUI callbacks submit the same commands
the API does, and a 30 Hz thread draws the latest snapshot. The camera starts framed on the
robot and follows it when it leaves the view (after a fall too).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future

import mujoco
import numpy as np
import viser

from app.server.geometry import add_geom, polygon_segments
from app.server.launch import BackendMaker
from app.server.plant_panel import PlantPanel
from app.server.plants import Plants
from app.server.presets import ActivePreset, PresetStore
from app.server.runtime import Runtime
from app.server.settings import Settings
from app.server.snapshot import Snapshot
from app.server.viser_relay import open_viser
from controller.balance import Priority
from controller.config import ALL_STRATEGIES
from controller.model import signed_distance_to_polygon

log = logging.getLogger("pushlab.dashboard")

FRAME_HZ = 30.0
FOLLOW_HZ = 5.0
FOLLOW_GRACE_S = 1.0
OVERLAY_LIFT = 0.002
"""Overlays are drawn this far above the top of the soles, so the feet do not hide them [m]."""

COLORS = {
    "cp_est": (230, 60, 60), "cp_out": (255, 0, 200), "cp_true": (120, 20, 20), "cp_ref": (40, 160, 40),
    "cop": (30, 110, 230), "cmp_est": (240, 160, 20), "cmp_true": (150, 90, 0), "com": (90, 90, 90),
    "polygon": (20, 20, 20), "push": (200, 0, 0), "capture": (120, 120, 200), "footstep": (0, 170, 170),
}


class Dashboard:
    """The viser server and its update thread."""

    def __init__(self, runtime: Runtime, settings: Settings, make_backend: BackendMaker | None = None,
                 plants: Plants | None = None) -> None:
        self.runtime = runtime
        self.settings = settings
        self.make_backend = make_backend
        self.plants = plants
        self.server, self.relay_secret = open_viser("pushlab")
        self.viser_port = self.server.get_port()
        """Where viser listens on 127.0.0.1, for the relay at ``/viser`` only."""
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._trails: dict[str, deque] = {k: deque(maxlen=45) for k in ("cp_est", "cop", "cmp_est")}
        self._frames = 0
        self._next_follow = 0.0
        self._moved_at: dict[int, float] = {}  # client id -> when _follow last moved its camera
        self._frame_times: deque[float] = deque(maxlen=90)
        self._build_scene()
        self._build_gui()

    # -- scene -------------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        s = self.server.scene
        m = self.runtime.rm.model
        s.set_up_direction("+z")
        s.add_grid("/ground", width=1.2, height=1.2, cell_size=0.05, section_size=0.25, position=(0, 0, 0))
        height = float(self.runtime.rm.standing_pose().com_height)
        # Framed on the robot: about three of its heights away, looking at its middle.
        self.server.initial_camera.position = (1.5 * height, -1.8 * height, 1.4 * height)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.6 * height)
        self.body_frames = []
        bodies = self.runtime.rm.robot_bodies
        groups = [int(m.geom_group[g]) for g in range(m.ngeom)]
        visual_groups = {0, 1, 2}
        for b in bodies:
            frame = s.add_frame(f"/robot/b{b}", show_axes=False)
            self.body_frames.append(frame)
            for g in np.flatnonzero(m.geom_bodyid == b):
                if groups[g] not in visual_groups:
                    continue
                add_geom(self.server.scene, self.runtime.rm.model, f"/robot/b{b}/g{g}", int(g))
        d = mujoco.MjData(m)
        d.qpos[:] = self.runtime.rm.standing_pose().qpos
        mujoco.mj_kinematics(m, d)
        self._set_bodies(np.concatenate([d.xpos[bodies], d.xquat[bodies]], axis=1))
        self.ground_z = float(self.runtime.rm.sole_corners_world(d)[:, :, 2].max()) + OVERLAY_LIFT

        # Sizes from the robot's own height. At a small push CP, CoP, CMP and CoM lie within a
        # few millimetres on the floor, so each stands on its own pin at its own height (CoP
        # lowest, then CMP, CP, CoM), over the floor point it marks; the CP reference is a
        # disc on the floor.
        r = 0.026 * height
        self.lifts = {"cop": 0.05 * height, "cmp_est": 0.10 * height, "cmp_true": 0.10 * height,
                      "cp_est": 0.15 * height, "cp_true": 0.15 * height, "com": 0.20 * height, "cp_ref": 0.0}
        self.markers: dict[str, viser.SceneNodeHandle] = {
            "cp_est": s.add_icosphere("/overlay/cp_est", radius=r, color=COLORS["cp_est"]),
            "cp_true": s.add_icosphere("/overlay/cp_true", radius=0.55 * r, color=COLORS["cp_true"]),
            "cp_ref": s.add_cylinder("/overlay/cp_ref", radius=0.9 * r, height=0.002, color=COLORS["cp_ref"]),
            "cop": s.add_icosphere("/overlay/cop", radius=0.85 * r, color=COLORS["cop"]),
            "cmp_est": s.add_icosphere("/overlay/cmp_est", radius=0.85 * r, color=COLORS["cmp_est"]),
            "cmp_true": s.add_icosphere("/overlay/cmp_true", radius=0.5 * r, color=COLORS["cmp_true"]),
            "com": s.add_icosphere("/overlay/com_ground", radius=0.7 * r, color=COLORS["com"]),
        }
        self.pins = s.add_line_segments("/overlay/pins", points=np.zeros((1, 2, 3)), colors=(120, 120, 120),
                                        thickness=0.0015)
        self.view_height = height
        self.polygon = s.add_line_segments("/overlay/support_polygon", points=np.zeros((1, 2, 3)),
                                           colors=COLORS["polygon"], thickness=0.003)
        # The 0-step capture region (where the CP may go before only a step saves the robot)
        # and the planned footstep while a step is under way.
        self.capture_region = s.add_line_segments("/overlay/capture_region", points=np.zeros((1, 2, 3)),
                                                  colors=COLORS["capture"], thickness=0.0015, visible=False)
        self.footstep = s.add_line_segments("/overlay/footstep", points=np.zeros((1, 2, 3)),
                                            colors=COLORS["footstep"], thickness=0.004, visible=False)
        self.trails = {k: s.add_line_segments(f"/overlay/trail_{k}", points=np.zeros((1, 2, 3)), colors=COLORS[k],
                                              thickness=0.002) for k in self._trails}
        self.push_arrow = s.add_arrows("/overlay/push", points=np.zeros((1, 2, 3)), colors=COLORS["push"],
                                       shaft_radius=0.006, head_radius=0.015, head_length=0.03, visible=False)

    def _set_bodies(self, poses: np.ndarray) -> None:
        """Move the body frames that moved (each assignment is a message to every client)."""
        last = getattr(self, "_last_poses", None)
        moved = (np.arange(len(poses)) if last is None or last.shape != poses.shape
                 else np.flatnonzero(np.abs(poses - last).max(axis=1) > 1e-4))
        for i in moved:
            self.body_frames[i].position = poses[i, :3]
            self.body_frames[i].wxyz = poses[i, 3:]
        self._last_poses = poses.copy()

    # -- GUI -----------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui, rt = self.server.gui, self.runtime
        config = rt.config
        gui.configure_theme(control_layout="collapsible", control_width="small", show_share_button=False)
        # The page around this frame has the status, the e-stop, pushes, trials, the gain
        # sliders and the plots; this panel the set-up controls, each once.
        self.status = gui.add_markdown("set-up: controller, strategies, backend, servo gains, presets")
        """What the last action here did, or why it failed."""
        self.hardware = gui.add_markdown("")
        with gui.add_folder("Controller"):
            self.enabled = gui.add_checkbox("controller on", rt.controller.enabled)
            self.enabled.on_update(self._on_enabled)
            self.strategy_boxes: dict[str, viser.GuiCheckboxHandle] = {}
            for s in ALL_STRATEGIES:
                if s == "step" and rt.config.stepping is None:
                    continue
                label = "step strategy (experimental)" if s == "step" else f"{s} strategy"
                box = gui.add_checkbox(label, s in rt.controller.strategies)
                box.on_update(self._on_strategy)
                self.strategy_boxes[s] = box
        with gui.add_folder("Strategy priority"):
            pr = rt.controller.priority
            self.priority_on = gui.add_checkbox("priority on", pr.enabled,
                                                hint="ankle alone deep inside; hip and arms near the edge")
            self.priority_start = gui.add_slider("start [m inside]", min=0.0, max=0.1, step=0.001,
                                                 initial_value=pr.start_m)
            self.priority_full = gui.add_slider("full [m inside]", min=0.0, max=0.1, step=0.001,
                                                initial_value=pr.full_m)
            for handle in (self.priority_on, self.priority_start, self.priority_full):
                handle.on_update(self._on_priority)
        with gui.add_folder("Robot (backend)"):
            self.backend_choice = gui.add_dropdown("backend", options=["mujoco", "dynamixel"],
                                                   initial_value=rt.backend_name)
            self._backend_shown = rt.backend_name
            self.device = gui.add_text("device", "", hint="the Dynamixel bus; the robot config's when empty")
            switch = gui.add_button("switch backend")
            switch.on_click(self._on_switch)
            self.arm_button = gui.add_button("arm (torque on)", color="orange")
            self.arm_button.on_click(self._on_arm)
        self.plant_panel = PlantPanel(gui, self.plants, rt, self.status) if self.plants is not None else None
        with gui.add_folder("Servo gains (hardware)", expand_by_default=False):
            self.servo_sliders: dict[tuple[str, str], viser.GuiSliderHandle[int]] = {}
            for g in config.groups:
                for field, initial in (("p", 800), ("i", 0), ("d", 0)):
                    slider = gui.add_slider(f"{g.key} {field.upper()}", min=0, max=16383, step=1,
                                            initial_value=initial, hint="the servos' own units")
                    slider.on_update(self._on_servo_gain(g.key, field))
                    self.servo_sliders[(g.key, field)] = slider
        with gui.add_folder("Presets"):
            self.preset_name = gui.add_text("name", "my-gains")
            save = gui.add_button("save preset")
            save.on_click(self._on_save_preset)
            self.preset_list = gui.add_dropdown("saved", options=self._preset_names() or ["(none)"])
            load = gui.add_button("load preset")
            load.on_click(self._on_load_preset)

    def _report(self, fut: Future, done: str, failed: str) -> None:
        """Show what an action did, or its error, when the loop has run it."""
        def show(f: Future) -> None:
            exc = f.exception()
            self.status.content = f"**{failed}**: {exc}" if exc is not None else done

        fut.add_done_callback(show)

    def _preset_names(self) -> list[str]:
        presets = getattr(self, "_presets", None)
        if presets is None:
            presets = self._presets = PresetStore(self.settings.data_dir, self.runtime.config)
        return presets.names()

    def _on_enabled(self, event: viser.GuiEvent) -> None:
        if event.client is not None:  # a user's click, not our own sync
            self.runtime.set_controller(enabled=bool(self.enabled.value))

    def _on_strategy(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        chosen = frozenset(s for s, box in self.strategy_boxes.items() if box.value)
        self.runtime.set_controller(strategies=chosen)

    def _on_priority(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        try:
            value = Priority(enabled=bool(self.priority_on.value), start_m=float(self.priority_start.value),
                             full_m=float(self.priority_full.value))
        except Exception as exc:  # noqa: BLE001 - shown to the user
            self.status.content = f"**priority not set**: {exc}"
            return
        self.runtime.set_priority(value)

    def _on_switch(self, event: viser.GuiEvent) -> None:
        if self.make_backend is None:
            self.status.content = "**switching backends is not available here**"
            return
        name = str(self.backend_choice.value)
        try:
            factory = self.make_backend(name, str(self.device.value) or None)
        except Exception as exc:  # noqa: BLE001 - shown to the user
            self.status.content = f"**cannot switch**: {exc}"
            return
        self.status.content = f"switching to {name}…"
        fut = self.runtime.switch_backend(factory, name)
        self._report(fut, f"backend: {name}", "cannot switch")
        fut.add_done_callback(lambda f: self._show_backend_in_force() if f.exception() is not None else None)

    def _show_backend_in_force(self) -> None:
        """After a failed switch the dropdown shows the backend still running, not the one picked."""
        self.backend_choice.value = self.runtime.backend_name  # type: ignore[misc]
        self._backend_shown = self.runtime.backend_name

    def _on_arm(self, event: viser.GuiEvent) -> None:
        if self.runtime.snapshot.armed:
            self._report(self.runtime.disarm(), "disarmed: torque off", "cannot disarm")
        else:
            self._report(self.runtime.arm(), "armed: torque on", "cannot arm")

    def _on_servo_gain(self, key: str, field: str) -> Callable[[viser.GuiEvent], None]:
        def cb(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            self.runtime.set_servo_gains({key: {field: int(self.servo_sliders[(key, field)].value)}})

        return cb

    def _on_save_preset(self, event: viser.GuiEvent) -> None:
        try:
            self._presets.save(str(self.preset_name.value), self.runtime.gains)
        except Exception as exc:  # noqa: BLE001 - shown to the user
            self.status.content = f"**preset not saved**: {exc}"
            return
        self.preset_list.options = self._preset_names()

    def _on_load_preset(self, event: viser.GuiEvent) -> None:
        name = str(self.preset_list.value)
        try:
            gains = self._presets.load(name)
        except Exception as exc:  # noqa: BLE001
            self.status.content = f"**preset not loaded**: {exc}"
            return
        self.runtime.set_gains(gains, source=f"preset:{name}")
        ActivePreset(self.settings.data_dir, self.runtime.config).set(name)

    # -- the update thread ---------------------------------------------------------------------------

    def start(self) -> None:
        self._running.set()
        self._thread = threading.Thread(target=self._loop, name="pushlab-dashboard", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.server.stop()

    def _loop(self) -> None:
        period = 1.0 / FRAME_HZ
        while self._running.is_set():
            t0 = time.monotonic()
            try:
                if not self.server.get_clients():
                    time.sleep(period)  # nobody is looking: leave the CPU to the control loop
                    continue
                snap = self.runtime.snapshot
                self._sync_controls(snap)  # first: a gain change from the API reaches the sliders soonest
                with self.server.atomic():
                    self._draw(snap)
                if t0 >= self._next_follow:
                    self._follow(snap)
                    self._next_follow = t0 + 1.0 / FOLLOW_HZ
                self._frames += 1
                self._frame_times.append(time.monotonic())
            except Exception:  # noqa: BLE001 - the dashboard never takes the server down
                log.exception("dashboard frame failed")
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

    def _follow(self, snap: Snapshot) -> None:
        """Keep the robot in every browser's view: when its CoM leaves a ball of 0.4 of its height
        around where a camera looks (a push that walks it off, a fall), move that camera by the
        same offset, so the user's orbit and zoom stay. A camera just moved is left alone for
        FOLLOW_GRACE_S: a busy browser reports its old camera for a while before it draws the new
        one, and moving it again on each stale report only queued more moves."""
        if snap.body_poses is None or not np.all(np.isfinite(snap.body_poses[0, :3])):
            return
        h = self.view_height
        # The CoM, where it is finite (the middle of a robot lying down), else the root body.
        middle = snap.com if np.all(np.isfinite(snap.com)) else snap.body_poses[0, :3]
        target = np.array([middle[0], middle[1], float(np.clip(middle[2], 0.15 * h, 0.6 * h))])
        default_offset = np.array([1.5 * h, -1.8 * h, 0.8 * h])
        now = time.monotonic()
        clients = self.server.get_clients()
        self._moved_at = {cid: t for cid, t in self._moved_at.items() if cid in clients}  # gone: forgotten
        for client_id, client in clients.items():
            if now - self._moved_at.get(client_id, -math.inf) < FOLLOW_GRACE_S:
                continue
            camera = client.camera
            look = np.asarray(camera.look_at, dtype=float)
            if np.linalg.norm((target - look)[:2]) > 0.4 * h or abs(target[2] - look[2]) > 0.5 * h:
                self._moved_at[client_id] = now
                offset = np.asarray(camera.position, dtype=float) - look
                if not 0.5 * h < np.linalg.norm(offset) < 8.0 * h:
                    offset = default_offset  # a camera not framed on this robot yet
                with client.atomic():
                    # Position first: viser's position setter carries look_at along by the same
                    # offset (which lands it on the target); look_at set first was then carried
                    # past the target by the robot's displacement, and each follow flipped it.
                    camera.position = target + offset
                    camera.look_at = target

    def cameras(self) -> list[dict]:
        """Where each connected browser's camera is and looks [m], and its vertical field of view [rad]."""
        out = []
        for client in self.server.get_clients().values():
            camera = client.camera
            out.append({"position": np.asarray(camera.position, dtype=float).round(4).tolist(),
                        "look_at": np.asarray(camera.look_at, dtype=float).round(4).tolist(),
                        "fov_rad": round(float(camera.fov), 4)})
        return out

    @property
    def frames(self) -> int:
        return self._frames

    @property
    def fps(self) -> float:
        """Scene updates sent per second over the last few seconds (0 with no client connected)."""
        times = self._frame_times
        if len(times) < 2 or time.monotonic() - times[-1] > 1.0:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def _draw(self, snap: Snapshot) -> None:
        if snap.body_poses is not None:
            self._set_bodies(snap.body_poses)

        pins: list[np.ndarray] = []

        def place(key: str, xy: np.ndarray | None) -> None:
            handle = self.markers[key]
            if xy is None or not np.all(np.isfinite(xy)):
                handle.visible = False
                return
            handle.visible = True
            lift = self.lifts[key]
            handle.position = (float(xy[0]), float(xy[1]), self.ground_z + lift)
            if lift > 0:
                pins.append(np.array([[xy[0], xy[1], self.ground_z], [xy[0], xy[1], self.ground_z + lift]]))

        outside = len(snap.support_polygon) >= 3 and signed_distance_to_polygon(snap.cp_est, snap.support_polygon) > 0
        cp_marker = self.markers["cp_est"]
        assert isinstance(cp_marker, viser.IcosphereHandle)
        cp_marker.color = COLORS["cp_out"] if outside else COLORS["cp_est"]
        for key, value in (("cp_est", snap.cp_est), ("cp_true", snap.cp_true), ("cop", snap.cop),
                           ("cmp_est", snap.cmp_est), ("cmp_true", snap.cmp_true), ("com", snap.com[:2]),
                           ("cp_ref", snap.cp_ref)):
            place(key, value)
        if pins:
            self.pins.points = np.stack(pins)
        self.polygon.points = polygon_segments(snap.support_polygon, self.ground_z)
        region = snap.capture_region
        self.capture_region.visible = region is not None
        if region is not None:
            self.capture_region.points = polygon_segments(region, self.ground_z)
        plan = snap.step
        self.footstep.visible = plan is not None
        if plan is not None:
            self.footstep.points = polygon_segments(np.asarray(plan["foot_polygon"]), self.ground_z)
        for key, value in (("cp_est", snap.cp_est), ("cop", snap.cop), ("cmp_est", snap.cmp_est)):
            if value is not None and np.all(np.isfinite(value)):
                self._trails[key].append((float(value[0]), float(value[1]), self.ground_z))
            pts = np.array(self._trails[key])
            if len(pts) >= 2:
                self.trails[key].points = np.stack([pts[:-1], pts[1:]], axis=1)
        force = snap.push_force
        if force is not None and np.linalg.norm(force) > 0 and snap.body_poses is not None:
            root = snap.body_poses[0, :3]
            tip = root + np.array([0, 0, 0.05])
            tail = tip - 0.01 * force
            self.push_arrow.points = np.array([[tail, tip]])
            self.push_arrow.visible = True
        else:
            self.push_arrow.visible = False
        self.arm_button.visible = snap.armed is not None
        self.arm_button.label = "disarm (torque off)" if snap.armed else "arm (torque on)"
        errors = (snap.backend_status or {}).get("hardware_errors")
        self.hardware.content = f"**servo errors**: {errors}" if errors else ""

    def _sync_controls(self, snap: Snapshot) -> None:
        if snap.backend != self._backend_shown and snap.backend in self.backend_choice.options:
            # A switch made elsewhere (the API): the dropdown shows the backend now in force. Only
            # then: a user's pick stands until they switch (set every frame, it was undone at once).
            self.backend_choice.value = snap.backend  # type: ignore[misc]
            self._backend_shown = snap.backend
        if self.plant_panel is not None:
            self.plant_panel.sync(snap.backend)
        if bool(self.enabled.value) != snap.controller_enabled:
            self.enabled.value = snap.controller_enabled  # type: ignore[misc]  # as above
        for s, box in self.strategy_boxes.items():
            if bool(box.value) != (s in snap.strategies):
                box.value = s in snap.strategies  # type: ignore[misc]  # as above

