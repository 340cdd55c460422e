"""Gains: a validated, immutable value.

A :class:`Gains` holds kp [rad/m] and kd [rad*s/m] for every joint group of a
robot. It is built against the robot configuration's bounds, so a value that
exists is valid; changing gains is replacing the value, which is atomic between
two control ticks.
"""

from __future__ import annotations

import math
from collections.abc import ItemsView, KeysView, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from controller.config import RobotConfig
from controller.errors import GainsError


@dataclass(frozen=True)
class GroupGains:
    """PD gains of one joint group: kp [rad/m], kd [rad*s/m]."""

    kp: float
    kd: float


class Gains:
    """kp/kd for every joint group of one robot, checked against its bounds."""

    __slots__ = ("_config", "_values")

    def __init__(self, config: RobotConfig, values: Mapping[str, GroupGains | Mapping[str, float]]) -> None:
        unknown = set(values) - set(config.group_keys)
        if unknown:
            raise GainsError(
                f"unknown joint group(s) {', '.join(sorted(unknown))}; valid: {', '.join(config.group_keys)}"
            )
        missing = set(config.group_keys) - set(values)
        if missing:
            raise GainsError(f"gains missing for group(s) {', '.join(sorted(missing))}")
        checked: dict[str, GroupGains] = {}
        for g in config.groups:
            raw = values[g.key]
            if isinstance(raw, GroupGains):
                kp, kd = raw.kp, raw.kd
            else:
                extra = set(raw) - {"kp", "kd"}
                if extra or "kp" not in raw or "kd" not in raw:
                    raise GainsError(f"{g.key}: expected exactly kp and kd, got {sorted(raw)}")
                kp, kd = raw["kp"], raw["kd"]
            checked[g.key] = GroupGains(
                kp=_bounded(f"{g.key}.kp", kp, g.kp_max), kd=_bounded(f"{g.key}.kd", kd, g.kd_max)
            )
        self._config = config
        self._values = MappingProxyType(checked)

    @classmethod
    def defaults(cls, config: RobotConfig) -> Gains:
        """The configuration's default gains."""
        return cls(config, {g.key: GroupGains(g.kp_default, g.kd_default) for g in config.groups})

    def __getitem__(self, key: str) -> GroupGains:
        try:
            return self._values[key]
        except KeyError:
            raise GainsError(f"unknown joint group {key!r}; valid: {', '.join(self._values)}") from None

    def items(self) -> ItemsView[str, GroupGains]:
        return self._values.items()

    def keys(self) -> KeysView[str]:
        return self._values.keys()

    def replace(self, updates: Mapping[str, Mapping[str, float]]) -> Gains:
        """A new value with some groups (and some of kp/kd) changed; all or nothing."""
        unknown = set(updates) - set(self._values)
        if unknown:
            raise GainsError(
                f"unknown joint group(s) {', '.join(sorted(unknown))}; valid: {', '.join(self._values)}"
            )
        merged: dict[str, dict[str, float]] = {k: {"kp": v.kp, "kd": v.kd} for k, v in self._values.items()}
        for key, change in updates.items():
            extra = set(change) - {"kp", "kd"}
            if extra:
                raise GainsError(f"{key}: unknown field(s) {', '.join(sorted(extra))}; valid: kp, kd")
            merged[key].update(change)
        return Gains(self._config, merged)

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {k: {"kp": v.kp, "kd": v.kd} for k, v in self._values.items()}

    @classmethod
    def from_dict(cls, config: RobotConfig, data: Mapping[str, Any]) -> Gains:
        """Whole set from plain data (a preset file, a request body)."""
        if not isinstance(data, Mapping):
            raise GainsError("gains must be a table of group -> {kp, kd}")
        return cls(config, {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()})

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Gains) and dict(self._values) == dict(other._values)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._values.items())))

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}=({v.kp:g}, {v.kd:g})" for k, v in self._values.items())
        return f"Gains({inner})"


def _bounded(name: str, value: Any, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GainsError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or v > hi:
        raise GainsError(f"{name} = {value!r} is outside its bounds [0, {hi:g}]")
    return v
