"""The viser dashboard: the robot in 3D with CP/CoP/CMP overlays, gain sliders, pushes, live plots.

It is a client of the runtime like the HTTP API: GUI callbacks submit the same
commands the API does, and a 30 Hz thread draws the latest snapshot. A change
made through the API moves the sliders (the thread watches the gains version);
a slider move goes to the runtime at once and is visible at ``GET /api/gains``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import viser

from app.server.geometry import add_geom, polygon_segments
from app.server.launch import BackendMaker
from app.server.presets import ActivePreset, PresetStore
from app.server.runtime import Runtime
from app.server.settings import Settings
from app.server.snapshot import Snapshot
from app.server.viser_relay import open_viser
from backends.base import PushRequest
from controller.balance import Priority
from controller.config import ALL_STRATEGIES
from controller.model import signed_distance_to_polygon

log = logging.getLogger("pushlab.dashboard")

FRAME_HZ = 30.0
PLOT_HZ = 10.0
PLOT_SECONDS = 5.0
OVERLAY_LIFT = 0.002
"""Overlays are drawn this far above the top of the soles, so the feet do not hide them [m]."""

COLORS = {
    "cp_est": (230, 60, 60), "cp_out": (255, 0, 200), "cp_true": (120, 20, 20), "cp_ref": (40, 160, 40),
    "cop": (30, 110, 230), "cmp_est": (240, 160, 20), "cmp_true": (150, 90, 0), "com": (90, 90, 90),
    "polygon": (20, 20, 20), "push": (200, 0, 0), "capture": (120, 120, 200), "footstep": (0, 170, 170),
}


class Dashboard:
    """The viser server and its update thread."""

    def __init__(self, runtime: Runtime, settings: Settings, make_backend: BackendMaker | None = None) -> None:
        self.runtime = runtime
        self.settings = settings
        self.make_backend = make_backend
        self.server, self.relay_secret = open_viser("pushlab")
        self.viser_port = self.server.get_port()
        """Where viser listens on 127.0.0.1, for the relay at ``/viser`` only."""
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._trails: dict[str, deque] = {k: deque(maxlen=45) for k in ("cp_est", "cop", "cmp_est")}
        self._gains_version_shown = -1
        self._trials_shown = -1
        self._frames = 0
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
        self.server.initial_camera.position = (1.1 * height * 2.2, -1.3 * height * 2.2, 1.2 * height * 2.2)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.7 * height)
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

        self.markers: dict[str, viser.SceneNodeHandle] = {
            "cp_est": s.add_icosphere("/overlay/cp_est", radius=0.014, color=COLORS["cp_est"]),
            "cp_true": s.add_icosphere("/overlay/cp_true", radius=0.008, color=COLORS["cp_true"]),
            "cp_ref": s.add_cylinder("/overlay/cp_ref", radius=0.012, height=0.002, color=COLORS["cp_ref"]),
            "cop": s.add_icosphere("/overlay/cop", radius=0.012, color=COLORS["cop"]),
            "cmp_est": s.add_icosphere("/overlay/cmp_est", radius=0.012, color=COLORS["cmp_est"]),
            "cmp_true": s.add_icosphere("/overlay/cmp_true", radius=0.007, color=COLORS["cmp_true"]),
            "com": s.add_icosphere("/overlay/com_ground", radius=0.009, color=COLORS["com"]),
        }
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
        self.status = gui.add_markdown("**status**: starting")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Tune"):
            self.sliders: dict[tuple[str, str], viser.GuiSliderHandle[float]] = {}
            for plane in ("sagittal", "lateral"):
                with gui.add_folder(f"{plane.capitalize()} ({'x, pitch' if plane == 'sagittal' else 'y, roll'})"):
                    for g in (g for g in config.groups if g.plane == plane):
                        for field, hi, unit in (("kp", g.kp_max, "rad/m"), ("kd", g.kd_max, "rad·s/m")):
                            value = getattr(rt.gains[g.key], field)
                            slider = gui.add_slider(f"{g.name} {field}", min=0.0, max=float(hi),
                                                    step=float(hi) / 400.0, initial_value=float(value),
                                                    hint=f"{g.key}.{field} [{unit}]")
                            slider.on_update(self._on_slider(g.key, field))
                            self.sliders[(g.key, field)] = slider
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
                self.device = gui.add_text("device", "", hint="the Dynamixel bus; the robot config's when empty")
                switch = gui.add_button("switch backend")
                switch.on_click(self._on_switch)
                self.arm_button = gui.add_button("arm (torque on)", color="orange")
                self.arm_button.on_click(self._on_arm)
            with gui.add_folder("Servo gains (hardware)", expand_by_default=False):
                self.servo_sliders: dict[tuple[str, str], viser.GuiSliderHandle[float]] = {}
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
        with tabs.add_tab("Push"):
            self.impulse = gui.add_slider("impulse [N·s]", min=0.0, max=5.0, step=0.05, initial_value=1.0)
            self.duration = gui.add_slider("duration [s]", min=0.01, max=0.5, step=0.01, initial_value=0.1)
            self.push_buttons = gui.add_button_group("push", options=["forward", "back", "left", "right"])
            self.push_buttons.on_click(self._on_push)
            self.trial_button = gui.add_button("start trial (4 s)")
            self.trial_button.on_click(self._on_trial)
            self.reset_button = gui.add_button("reset robot")
            self.reset_button.on_click(self._on_reset)
            self.estop_button = gui.add_button("E-STOP", color="red")
            self.estop_button.on_click(self._on_estop)
            self.trial_md = gui.add_markdown("no trial yet")
            empty = tuple(np.zeros(2) for _ in range(7))
            series: tuple[Any, ...] = ({"label": "t [s]"}, {"label": "CP est", "stroke": "#e63c3c", "width": 2},
                      {"label": "CP true", "stroke": "#781414", "dash": (4, 3)}, {"label": "CoP", "stroke": "#1e6ee6"},
                      {"label": "CMP est", "stroke": "#f0a014"}, {"label": "CP ref", "stroke": "#28a028"},
                      {"label": "gains v", "stroke": "#999999", "scale": "v", "width": 1})
            scales: dict[str, Any] = {"x": {"time": False}, "v": {"auto": True}}
            axes: tuple[Any, ...] = ({}, {"label": "m"}, {"side": 1, "scale": "v", "label": "gains version", "grid": {"show": False}})
            self.plot_x = gui.add_uplot(empty, series, title="x: CP, CoP, CMP (last 5 s)", scales=scales, axes=axes,
                                        aspect=1.6)
            self.plot_y = gui.add_uplot(empty, series, title="y: CP, CoP, CMP (last 5 s)", scales=scales, axes=axes,
                                        aspect=1.6)
            keys = config.group_keys
            off_series: tuple[Any, ...] = ({"label": "t [s]"}, *({"label": k, "stroke": c} for k, c in zip(
                keys, ("#e63c3c", "#1e6ee6", "#f0a014", "#28a028", "#a040c0", "#00a0a0", "#808000"), strict=False)))
            self.plot_off = gui.add_uplot(tuple(np.zeros(2) for _ in range(len(keys) + 1)), off_series,
                                          title="joint group outputs [rad]", scales={"x": {"time": False}}, aspect=1.6)

    def _preset_names(self) -> list[str]:
        presets = getattr(self, "_presets", None)
        if presets is None:
            presets = self._presets = PresetStore(self.settings.data_dir, self.runtime.config)
        return presets.names()

    def _on_slider(self, key: str, field: str) -> Callable[[viser.GuiEvent], None]:
        def cb(event: viser.GuiEvent) -> None:
            if event.client is None:  # our own sync from the runtime, not a user's move
                return
            self.runtime.patch_gains({key: {field: float(self.sliders[(key, field)].value)}}, source="dashboard")

        return cb

    def _on_enabled(self, event: viser.GuiEvent) -> None:
        if event.client is not None:  # a user's click, not our own sync
            self.runtime.set_controller(enabled=bool(self.enabled.value))

    def _on_trial(self, event: viser.GuiEvent) -> None:
        self.runtime.start_trial(4.0, "dashboard")

    def _on_reset(self, event: viser.GuiEvent) -> None:
        self.runtime.reset()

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
        self.runtime.switch_backend(factory, name)

    def _on_arm(self, event: viser.GuiEvent) -> None:
        if self.runtime.snapshot.armed:
            self.runtime.disarm()
        else:
            self.runtime.arm()

    def _on_servo_gain(self, key: str, field: str) -> Callable[[viser.GuiEvent], None]:
        def cb(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            self.runtime.set_servo_gains({key: {field: int(self.servo_sliders[(key, field)].value)}})

        return cb

    def _on_push(self, event: viser.GuiEvent) -> None:
        direction = {"forward": 0.0, "left": 90.0, "back": 180.0, "right": 270.0}[self.push_buttons.value]
        self.runtime.push(PushRequest(impulse=float(self.impulse.value), duration=float(self.duration.value),
                                      direction_deg=direction))

    def _on_estop(self, event: viser.GuiEvent) -> None:
        if self.runtime.snapshot.estop:
            self.runtime.estop_release()
        else:
            self.runtime.estop()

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
        next_plot = 0.0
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
                if t0 >= next_plot:
                    self._plots()
                    next_plot = t0 + 1.0 / PLOT_HZ
                self._frames += 1
                self._frame_times.append(time.monotonic())
            except Exception:  # noqa: BLE001 - the dashboard never takes the server down
                log.exception("dashboard frame failed")
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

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

        def place(key: str, xy: np.ndarray | None) -> None:
            handle = self.markers[key]
            if xy is None or not np.all(np.isfinite(xy)):
                handle.visible = False
                return
            handle.visible = True
            handle.position = (float(xy[0]), float(xy[1]), self.ground_z)

        outside = len(snap.support_polygon) >= 3 and signed_distance_to_polygon(snap.cp_est, snap.support_polygon) > 0
        cp_marker = self.markers["cp_est"]
        assert isinstance(cp_marker, viser.IcosphereHandle)
        cp_marker.color = COLORS["cp_out"] if outside else COLORS["cp_est"]
        for key, value in (("cp_est", snap.cp_est), ("cp_true", snap.cp_true), ("cop", snap.cop),
                           ("cmp_est", snap.cmp_est), ("cmp_true", snap.cmp_true), ("com", snap.com[:2]),
                           ("cp_ref", snap.cp_ref)):
            place(key, value)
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
        trial = snap.trial or {}
        self.status.content = (f"**{snap.status}** · t = {snap.time:.1f} s · backend {snap.backend} · "
                               f"gains v{snap.gains_version} · loop p99 {snap.loop.period_p99_ms:.2f} ms"
                               + (f" · trial {trial.get('id')} {trial.get('status')}" if trial else "")
                               + (f"  \n**error**: {snap.error}" if snap.error else ""))
        self.estop_button.label = "release e-stop" if snap.estop else "E-STOP"
        self.arm_button.visible = snap.armed is not None
        self.arm_button.label = "disarm (torque off)" if snap.armed else "arm (torque on)"
        if snap.backend_status and snap.backend_status.get("hardware_errors"):
            self.status.content += f"  \n**servo errors**: {snap.backend_status['hardware_errors']}"

    def _sync_controls(self, snap: Snapshot) -> None:
        rt = self.runtime
        if snap.gains_version != self._gains_version_shown:
            gains = rt.gains
            for (key, field), slider in self.sliders.items():
                value = float(getattr(gains[key], field))
                if abs(float(slider.value) - value) > 1e-9:
                    slider.value = value  # type: ignore[misc]  # viser 1.1 types .value read-only; it is set
            self._gains_version_shown = snap.gains_version
        if bool(self.enabled.value) != snap.controller_enabled:
            self.enabled.value = snap.controller_enabled  # type: ignore[misc]  # as above
        for s, box in self.strategy_boxes.items():
            if bool(box.value) != (s in snap.strategies):
                box.value = s in snap.strategies  # type: ignore[misc]  # as above
        if rt.trials.finished == self._trials_shown:
            return
        self._trials_shown = rt.trials.finished
        done = [t for t in rt.trials.summaries() if t.get("status") == "done"]
        if done:
            t = done[-1]
            settle = "-" if t.get("settle_time_s") is None else f"{t['settle_time_s']:.2f} s"
            self.trial_md.content = (
                f"**trial {t['id']}**: {'recovered' if t.get('recovered') else 'not recovered'} · "
                f"max CP error {t.get('max_cp_error_m', 0):.3f} m · settle {settle} · max tilt "
                f"{math.degrees(t.get('max_tilt_rad') or 0):.1f}°")

    def _plots(self) -> None:
        rt = self.runtime
        n = int(PLOT_SECONDS / rt.config.control_period_s)
        rows = rt.telemetry.last(n)[::2]
        if len(rows) < 2:
            return
        c = rt.telemetry.index
        t = rows[:, c["t"]]
        version = rows[:, c["gains_version"]]
        for plot, axis in ((self.plot_x, "x"), (self.plot_y, "y")):
            plot.data = (t, rows[:, c[f"cp_est_{axis}"]], rows[:, c[f"cp_true_{axis}"]], rows[:, c[f"cop_{axis}"]],
                         rows[:, c[f"cmp_est_{axis}"]], rows[:, c[f"cp_ref_{axis}"]], version)
        self.plot_off.data = (t, *(rows[:, c[f"offset_{k}"]] for k in rt.config.group_keys))
