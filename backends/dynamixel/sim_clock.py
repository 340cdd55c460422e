"""How well the virtual robot's simulation keeps up with the wall clock."""

from __future__ import annotations

from dataclasses import dataclass

MAX_CATCH_UP_S = 0.05
"""How far behind the wall clock the simulation steps back-to-back to catch up [s]; beyond
it that time is given up (:class:`SimTiming` counts both)."""


@dataclass
class SimTiming:
    """How well the simulation kept up with the wall clock."""

    steps: int = 0
    late_steps: int = 0
    """Steps run behind the wall clock, back-to-back to catch up."""
    worst_behind_s: float = 0.0
    lost_s: float = 0.0
    """Wall time the simulated robot did not live through (given up beyond :data:`MAX_CATCH_UP_S`)."""

    def behind(self, seconds: float) -> None:
        self.late_steps += 1
        self.worst_behind_s = max(self.worst_behind_s, seconds)

    def lose(self, seconds: float) -> None:
        self.behind(seconds)
        self.lost_s += seconds

    def summary(self) -> str:
        return (f"{self.steps} steps, {self.late_steps} behind the clock (worst {1e3 * self.worst_behind_s:.1f} ms), "
                f"{1e3 * self.lost_s:.1f} ms lost")
