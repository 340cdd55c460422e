"""The simulation the server runs: the nominal model, or the robot as identified.

``pushlab serve --plant plant.toml`` (what ``pushlab identify -o`` writes) or ``PUT /api/plant``
gives the server an identified plant; ``POST /api/simulation`` (and the dashboard's switch)
runs the live simulation on it or on the nominal model, keeping the gains. The live
simulation, its push buttons and trials and the headless experiments all run on the one chosen.

The plant and the choice are kept in ``<data dir>/plants/<robot>/`` (written atomically), so
a restarted server comes back with them, as it does with the last preset.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import mujoco

from app.server.presets import atomic_write_text
from app.server.runtime import Runtime
from backends.base import Backend
from backends.mujoco_backend import MuJoCoBackend, Realism
from backends.plant import (
    Plant,
    fit_report,
    found_for,
    load_plant_with_report,
    nominal_plant,
    plant_from_dict,
    plant_to_toml,
    unsimulated,
)
from controller.config import RobotConfig
from controller.errors import PushlabError

log = logging.getLogger("pushlab.plants")

SIMULATIONS = ("nominal", "identified")


class PlantError(PushlabError):
    """A switch that cannot be made now (the HTTP API's 409)."""


class Plants:
    """The identified plant (if any) and which simulation runs, shared by the API and the dashboard."""

    def __init__(self, config: RobotConfig, model: mujoco.MjModel, *, realism: bool = False,
                 data_dir: Path | None = None) -> None:
        self.config = config
        self.model = model
        self.realism = realism
        self.nominal = nominal_plant(config, model)
        self.dir = None if data_dir is None else Path(data_dir) / "plants" / config.name
        self._lock = threading.Lock()
        self.plant: Plant | None = None
        self.report: dict[str, Any] = fit_report({})
        self.origin = ""
        """Where the plant came from: a file, ``random:SEED``, the API."""
        self.simulation = "nominal"
        self.version = 0
        """Counts every change, for the dashboard to redraw on."""

    # -- the plant ----------------------------------------------------------------------------------

    def load(self, plant: Plant, report: dict[str, Any] | None = None, origin: str = "") -> None:
        """Take ``plant`` as the identified one (the simulation running is not switched)."""
        report = fit_report(report or {})
        if self.dir is not None:
            atomic_write_text(self.dir / "plant.toml", f"# from {origin or plant.source}\n" + plant_to_toml(plant, report))
        with self._lock:
            self.plant, self.report, self.origin = plant, report, origin or plant.source
            self.version += 1

    def from_data(self, data: dict, origin: str) -> Plant:
        """A plant from a plant file's data (:meth:`Plant.to_dict`'s keys), checked; taken as :meth:`load` does."""
        plant = plant_from_dict(data, self.config, self.model, where="plant")
        self.load(plant, fit_report(data, "plant"), origin)
        return plant

    def restore(self) -> bool:
        """The plant and the choice a previous server kept; False where there were none or they
        no longer load (said in the log, and the nominal simulation runs)."""
        if self.dir is None or not (self.dir / "plant.toml").is_file():
            return False
        path = self.dir / "plant.toml"
        try:
            plant, report = load_plant_with_report(str(path), self.config, self.model)
        except (OSError, PushlabError) as exc:
            log.warning("the kept plant %s is not loaded: %s", path, exc)
            return False
        choice = self._read_choice()
        with self._lock:
            self.plant, self.report, self.origin = plant, report, f"{path} (kept from the last run)"
            self.simulation = choice
            self.version += 1
        return True

    def _read_choice(self) -> str:
        try:
            choice = (self.dir / "simulation").read_text().strip() if self.dir is not None else "nominal"
        except OSError:
            return "nominal"
        return choice if choice in SIMULATIONS else "nominal"

    def _choose(self, name: str) -> None:
        """``name`` runs from now on, and is kept for the next server."""
        with self._lock:
            self.simulation = name
            self.version += 1
        if self.dir is not None:
            try:
                atomic_write_text(self.dir / "simulation", name + "\n")
            except OSError as err:  # it runs; only a restart would not know it
                log.warning("the simulation's choice is not kept: %s", err)

    # -- which simulation ---------------------------------------------------------------------------

    def start_on(self, name: str) -> None:
        """Which simulation a server about to start runs (no backend is running yet)."""
        if name not in SIMULATIONS or (name == "identified" and self.plant is None):
            raise PlantError(f"cannot start on the {name} simulation")
        self._choose(name)

    def active(self) -> Plant | None:
        """The plant the simulation runs on: None for the nominal model."""
        with self._lock:
            return self.plant if self.simulation == "identified" else None

    def factory(self) -> Callable[[], Backend]:
        """A MuJoCo backend factory on the simulation chosen."""
        return self._factory_on(self.active())

    def _factory_on(self, plant: Plant | None) -> Callable[[], Backend]:
        realism = Realism.typical() if self.realism else Realism()
        return lambda: MuJoCoBackend(self.config, realism=realism, plant=plant)

    def switch(self, runtime: Runtime, name: str) -> Future:
        """Run the live simulation on ``name`` (:data:`SIMULATIONS`); the future's result says
        what runs once it does. Refused (:class:`PlantError`) off the simulation or without a plant."""
        if name not in SIMULATIONS:
            raise PlantError(f"unknown simulation {name!r}; valid: {', '.join(SIMULATIONS)}")
        if runtime.backend_name != "mujoco":
            raise PlantError(f"the live backend is {runtime.backend_name}: the switch is between simulations "
                             "(switch the backend to mujoco first)")
        with self._lock:
            plant = self.plant
        if name == "identified" and plant is None:
            raise PlantError("no identified plant: start the server with --plant FILE (what pushlab identify -o "
                             "writes) or PUT /api/plant")
        inner = runtime.switch_backend(self._factory_on(plant if name == "identified" else None),
                                       "mujoco", "the identified plant" if name == "identified" else "the nominal model")
        outer: Future = Future()

        def done(f: Future) -> None:
            exc = f.exception()
            if exc is not None:
                outer.set_exception(exc)
                return
            self._choose(name)
            outer.set_result({"simulation": name, "backend": "mujoco"})

        inner.add_done_callback(done)
        return outer

    # -- what it shows ------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The identified plant beside the model's values, and its fit report."""
        with self._lock:
            plant, report, origin, simulation = self.plant, self.report, self.origin, self.simulation
        out: dict[str, Any] = {"simulation": simulation, "simulations": list(SIMULATIONS), "loaded": plant is not None,
                               "origin": origin or None, "plant": None, "model": self.nominal.to_dict(), **report,
                               "unsimulated": []}
        if plant is not None:
            out["plant"] = plant.to_dict()
            out["unsimulated"] = unsimulated(plant)
        return out

    def rows(self) -> list[tuple[str, str, str]]:
        """The plant as a table for people: (what, found against the model's, the fit's error);
        the gain groups first, then the joints of their own."""
        with self._lock:
            plant, report = self.plant, self.report
        if plant is None:
            return []
        fit = report["fit"]
        out = []
        for g in sorted(plant.servo, key=lambda g: ("." not in g, g)):
            s, k0 = plant.servo[g], self.nominal.servo[g].stiffness_Nm_per_rad
            step = fit.get(f"step {g}")
            if report["identified"] and step is None:
                continue  # not stepped: the model's values
            err = f"{step['rms_error_deg']:.2f}°" if step and "rms_error_deg" in step else ""
            ratio = f" ({s.stiffness_Nm_per_rad / k0:.2f}×)" if k0 else ""
            out.append((f"{g} k", f"{s.stiffness_Nm_per_rad:.3g}{ratio}", err))
            sway = fit.get(f"sway {g}")
            if sway and found_for(report, g, "damping_Nms_per_rad"):
                b0 = self.nominal.servo[g].damping_Nms_per_rad
                ratio = f" ({s.damping_Nms_per_rad / b0:.2f}×)" if b0 else ""
                wire, rate = sway.get("wire_rate_Nms_per_rad"), sway.get("replay_rate_Nms_per_rad")
                err = f"{abs(rate - wire) / abs(wire):.1%} of its rate" if wire and rate is not None else ""
                out.append((f"{g} b", f"{s.damping_Nms_per_rad:.3g}{ratio}, f {s.friction_Nm:.3g} N·m", err))
        if plant.torso_mass_kg is not None and self.nominal.torso_mass_kg:
            lean = fit.get("lean", {})
            err = f"{lean['rms_error_Nm']:.3f} N·m" if "rms_error_Nm" in lean else ""
            out.append(("torso mass", f"{plant.torso_mass_kg:.3f} kg ({plant.torso_mass_kg / self.nominal.torso_mass_kg:.2f}×)",
                        err))
        if any(plant.tilt_bias_rad) or "imu.tilt_bias_rad" in report["identified"]:
            imu = fit.get("imu", {})
            err = f"sd {math.degrees(imu['tilt_sigma_rad']):.2f}°" if "tilt_sigma_rad" in imu else ""
            out.append(("IMU tilt", "roll {:+.2f}°, pitch {:+.2f}°".format(*map(math.degrees, plant.tilt_bias_rad)), err))
        if any(plant.torso_com_offset_m):
            out.append(("torso CoM", ", ".join(f"{v * 1e3:+.1f}" for v in plant.torso_com_offset_m[:2]) + " mm (x, y)", ""))
        out.append(("command latency", f"{plant.command_latency_s * 1e3:.1f} ms", ""))
        out.append(("gyro bias", " ".join(f"{math.degrees(v):+.2f}" for v in plant.gyro_bias_rad_s) + " °/s", ""))
        return out
