"""The Dynamixel backend: the controller's joint targets on a real bus of servos.

It talks through dynamixel-sdk's ``PortHandler``/``PacketHandler`` and its group sync
read/write (never hand-built packets). Each tick: :meth:`~DynamixelBackend.sense` reads (one
sync read of present current, velocity and position, fast where every servo supports it, and
one read of the IMU), the controller computes, and :meth:`~DynamixelBackend.step` writes one
sync write of goal positions (when armed). Safety: torque goes on only in
:meth:`DynamixelBackend.arm` (the backend starts disarmed); ``read_only`` writes nothing, not
even torque; :meth:`stop` (e-stop), :meth:`close` and any unhandled error turn torque off; a
tick later than the period plus a margin holds the pose (or turns torque off) instead of sending
a target computed late; failed cycles are retried and counted, ``max_failed_cycles`` in a row
stop safely; servo hardware errors are surfaced.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import logging
import struct
import time
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, TypeVar

import numpy as np

from backends.base import Backend, BackendError
from backends.dynamixel.config import DynamixelConfig, dynamixel_config
from backends.dynamixel.control_table import (
    CURRENT_UNIT_A,
    TORQUE_PER_AMP_NM,
    describe_hardware_error,
    rad_to_ticks,
    signed,
    ticks_to_rad,
)
from backends.dynamixel.imu import ImuDecoder
from backends.dynamixel.ports import FIRST_ANSWER_S, PTY_LATENCY_TIMER_MS, PTY_SETUP_PATIENCE_S, is_pseudo_terminal
from controller.config import RobotConfig
from controller.errors import PushlabError, SafetyError
from controller.types import Command, Observation

try:
    from termios import error as _TermiosError  # what pyserial raises when the device is gone
except ImportError:  # not POSIX
    _TermiosError = OSError  # type: ignore[misc,assignment]

_F = TypeVar("_F")


def _bus_errors(fn: _F) -> _F:
    """An operating-system error on the bus (the adapter unplugged, the virtual robot gone: EIO
    from the port, a termios error from pyserial) is a :class:`BackendError`, so the runtime
    halts with the torque off and keeps serving, instead of losing its control thread."""

    @functools.wraps(fn)  # type: ignore[arg-type]
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(self, *args, **kwargs)  # type: ignore[operator]
        except (OSError, _TermiosError) as exc:
            raise BackendError(f"Dynamixel bus lost: {type(exc).__name__}: {exc}") from exc

    return wrapper  # type: ignore[return-value]

log = logging.getLogger("pushlab.dynamixel")

def _sdk() -> ModuleType:
    try:
        import dynamixel_sdk
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise PushlabError("the Dynamixel backend needs dynamixel-sdk (pip install dynamixel-sdk)") from exc
    return dynamixel_sdk


@dataclass
class BusStats:
    cycles: int = 0
    failed_cycles: int = 0
    consecutive_failures: int = 0
    retries: int = 0
    watchdog_trips: int = 0
    last_error: str | None = None
    hardware_errors: dict[str, list[str]] = field(default_factory=dict)
    cycle_ms: float = 0.0
    bytes_per_cycle: int = 0


class DynamixelBackend(Backend):
    """A robot on a Dynamixel bus.

    Args:
        config: The robot configuration (with ``[dynamixel]``).
        dx: Bus configuration; parsed from ``config`` when omitted (``port`` overrides its port).
        read_only: Read everything, write nothing.
    """

    busy_waits = True  # the SDK spins on its packet timeouts: no real-time class for its thread

    def __init__(self, config: RobotConfig, dx: DynamixelConfig | None = None, *, port: str | None = None,
                 read_only: bool = False) -> None:
        sdk = _sdk()
        self.config = config
        self.dx = dx or dynamixel_config(config, port=port)
        self._imu = ImuDecoder(self.dx.imu) if self.dx.imu is not None else None
        self.read_only = read_only
        self.joint_names, self.control_period_s, self.stats = config.joints, config.control_period_s, BusStats()
        self.command_latencies_s: collections.deque[float] = collections.deque(maxlen=6000)  # read -> goals sent [s]
        self.latencies_counted = 0  # how many were ever appended there
        self.armed, self._closed = False, False
        # The SDK's timeouts busy-wait on this module global (16 ms by default): a reply is
        # awaited for 2 latency timers + 2 ms + the bytes' time. A pseudo-terminal (the virtual
        # robot) has no USB adapter's timer: its latency is the scheduler's, and on a busy
        # computer a 1 ms timer times out replies that are on their way.
        pty = is_pseudo_terminal(self.dx.port)
        self.latency_timer_ms = max(self.dx.latency_timer_ms, PTY_LATENCY_TIMER_MS) if pty else self.dx.latency_timer_ms
        # Set-up (pings and configuration writes, not the loop's reads) keeps trying for this
        # long on a pseudo-terminal: the virtual robot's late answers on a busy computer are
        # late, not lost. A real bus gets its three tries.
        self._setup_patience_s = PTY_SETUP_PATIENCE_S if pty else 0.0
        sdk.port_handler.LATENCY_TIMER = self.latency_timer_ms
        self.port = sdk.PortHandler(self.dx.port)
        self.ph = sdk.PacketHandler(self.dx.protocol)
        try:
            if not self.port.openPort():
                raise BackendError(f"cannot open {self.dx.port}")
        except Exception as exc:  # serial.SerialException and friends
            raise BackendError(f"cannot open {self.dx.port}: {exc}") from exc
        if not self.port.setBaudRate(self.dx.baudrate):
            raise BackendError(f"cannot set {self.dx.baudrate} baud on {self.dx.port}")
        self._servos = self.dx.servos
        self._order = np.array([config.joints.index(s.joint) for s in self._servos])
        try:
            self._check_devices()
            if not read_only:
                self._configure()
            self._build_groups(sdk)
        except BaseException:
            self._torque_off_quietly()
            self.port.closePort()
            raise
        self._last_step: float | None = None
        self._last_obs: Observation | None = None
        self._sensed_ms: float | None = None  # this tick's reading, when sense took it [ms] (from _read_at)
        self._t0 = time.monotonic()

    # -- set-up ------------------------------------------------------------------------------------

    def _check_devices(self) -> None:
        problems = []
        for k, s in enumerate(self._servos):
            # The first device gets up to FIRST_ANSWER_S to answer: a servo boots for a few
            # hundred ms after power-on, and the virtual robot starts up on a busy computer.
            number, result, error = self._ping(s.id, patience_s=FIRST_ANSWER_S if k == 0 else self._setup_patience_s)
            if result != 0:
                problems.append(f"{s.joint} (id {s.id}): no answer ({self.ph.getTxRxResult(result)})")
            elif number != s.model.model_number:
                problems.append(f"{s.joint} (id {s.id}): model {number}, expected {s.model.name} "
                                f"({s.model.model_number})")
        if self.dx.imu is not None:
            number, result, _ = self._ping(self.dx.imu.id, patience_s=self._setup_patience_s)
            if result != 0:
                problems.append(f"IMU (id {self.dx.imu.id}): no answer")
            elif number != self.dx.imu.model_number:
                problems.append(f"IMU (id {self.dx.imu.id}): model {number}, expected {self.dx.imu.model_number}")
        if problems:
            raise BackendError("Dynamixel bus check failed: " + "; ".join(problems))

    def _ping(self, dxl_id: int, patience_s: float = 0.0) -> tuple[int, int, int]:
        """A ping, tried three times (and for at least ``patience_s``) before a device counts as
        missing (a busy bus drops one)."""
        deadline, tries = time.monotonic() + patience_s, 0
        while True:
            number, result, error = self.ph.ping(self.port, dxl_id)
            tries += 1
            if result == 0 or (tries >= 3 and time.monotonic() >= deadline):
                return number, result, error
            self.stats.retries += 1

    def _write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        deadline, tries = time.monotonic() + self._setup_patience_s, 0
        while True:
            result, error = fn(self.port, dxl_id, address, value)
            tries += 1
            if result == 0:
                return
            if tries >= 1 + max(self.dx.retries, 2) and time.monotonic() >= deadline:
                break
            self.stats.retries += 1
        raise BackendError(f"write to id {dxl_id} @{address} failed: {self.ph.getTxRxResult(result)}")

    def _configure(self) -> None:
        for s in self._servos:
            ct = s.model
            self._write(s.id, ct.item("torque_enable").address, 1, 0)
            self._write(s.id, ct.item("return_delay_time").address, 1,
                        int(round(self.dx.return_delay_us / ct.return_delay_unit_us)))
            if "operating_mode" in ct.items:
                self._write(s.id, ct.item("operating_mode").address, 1, 3)  # position control
        for joint_group, gains in (self.dx.servo_gains or {}).items():
            self.set_servo_gains(joint_group, gains)

    @_bus_errors
    def set_servo_gains(self, group: str, gains: dict[str, int]) -> None:
        """Servo position P/I/D gains (the servos' own units) for the joints of a group key."""
        if self.read_only:
            raise SafetyError("read-only: servo gains are not written")
        joints = self.config.group(group).joints
        for s in self._servos:
            if s.joint in joints:
                for name in ("p", "i", "d"):
                    if name in gains:
                        item = s.model.item(f"position_{name}_gain")
                        self._write(s.id, item.address, item.size, int(gains[name]))

    def _build_groups(self, sdk: ModuleType) -> None:
        ct = self._servos[0].model
        self._pos_item = ct.item("present_position")
        self._vel_item = ct.item("present_velocity")
        self._goal_item = ct.item("goal_position")
        self._protocol2 = self.dx.protocol == 2.0
        self._cur_item = ct.items.get("present_current")
        self.present_current_A = np.zeros(len(self._servos))  # per servo [A], with read_current (X-series)
        if self._protocol2:
            start = self._vel_item.address if self.dx.read_velocity else self._pos_item.address
            if self.dx.read_current and self._cur_item is not None:
                start = self._cur_item.address  # 126: current, 128: velocity, 132: position, one read
            self._read_start = start
            self._read_len = self._pos_item.address + self._pos_item.size - start
            self._sync_read = sdk.GroupSyncRead(self.port, self.ph, start, self._read_len)
            for s in self._servos:
                self._sync_read.addParam(s.id)
            self._fast = all(s.model.fast_sync_read for s in self._servos)
            err = ct.item("hardware_error_status")
            self._error_read = sdk.GroupSyncRead(self.port, self.ph, err.address, err.size)
            for s in self._servos:
                self._error_read.addParam(s.id)
        else:
            self._sync_read = None
            self._fast = False
        self._sync_write = sdk.GroupSyncWrite(self.port, self.ph, self._goal_item.address, self._goal_item.size)
        n = len(self._servos)
        # Wire bytes of one cycle (Protocol 2.0, no stuffing): for the bus benchmark.
        write = 14 + n * (1 + self._goal_item.size)
        read_tx = 14 + n
        read_rx = (8 + n * (self._read_len + 4) + 2) if self._fast else n * (11 + self._read_len)
        imu = (14 + 11 + self.dx.imu.length) if self.dx.imu is not None else 0
        self.stats.bytes_per_cycle = (0 if self.read_only else write) + read_tx + read_rx + imu

    # -- Backend -----------------------------------------------------------------------------------

    @_bus_errors
    def arm(self) -> None:
        """Torque on, holding the present pose first (never a jump to an old goal)."""
        if self.read_only:
            raise SafetyError("read-only mode: the servos are never armed")
        obs = self._read()
        self._send_goals(obs.q)
        for s in self._servos:
            self._write(s.id, s.model.item("torque_enable").address, 1, 1)
        self.armed, self._last_step = True, None  # a new run of ticks: the watchdog times from its first
        log.info("Dynamixel servos armed (torque on)")

    @_bus_errors
    def disarm(self) -> None:
        self._torque_off_quietly()
        self.armed = False

    @_bus_errors
    def reset(self) -> Observation:
        """A real robot is not reset by software: read where it is (retried as a cycle's reads
        are: a busy bus drops a reply now and then)."""
        last: Exception | None = None
        for _ in range(1 + max(self.dx.retries, 2)):
            try:
                obs = self._read()
            except (_CommError, IndexError, OSError) as exc:
                last = exc
                self.stats.retries += 1
                continue
            self._last_obs = obs
            return obs
        raise BackendError(f"the first reading failed: {last}")

    @_bus_errors
    def sense(self) -> Observation:
        """Read now; the next :meth:`step` only writes (:meth:`Backend.sense`)."""
        if self._closed:
            raise BackendError("the Dynamixel backend is closed")
        self._read_at = t0 = time.perf_counter()
        obs = self._read_with_retries()
        self._sensed_ms = (time.perf_counter() - t0) * 1000.0
        self._last_obs = obs
        return obs

    @_bus_errors
    def step(self, command: Command) -> Observation:
        if self._closed:
            raise BackendError("the Dynamixel backend is closed")
        now = time.monotonic()
        gap = None if self._last_step is None else now - self._last_step
        self._last_step = now
        sensed_ms, self._sensed_ms = self._sensed_ms, None
        t0 = time.perf_counter()
        if gap is not None and gap > self.control_period_s + self.dx.watchdog_margin_s:
            self.stats.watchdog_trips += 1
            self.stats.last_error = (f"watchdog: {1000 * gap:.1f} ms since the last tick "
                                     f"(period {1000 * self.control_period_s:.0f} ms); pose held")
            if self.dx.on_watchdog == "torque_off" and self.armed:
                self.disarm()
        elif self.armed and not self.read_only:
            q = np.asarray(command.q_target, dtype=float)
            if q.shape != (len(self.joint_names),) or not np.all(np.isfinite(q)):
                raise BackendError("command must be finite joint targets")
            self._send_goals(q)
            if sensed_ms is not None:
                self.command_latencies_s.append(time.perf_counter() - self._read_at)
                self.latencies_counted += 1
        obs = self._read_with_retries() if sensed_ms is None else self._last_obs  # read unless sensed
        assert obs is not None
        self.stats.cycle_ms = (time.perf_counter() - t0) * 1000.0 + (sensed_ms or 0.0)  # the bus's time
        self.stats.cycles += 1
        self._last_obs = obs
        return obs

    def stop(self) -> None:
        """E-stop: torque off now."""
        self._torque_off_quietly()
        self.armed = False

    def resume(self) -> None:
        """After an e-stop the robot stays disarmed: arm it explicitly."""

    def close(self) -> None:
        if self._closed:
            return
        self._torque_off_quietly()
        self.armed = False
        self._closed = True
        with contextlib.suppress(Exception):  # closing a vanished port
            self.port.closePort()

    def present_torque_Nm(self) -> np.ndarray:
        """Each joint's torque from its servo's last present current [N*m] (NaN: not read)."""
        out = np.full(len(self.joint_names), np.nan)
        if self.dx.read_current and self._cur_item is not None:
            out[self._order] = self.present_current_A * TORQUE_PER_AMP_NM
        return out

    @_bus_errors
    def time_single_reads(self, n: int) -> list[float]:
        """``n`` reads of the first servo's present position, each timed [s]: the bus's round trip."""
        s, out = self._servos[0], []
        read = self.ph.read4ByteTxRx if self._pos_item.size == 4 else self.ph.read2ByteTxRx
        for _ in range(n):
            t0 = time.perf_counter()
            if read(self.port, s.id, self._pos_item.address)[1] == 0:
                out.append(time.perf_counter() - t0)
        return out

    def set_read_current(self, on: bool) -> None:
        """Read each servo's present current with its position from the next reading on, or not."""
        self.dx = dataclasses.replace(self.dx, read_current=on)
        self._build_groups(_sdk())

    def status(self) -> dict:
        out = {"armed": self.armed, "read_only": self.read_only, "port": self.dx.port,
               "baudrate": self.dx.baudrate, **self.stats.__dict__}
        if self.dx.read_current:
            out["current_max_A"] = round(float(np.abs(self.present_current_A).max()), 3)
        return out

    # -- I/O ---------------------------------------------------------------------------------------

    def _torque_off_quietly(self) -> None:
        """Torque off: one broadcast write reaches every servo at once, then each is confirmed."""
        if self.read_only:
            return
        address = self._servos[0].model.item("torque_enable").address
        with contextlib.suppress(Exception):  # best effort on the way down
            self.ph.write1ByteTxOnly(self.port, 0xFE, address, 0)
        for s in self._servos:
            with contextlib.suppress(Exception):
                self.ph.write1ByteTxRx(self.port, s.id, s.model.item("torque_enable").address, 0)

    def _send_goals(self, q: np.ndarray) -> None:
        sw = self._sync_write
        sw.clearParam()
        for s, j in zip(self._servos, self._order.tolist(), strict=True):
            tick = rad_to_ticks(float(q[j]), s.model, s.direction, s.offset)
            sw.addParam(s.id, list(struct.pack("<i" if self._goal_item.size == 4 else "<H", tick)))
        result = sw.txPacket()
        if result != 0:
            raise _CommError(f"sync write failed: {self.ph.getTxRxResult(result)}")

    def _read_with_retries(self) -> Observation:
        last: Exception | None = None
        for attempt in range(self.dx.retries + 1):
            try:
                obs = self._read()
            except (_CommError, IndexError, OSError) as exc:
                # IndexError: dynamixel-sdk's fast sync read indexes a short (stale or cut) reply;
                # OSError: the port itself failed (a pulled adapter).
                last = exc if isinstance(exc, _CommError) else _CommError(f"{type(exc).__name__}: {exc}")
                if attempt < self.dx.retries:
                    self.stats.retries += 1
                continue
            self.stats.consecutive_failures = 0
            return obs
        self.stats.failed_cycles += 1
        self.stats.consecutive_failures += 1
        self.stats.last_error = str(last)
        if self.stats.consecutive_failures >= self.dx.max_failed_cycles:
            self.stop()
            raise BackendError(f"Dynamixel bus lost: {self.stats.consecutive_failures} consecutive failed cycles "
                               f"({last}); torque off")
        # Keep the loop going on the last good reading; the failure is counted and shown.
        assert self._last_obs is not None
        return self._last_obs

    def _read(self) -> Observation:
        n = len(self._servos)
        q = np.empty(len(self.joint_names))
        qd = np.zeros(len(self.joint_names))
        errors: dict[str, list[str]] = {}
        if self._protocol2:
            gsr = self._sync_read
            result = gsr.fastSyncRead() if self._fast else gsr.txRxPacket()
            if result != 0:
                raise _CommError(f"sync read failed: {self.ph.getTxRxResult(result)}")
            for s, j in zip(self._servos, self._order.tolist(), strict=True):
                if not gsr.isAvailable(s.id, self._pos_item.address, self._pos_item.size):
                    raise _CommError(f"no data from {s.joint} (id {s.id})")
                pos = signed(gsr.getData(s.id, self._pos_item.address, 4), 4)
                q[j] = ticks_to_rad(pos, s.model, s.direction, s.offset)
                if self.dx.read_velocity:
                    vel = signed(gsr.getData(s.id, self._vel_item.address, 4), 4)
                    qd[j] = s.direction * vel * s.model.rad_s_per_tick
            if self.dx.read_current and self._cur_item is not None:
                for k, s in enumerate(self._servos):
                    raw = signed(gsr.getData(s.id, self._cur_item.address, 2), 2)
                    self.present_current_A[k] = s.direction * raw * CURRENT_UNIT_A
            alerts = self._alerts()
        else:  # Protocol 1.0: one read per servo (AX-12 has no bulk read)
            alerts = []
            for s, j in zip(self._servos, self._order.tolist(), strict=True):
                pos, result, error = self.ph.read2ByteTxRx(self.port, s.id, self._pos_item.address)
                if result != 0:
                    raise _CommError(f"read of {s.joint} failed: {self.ph.getTxRxResult(result)}")
                q[j] = ticks_to_rad(pos, s.model, s.direction, s.offset)
                if error:
                    errors[s.joint] = describe_hardware_error(error, 1.0)
        if self._protocol2 and self.stats.cycles % 10 == 0:
            item = self._servos[0].model.item("hardware_error_status")
            for s in alerts:
                errors[s.joint] = describe_hardware_error(self._error_read.getData(s.id, item.address, 1), 2.0)
        elif self._protocol2:
            errors = self.stats.hardware_errors  # not polled this cycle: keep what we know
        if errors != self.stats.hardware_errors:
            if errors:
                log.error("servo hardware errors: %s", errors)
            self.stats.hardware_errors = errors
        quat, gyro, accel = self._read_imu()
        assert n == len(self._servos)
        return Observation(time=time.monotonic() - self._t0, q=q, qd=qd, imu_quat=quat, gyro=gyro, accel=accel)

    def _alerts(self) -> list:
        """Servos with a hardware error, from a 1-byte sync read every 10th cycle.

        GroupSyncRead drops the status packets' error bytes; a servo with a hardware
        error keeps its Hardware Error Status set until rebooted, so polling finds it.
        """
        if self.stats.cycles % 10:
            return []
        gsr = self._error_read
        result = gsr.fastSyncRead() if self._fast else gsr.txRxPacket()
        if result != 0:
            return []
        item = self._servos[0].model.item("hardware_error_status")
        return [s for s in self._servos if gsr.isAvailable(s.id, item.address, 1) and gsr.getData(s.id, item.address, 1)]

    def _read_imu(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        imu = self.dx.imu
        if imu is None or self._imu is None:
            return np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, 9.81])
        data, result, error = self.ph.readTxRx(self.port, imu.id, imu.start, imu.length)
        if result != 0:
            raise _CommError(f"IMU read failed: {self.ph.getTxRxResult(result)}")
        try:
            return self._imu.decode(bytes(data))
        except ValueError as exc:
            raise _CommError(str(exc)) from None


class _CommError(BackendError):
    """One failed transaction (retried and counted; a BackendError if it escapes)."""
