"""The dashboard's plant panel: the identified plant beside the robot (what was fitted, against
the model's values, and each fit's error) and the switch between the nominal and the identified
simulation. A client of :class:`app.server.plants.Plants`, as ``/api/plant`` is."""

from __future__ import annotations

from concurrent.futures import Future

import viser

from app.server.plants import SIMULATIONS, PlantError, Plants
from app.server.runtime import Runtime

NO_PLANT = ("No identified plant. `pushlab identify -o plant.toml` measures one on the robot; "
            "`pushlab serve --plant plant.toml` (or `PUT /api/plant`) shows it here.")


class PlantPanel:
    """The folder "Plant (simulation)" of the viser panel."""

    def __init__(self, gui: viser.GuiApi, plants: Plants, runtime: Runtime, status: viser.GuiMarkdownHandle) -> None:
        self.plants = plants
        self.runtime = runtime
        self.status = status
        """The panel's line saying what the last action did."""
        self._version = -1
        self._shown = plants.simulation
        with gui.add_folder("Plant (simulation)"):
            self.choice = gui.add_dropdown("simulate", options=list(SIMULATIONS), initial_value=plants.simulation,
                                           hint="the nominal model, or the robot as identified")
            self.switch = gui.add_button("switch simulation")
            self.switch.on_click(self._on_switch)
            self.table = gui.add_markdown(NO_PLANT)

    def _on_switch(self, event: viser.GuiEvent) -> None:
        name = str(self.choice.value)
        try:
            fut = self.plants.switch(self.runtime, name)
        except PlantError as exc:
            self.status.content = f"**cannot switch the simulation**: {exc}"
            self.choice.value = self._shown = self.plants.simulation  # type: ignore[misc]
            return
        self.status.content = f"switching to the {name} simulation…"

        def show(f: Future) -> None:
            exc = f.exception()
            if exc is None:
                self.status.content = f"simulation: {name}"
                return
            self.status.content = f"**cannot switch the simulation**: {exc}"
            self.choice.value = self._shown = self.plants.simulation  # type: ignore[misc]  # the one still running

        fut.add_done_callback(show)

    def sync(self, backend: str) -> None:
        """Called by the dashboard's update thread: the choice in force, the plant's table."""
        if self._shown != self.plants.simulation:  # switched elsewhere (the API); a user's pick stands till then
            self.choice.value = self.plants.simulation  # type: ignore[misc]
            self._shown = self.plants.simulation
        disabled = self.plants.plant is None or backend != "mujoco"
        if self.switch.disabled != disabled:
            self.switch.disabled = disabled
        if self._version != self.plants.version:
            self._version = self.plants.version
            self.table.content = self.markdown()

    def markdown(self) -> str:
        p = self.plants
        if p.plant is None:
            return NO_PLANT
        lines = [f"**{p.simulation}** simulation runs. Plant: `{p.origin}`", "",
                 "| | found (× model) | fit error |", "|---|---|---|"]
        lines += [f"| {a} | {b} | {c} |" for a, b, c in p.rows()]
        lines += ["", "k: a servo group's stiffness [N·m/rad]; b: its damping [N·m·s/rad] and f its Coulomb "
                  "friction, from its sway; the error: the replay's against the robot's."]
        missing = p.report["not_identified"]
        if missing:
            lines += ["", "Not identified (the model's values): " + ", ".join(missing)]
        return "\n".join(lines)
