"""The ``[dynamixel]`` table of a robot configuration, validated.

Maps every joint to a servo (id, model, direction, zero offset), names the bus
(port, baud rate, protocol) and the IMU device on the bus with its register map,
and sets the safety margins of the backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from backends.dynamixel.control_table import ControlTable, table
from controller.config import RobotConfig
from controller.errors import ConfigError

BAUDRATES = (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000)


@dataclass(frozen=True)
class ServoConfig:
    joint: str
    id: int
    model: ControlTable
    direction: int
    offset: float


@dataclass(frozen=True)
class ImuField:
    """Three (gyro, accel) or four (quat, wxyz) consecutive signed little-endian registers."""

    address: int
    size: int
    scale: float
    count: int

    @property
    def end(self) -> int:
        return self.address + self.size * self.count


@dataclass(frozen=True)
class ImuConfig:
    id: int
    model_number: int
    gyro: ImuField
    accel: ImuField
    quat: ImuField
    mount_rad: tuple[float, float] = (0.0, 0.0)
    """The board mounted turned in the body by (roll about x, then pitch) [rad], as ``pushlab
    robot calibrate`` finds it: the readings are turned back by it."""

    @property
    def start(self) -> int:
        return min(self.gyro.address, self.accel.address, self.quat.address)

    @property
    def length(self) -> int:
        return max(self.gyro.end, self.accel.end, self.quat.end) - self.start


@dataclass(frozen=True)
class DynamixelConfig:
    port: str
    baudrate: int
    protocol: float
    servos: tuple[ServoConfig, ...]
    imu: ImuConfig | None
    return_delay_us: float = 0.0
    latency_timer_ms: float = 1.0
    watchdog_margin_s: float = 0.005
    on_watchdog: str = "hold"
    max_failed_cycles: int = 5
    retries: int = 1
    read_velocity: bool = True
    read_current: bool = False
    servo_gains: dict[str, dict[str, int]] | None = None

    def servo(self, joint: str) -> ServoConfig:
        for s in self.servos:
            if s.joint == joint:
                return s
        raise ConfigError(f"no servo for joint {joint!r}")


def _int(t: dict, key: str, where: str, lo: int, hi: int, default: int | None = None) -> int:
    v = t.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise ConfigError(f"{where}.{key}: expected an integer in [{lo}, {hi}], got {v!r}")
    return v


def _float(t: dict, key: str, where: str, lo: float, hi: float, default: float) -> float:
    v = t.get(key, default)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not lo <= v <= hi:
        raise ConfigError(f"{where}.{key}: expected a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _imu_field(t: Any, where: str, count: int) -> ImuField:
    if not isinstance(t, dict) or set(t) - {"address", "size", "scale"}:
        raise ConfigError(f"{where}: expected {{ address, size, scale }}")
    size = _int(t, "size", where, 1, 4, 4)
    if size not in (2, 4):
        raise ConfigError(f"{where}.size: 2 or 4 bytes")
    return ImuField(address=_int(t, "address", where, 0, 1000), size=size,
                    scale=_float(t, "scale", where, 1e-12, 1.0, 1e-6), count=count)


def dynamixel_config(config: RobotConfig, *, port: str | None = None) -> DynamixelConfig:
    """Parse and check ``config.extra['dynamixel']`` against the robot's joints."""
    raw = config.extra.get("dynamixel")
    where = f"{config.name}: [dynamixel]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{config.name}: the robot configuration has no [dynamixel] table")
    allowed = {"port", "baudrate", "protocol", "servos", "imu", "return_delay_us", "latency_timer_ms",
               "watchdog_margin_s", "on_watchdog", "max_failed_cycles", "retries", "read_velocity",
               "read_current", "servo_gains"}
    unknown = set(raw) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; valid: {', '.join(sorted(allowed))}")
    baud = _int(raw, "baudrate", where, 9600, 4_500_000, 1_000_000)
    if baud not in BAUDRATES:
        raise ConfigError(f"{where}.baudrate: {baud} is not a Dynamixel rate; valid: {BAUDRATES}")
    protocol = _float(raw, "protocol", where, 1.0, 2.0, 2.0)
    if protocol not in (1.0, 2.0):
        raise ConfigError(f"{where}.protocol: 1.0 or 2.0")
    servos_raw = raw.get("servos")
    if not isinstance(servos_raw, dict):
        raise ConfigError(f"{where}.servos: a table joint = {{ id, model, direction, offset_rad }}")
    missing = [j for j in config.joints if j not in servos_raw]
    if missing:
        raise ConfigError(f"{where}.servos: no servo for joint(s) {', '.join(missing)}")
    servos = []
    ids: set[int] = set()
    for joint in config.joints:
        s = servos_raw[joint]
        sw = f"{where}.servos.{joint}"
        if not isinstance(s, dict) or set(s) - {"id", "model", "direction", "offset_rad"}:
            raise ConfigError(f"{sw}: expected {{ id, model, direction, offset_rad }}")
        sid = _int(s, "id", sw, 0, 252)
        if sid in ids:
            raise ConfigError(f"{sw}.id: id {sid} is used twice")
        ids.add(sid)
        ct = table(str(s.get("model", "")))
        if ct.protocol != protocol:
            raise ConfigError(f"{sw}.model: {ct.name} speaks Protocol {ct.protocol}, the bus is {protocol}")
        direction = s.get("direction", 1)
        if direction not in (1, -1):
            raise ConfigError(f"{sw}.direction: 1 or -1")
        servos.append(ServoConfig(joint=joint, id=sid, model=ct, direction=int(direction),
                                  offset=_float(s, "offset_rad", sw, -math.pi, math.pi, 0.0)))
    extra_joints = set(servos_raw) - set(config.joints)
    if extra_joints:
        raise ConfigError(f"{where}.servos: {', '.join(sorted(extra_joints))} are not joints of {config.name}")
    imu = None
    if "imu" in raw:
        t = raw["imu"]
        iw = f"{where}.imu"
        if not isinstance(t, dict) or set(t) - {"id", "model_number", "gyro", "accel", "quat", "mount_rad"}:
            raise ConfigError(f"{iw}: expected id, model_number, gyro, accel, quat (and mount_rad)")
        mount = t.get("mount_rad", [0.0, 0.0])
        if (not isinstance(mount, list) or len(mount) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= 0.2 for v in mount)):
            raise ConfigError(f"{iw}.mount_rad: expected [roll, pitch] within +-0.2 rad, got {mount!r}")
        iid = _int(t, "id", iw, 0, 252)
        if iid in ids:
            raise ConfigError(f"{iw}.id: id {iid} is also a servo's")
        imu = ImuConfig(id=iid, model_number=_int(t, "model_number", iw, 0, 65535),
                        gyro=_imu_field(t.get("gyro"), f"{iw}.gyro", 3),
                        accel=_imu_field(t.get("accel"), f"{iw}.accel", 3),
                        quat=_imu_field(t.get("quat"), f"{iw}.quat", 4),
                        mount_rad=(float(mount[0]), float(mount[1])))
    on_watchdog = raw.get("on_watchdog", "hold")
    if on_watchdog not in ("hold", "torque_off"):
        raise ConfigError(f"{where}.on_watchdog: 'hold' or 'torque_off'")
    return DynamixelConfig(
        port=port or str(raw.get("port", "/dev/ttyUSB0")), baudrate=baud, protocol=protocol, servos=tuple(servos),
        imu=imu, return_delay_us=_float(raw, "return_delay_us", where, 0, 508, 0.0),
        latency_timer_ms=_float(raw, "latency_timer_ms", where, 0.5, 16, 1.0),
        watchdog_margin_s=_float(raw, "watchdog_margin_s", where, 0.0005, 1.0, 0.005), on_watchdog=on_watchdog,
        max_failed_cycles=_int(raw, "max_failed_cycles", where, 1, 1000, 5), retries=_int(raw, "retries", where, 0, 5, 1),
        read_velocity=bool(raw.get("read_velocity", True)), read_current=bool(raw.get("read_current", False)),
        servo_gains=raw.get("servo_gains"),
    )
