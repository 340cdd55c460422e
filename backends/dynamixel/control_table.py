"""Dynamixel control tables and unit conversion (no I/O here).

Each supported servo model has a :class:`ControlTable`: its protocol, model
number, the addresses and sizes of the items pushlab uses, and its units.
Conversions between joint angles [rad] and ticks take the joint's direction and
zero offset from the robot configuration. Addresses are from the ROBOTIS
e-manual control tables of each model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller.errors import ConfigError


@dataclass(frozen=True)
class Item:
    address: int
    size: int


@dataclass(frozen=True)
class ControlTable:
    """One servo model.

    Attributes:
        name: Model name as the configuration spells it.
        protocol: 1.0 or 2.0.
        model_number: What a ping returns.
        ticks_per_rev: Position resolution over a full turn (AX: 1024 over 300 deg).
        centre_tick: Tick of the zero angle.
        min_tick, max_tick: Position range.
        rpm_per_tick: Velocity unit [rev/min per tick].
        items: name -> Item (torque_enable, goal_position, present_position, ...).
        return_delay_unit_us: Return Delay Time unit [us].
        fast_sync_read: The model answers Fast Sync Read (Protocol 2.0 X-series firmware 46+).
    """

    name: str
    protocol: float
    model_number: int
    ticks_per_rev: float
    centre_tick: int
    min_tick: int
    max_tick: int
    rpm_per_tick: float
    items: dict[str, Item] = field(default_factory=dict)
    return_delay_unit_us: float = 2.0
    fast_sync_read: bool = False

    def item(self, name: str) -> Item:
        try:
            return self.items[name]
        except KeyError:
            raise ConfigError(f"{self.name} has no control table item {name!r}") from None

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.ticks_per_rev

    @property
    def rad_s_per_tick(self) -> float:
        return self.rpm_per_tick * 2.0 * math.pi / 60.0


CURRENT_UNIT_A = 0.00269
"""X-series Present Current unit [A per LSB] (2.69 mA)."""
TORQUE_PER_AMP_NM = 1.0
"""Torque per ampere of an X-series servo near its rated point [N*m/A] (XM430-W350 at 12 V:
about 1.0; the e-manual's performance graph). Both sides of the virtual bus use it."""

_X_ITEMS = {
    "model_number": Item(0, 2), "return_delay_time": Item(9, 1), "operating_mode": Item(11, 1),
    "torque_enable": Item(64, 1), "hardware_error_status": Item(70, 1), "position_d_gain": Item(80, 2),
    "position_i_gain": Item(82, 2), "position_p_gain": Item(84, 2), "goal_position": Item(116, 4),
    "realtime_tick": Item(120, 2), "present_current": Item(126, 2), "present_velocity": Item(128, 4), "present_position": Item(132, 4),
    "present_input_voltage": Item(144, 2), "present_temperature": Item(146, 1),
}
_P1_MX_ITEMS = {
    "model_number": Item(0, 2), "return_delay_time": Item(5, 1), "torque_enable": Item(24, 1),
    "position_d_gain": Item(26, 1), "position_i_gain": Item(27, 1), "position_p_gain": Item(28, 1),
    "goal_position": Item(30, 2), "present_position": Item(36, 2), "present_velocity": Item(38, 2),
    "present_load": Item(40, 2), "present_input_voltage": Item(42, 1), "present_temperature": Item(43, 1),
}
_P1_AX_ITEMS = {k: v for k, v in _P1_MX_ITEMS.items() if not k.startswith("position_")}


def _x(name: str, number: int) -> ControlTable:
    return ControlTable(name=name, protocol=2.0, model_number=number, ticks_per_rev=4096, centre_tick=2048,
                        min_tick=0, max_tick=4095, rpm_per_tick=0.229, items=_X_ITEMS, fast_sync_read=True)


MODELS: dict[str, ControlTable] = {
    "XM430-W350": _x("XM430-W350", 1020),
    "XM430-W210": _x("XM430-W210", 1030),
    "XL430-W250": _x("XL430-W250", 1060),
    "XL330-M288": _x("XL330-M288", 1200),
    "MX-28-2.0": _x("MX-28-2.0", 30),
    "MX-64-2.0": _x("MX-64-2.0", 311),
    "MX-106-2.0": _x("MX-106-2.0", 321),
    "MX-28": ControlTable(name="MX-28", protocol=1.0, model_number=29, ticks_per_rev=4096, centre_tick=2048,
                          min_tick=0, max_tick=4095, rpm_per_tick=0.114, items=_P1_MX_ITEMS),
    "AX-12A": ControlTable(name="AX-12A", protocol=1.0, model_number=12, ticks_per_rev=1024 * 360 / 300,
                           centre_tick=512, min_tick=0, max_tick=1023, rpm_per_tick=0.111, items=_P1_AX_ITEMS),
}


def table(model: str) -> ControlTable:
    try:
        return MODELS[model]
    except KeyError:
        raise ConfigError(f"unknown Dynamixel model {model!r}; known: {', '.join(MODELS)}") from None


# Hardware Error Status bits (X-series); Protocol 1.0 reports the same causes in its error byte.
HARDWARE_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock",
                       5: "overload"}
PROTOCOL1_ERROR_BITS = {0: "input voltage", 1: "angle limit", 2: "overheating", 3: "range", 4: "checksum",
                        5: "overload", 6: "instruction"}


def describe_hardware_error(bits: int, protocol: float = 2.0) -> list[str]:
    names = HARDWARE_ERROR_BITS if protocol == 2.0 else PROTOCOL1_ERROR_BITS
    return [name for bit, name in names.items() if bits & (1 << bit)]


def rad_to_ticks(q: float, ct: ControlTable, direction: int, offset: float) -> int:
    """Joint angle [rad] -> goal position ticks, clamped to the servo's range."""
    tick = ct.centre_tick + direction * (q - offset) / ct.rad_per_tick
    return int(min(max(round(tick), ct.min_tick), ct.max_tick))


def ticks_to_rad(tick: int, ct: ControlTable, direction: int, offset: float) -> float:
    """Present position ticks -> joint angle [rad]."""
    return offset + direction * (tick - ct.centre_tick) * ct.rad_per_tick


def signed(value: int, size: int) -> int:
    """Two's complement of a little-endian unsigned field of ``size`` bytes."""
    bits = 8 * size
    return value - (1 << bits) if value >= 1 << (bits - 1) else value
