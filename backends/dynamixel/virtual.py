"""A virtual Dynamixel robot: Protocol 2.0 on a pseudo-terminal, MuJoCo behind it.

Every servo of the robot configuration, and its IMU device, answers on one pty
(ping, read, write, sync read, sync write, fast sync read; CRC-16 and byte
stuffing; status packets with their error byte). A simulation thread steps the
robot in real time: goal positions drive the position actuators of servos with
torque on (torque off = a limp joint), and present position/velocity/current
and the IMU registers come from the simulation.

The robot hangs on its stand (the simulation holds still) until it is armed the
first time, as a real robot is held before its servos are switched on.

Faults to test the hardware path against: dropped replies, corrupted CRCs, a
servo's hardware error bit, and the whole bus disappearing.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import random
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass, replace

import numpy as np

from backends.base import GroundTruth, PushRequest
from backends.dynamixel import push_rig
from backends.dynamixel.config import DynamixelConfig, ImuConfig, ServoConfig, dynamixel_config
from backends.dynamixel.control_table import CURRENT_UNIT_A, TORQUE_PER_AMP_NM, rad_to_ticks, ticks_to_rad
from backends.dynamixel.protocol2 import (
    BROADCAST_ID,
    ERR_ALERT,
    ERR_CRC,
    ERR_DATA_LENGTH,
    ERR_INSTRUCTION,
    FAST_SYNC_READ,
    PING,
    READ,
    SYNC_READ,
    SYNC_WRITE,
    WRITE,
    Instruction,
    Parser,
    crc16,
    status_packet,
)
from backends.dynamixel.sim_clock import MAX_CATCH_UP_S, SimTiming
from backends.mujoco_backend import MuJoCoBackend
from backends.plant import Plant, apply_to_model, load_plant, nominal_plant
from backends.plant_effects import Gears, ImuBoard
from backends.priority import ahead_of_other_work
from backends.realism import tilted
from controller.config import RobotConfig
from controller.estimator import quat_to_mat
from controller.types import Command

log = logging.getLogger("pushlab.virtual")

MEMORY = 256
FIRMWARE = 52


@dataclass
class Faults:
    """What the virtual bus does wrong, settable while it runs."""

    drop_rate: float = 0.0
    corrupt_next: int = 0
    corrupt_rate: float = 0.0
    gone: bool = False


class VirtualDevice:
    """One device's control table memory."""

    def __init__(self, dxl_id: int, model_number: int) -> None:
        self.id = dxl_id
        self.mem = bytearray(MEMORY)
        self.mem[0:2] = struct.pack("<H", model_number)
        self.mem[6] = FIRMWARE
        self.mem[7] = dxl_id
        self.mem[9] = 250  # Return Delay Time: 500 us, the factory default

    def read(self, address: int, length: int) -> bytes | None:
        if address + length > MEMORY:
            return None
        return bytes(self.mem[address:address + length])

    def write(self, address: int, data: bytes) -> bool:
        if address + len(data) > MEMORY or address < 9:  # 0-8: model, firmware, id, baud (EEPROM, read only here)
            return False
        self.mem[address:address + len(data)] = data
        return True

    @property
    def hardware_error(self) -> int:
        return self.mem[70]


# White noise (std) on every IMU sample: gyro [rad/s], accelerometer [m/s^2], orientation [rad].
# About a MEMS IMU's at 100 Hz (0.005 deg/s/sqrt(Hz), 150 ug/sqrt(Hz)); the fused orientation
# jitters by a tenth of a milliradian.
IMU_NOISE = (0.001, 0.015, 1e-4)
ACCEL_FILTER_S = 0.01
"""The accelerometer's digital low-pass filter: the mean of the last 10 ms of samples (about a
MEMS IMU's at 44 Hz, an MPU-6050's DLPF: -3 dB near 44 Hz, 5 ms of delay). A MEMS chip filters
before it is read; sampled bare once a tick, the simulated accelerometer aliases the feet's
contact chatter (research/zero_sway.py)."""

class VirtualRobot:
    """The simulated robot and its bus.

    Args:
        config: The robot configuration (with its ``[dynamixel]`` table).
        dx: The bus configuration (parsed from ``config`` when omitted).
        seed: Seed of the fault injection's random numbers and of the IMU's noise.
        plant: The hidden plant (:mod:`backends.plant`): a :class:`Plant`, a plant
            file's path or ``random:SEED``; the model as it is when omitted.

    The IMU reads as a MEMS one does, with white noise on every sample (``IMU_NOISE``): a
    simulated IMU would otherwise repeat its registers bit for bit while the robot is held
    still on its stand, which is how a frozen sensor looks, and the controller refuses that.
    """

    def __init__(self, config: RobotConfig, dx: DynamixelConfig | None = None, *, seed: int = 0,
                 plant: Plant | str | None = None) -> None:
        self.config = config
        self.dx = dx or dynamixel_config(config)
        self.faults = Faults()
        self._rng = random.Random(seed)
        self._imu_rng = np.random.default_rng(seed)
        self._accel_window: collections.deque = collections.deque(
            maxlen=max(1, round(ACCEL_FILTER_S / config.physics_dt_s)))
        # The simulation steps at the physics rate (2 ms), reading goals and writing present
        # values every step: servos act on a goal within a millisecond, not at the next 10 ms.
        # keep_lock=False: the bus thread answers the SDK while the physics steps.
        self.sim = MuJoCoBackend(replace(config, control_period_s=config.physics_dt_s), keep_lock=False)
        # The hidden plant goes into the simulated robot before its first step; the host never sees it.
        if isinstance(plant, str):
            plant = load_plant(plant, config, self.sim.model)
        self.plant = plant if plant is not None else nominal_plant(config, self.sim.model)
        if plant is not None:
            apply_to_model(plant, config, self.sim.model)
        # One step before the bus opens: the first loads the backend's compiled kernels (a few
        # hundred ms with the interpreter lock held), which would time out the first packets.
        self.sim.step(Command(self.sim.rm.q_nominal))
        self._obs = self.sim.reset()
        self.servos: dict[int, tuple[ServoConfig, VirtualDevice]] = {}
        for s in self.dx.servos:
            dev = VirtualDevice(s.id, s.model.model_number)
            dev.mem[11] = 3  # position control mode
            dev.mem[84:86] = struct.pack("<H", 800)
            dev.mem[144:146] = struct.pack("<H", 120)  # 12.0 V
            dev.mem[146] = 35
            self.servos[s.id] = (s, dev)
        self.imu: tuple[ImuConfig, VirtualDevice] | None = None
        if self.dx.imu is not None:
            self.imu = (self.dx.imu, VirtualDevice(self.dx.imu.id, self.dx.imu.model_number))
        # The push rig (backends.dynamixel.push_rig), unless a servo or the IMU has its id.
        used = {s.id for s in self.dx.servos} | ({self.dx.imu.id} if self.dx.imu is not None else set())
        self.rig = VirtualDevice(push_rig.RIG_ID, push_rig.RIG_MODEL_NUMBER) if push_rig.RIG_ID not in used else None
        self._servo_joint = np.array([config.joints.index(s.joint) for s in self.dx.servos])
        joints = [s.joint for s in self.dx.servos]
        pl = self.plant
        # Per servo: how its encoder sees its joint, its deadband and play (the same gears as the
        # simulation given this plant); the IMU board as mounted, sampled every physics step.
        self._gears = Gears.of(pl, config, joints)
        self._board = ImuBoard.of(pl, config.physics_dt_s)
        self._imu_noise = tuple(pl.imu_noise_scale * v for v in IMU_NOISE)  # gyro, accel, orientation
        self._act = self.sim.rm.actuator_ids
        m = self.sim.model
        self._kp = m.actuator_gainprm[self._act, 0].copy()
        self._bias = m.actuator_biasprm[self._act, :3].copy()
        self._torque = np.zeros(len(self.dx.servos), dtype=bool)
        self._armed_once = False
        self._lock = threading.Lock()  # the devices' memory
        self._sim_lock = threading.Lock()  # the simulation
        self._parser = Parser()
        self._running = threading.Event()
        self._threads: list[threading.Thread] = []
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.device = os.ttyname(self.slave_fd)
        self.packets = 0
        self.timing = SimTiming()
        self._write_registers()
        for _, dev in self.servos.values():
            dev.mem[116:120] = dev.mem[132:136]  # at power-up a servo's goal is where it is

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> None:
        self._running.set()
        for target, name in ((self._serve, "virtual-bus"), (self._simulate, "virtual-sim")):
            t = threading.Thread(target=ahead_of_other_work(target), name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._running.clear()
        for t in self._threads:
            t.join(timeout=2)
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)

    # -- what a test or the command line does --------------------------------------------------

    def push(self, request: PushRequest) -> None:
        with self._sim_lock:
            self.sim.push(request)

    def request_stand_up(self) -> bool:
        """Stand the robot up at the next step, as the push rig does (False: no rig)."""
        if self.rig is not None:
            with self._lock:
                self.rig.mem[push_rig.STAND] = 1
        return self.rig is not None

    def set_hardware_error(self, dxl_id: int, bit: int) -> None:
        with self._lock:
            self.servos[dxl_id][1].mem[70] |= 1 << bit

    def clear_hardware_errors(self) -> None:
        with self._lock:
            for _, dev in self.servos.values():
                dev.mem[70] = 0

    def disappear(self) -> None:
        """Stop answering and hang up the line (as when the USB adapter is pulled)."""
        self.faults.gone = True

    def ground_truth(self) -> GroundTruth:
        with self._sim_lock:
            return self.sim.ground_truth()

    @property
    def armed(self) -> bool:
        return bool(self._torque.all())

    # -- simulation thread ---------------------------------------------------------------------

    def _simulate(self) -> None:
        period = self.sim.control_period_s
        next_t = time.perf_counter()
        while self._running.is_set():
            # The bus lock is held only to copy registers in and out; the physics runs outside
            # it, so the bus answers within the SDK's timeout while the simulation steps.
            with self._lock:
                torque = np.array([dev.mem[64] == 1 for _, dev in self.servos.values()])
                goal_ticks = [struct.unpack("<i", dev.mem[116:120])[0] for _, dev in self.servos.values()]
                stand, rig_push = push_rig.take_requests(self.rig.mem) if self.rig else (False, None)
            with self._sim_lock:
                if stand:
                    self._stand_up()
                if rig_push is not None:
                    self.sim.push(rig_push)
                self._apply_torque(torque)
                if self._armed_once:
                    goals = np.array([ticks_to_rad(t, s.model, s.direction, s.offset)
                                      for t, s in zip(goal_ticks, self.dx.servos, strict=True)])
                    # A limp servo's target does not matter (its gain is zero): keep it where it is.
                    target = np.where(self._torque, self._gears.target(goals), self._obs.q[self._servo_joint])
                    self._obs = self.sim.step(Command(self._command(target)))
            with self._lock:
                self._write_registers()
                if stand:
                    for _, dev in self.servos.values():
                        dev.mem[116:120] = dev.mem[132:136]  # stood up holding the pose it is in
                if self.rig is not None:
                    push_rig.count_done(self.rig.mem, stand, rig_push is not None)
            self.timing.steps += 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif -delay <= MAX_CATCH_UP_S:
                # Behind the wall clock (the host gave this thread no CPU for a while): step again
                # at once, reading the goals each time, until caught up. Physics does not wait for
                # a busy computer; a simulation that paused instead would freeze the robot
                # mid-push and then let it go, which no real robot does.
                self.timing.behind(-delay)
            else:
                # Too far behind to catch up in a few milliseconds: that time is lost (the robot
                # moves slower than a real one would for a moment), counted so that a run can
                # say whether it kept up.
                self.timing.lose(-delay)
                next_t = time.perf_counter()

    def _stand_up(self) -> None:
        """The robot back at its nominal pose, still, on its feet, held there (as on the stand
        at power-up) until the servos are all armed again (simulation lock held)."""
        self._obs = self.sim.reset()
        self._gears.reset()
        self._board.reset()
        self._accel_window.clear()
        self._armed_once = False
        self._torque[:] = False  # the next step applies the servos' torque state afresh
        self.sim.model.actuator_gainprm[self._act, 0] = self.sim.model.actuator_biasprm[self._act, 1] = 0.0

    def _command(self, target_by_servo: np.ndarray) -> np.ndarray:
        """Servo-ordered targets -> the simulation's joint order."""
        q = np.empty(len(self.config.joints))
        q[self._servo_joint] = target_by_servo
        return np.clip(q, self.sim.rm.q_min, self.sim.rm.q_max)

    def _apply_torque(self, torque: np.ndarray) -> None:
        if torque.all() and not self._armed_once:
            self._armed_once = True  # off the stand
        if not np.array_equal(torque, self._torque):
            m = self.sim.model
            on = torque
            m.actuator_gainprm[self._act, 0] = np.where(on, self._kp, 0.0)
            m.actuator_biasprm[self._act, 1] = np.where(on, self._bias[:, 1], 0.0)
            self._torque = torque

    def _write_registers(self) -> None:
        obs = self._obs
        tick = struct.pack("<H", int(obs.time * 1000.0) % 32768)  # Realtime Tick: the servo's clock [ms]
        readings = self._gears.reading(obs.q[self._servo_joint])
        rates = self._gears.rate(obs.qd[self._servo_joint])
        for k, ((s, dev), j) in enumerate(zip(self.servos.values(), self._servo_joint.tolist(), strict=True)):
            sign = float(self._gears.sign[k])
            dev.mem[132:136] = struct.pack("<i", rad_to_ticks(float(readings[k]), s.model, s.direction, s.offset))
            dev.mem[120:122] = tick
            vel = s.direction * float(rates[k]) / s.model.rad_s_per_tick
            dev.mem[128:132] = struct.pack("<i", int(round(vel)))
            force = float(self.sim.data.actuator_force[self._act[j]]) if self._armed_once else 0.0
            current = sign * force / TORQUE_PER_AMP_NM / CURRENT_UNIT_A
            dev.mem[126:128] = struct.pack("<h", int(max(-32768, min(32767, round(s.direction * current)))))
        if self.imu is not None:
            cfg, dev = self.imu
            accel = obs.accel
            if not self._armed_once:  # held still on the stand: the accelerometer feels gravity only
                accel = quat_to_mat(obs.imu_quat).T @ np.array([0.0, 0.0, 9.81])
            self._accel_window.append(accel)
            accel = np.mean(self._accel_window, axis=0)  # its low-pass filter (one sample a physics step)
            # The board as mounted (its tilt), its latency, its bias, then its noise.
            gyro, accel, quat = self._board.sense(obs.gyro, accel, obs.imu_quat)
            gyro_std, accel_std, tilt_std = self._imu_noise
            rng = self._imu_rng
            gyro = gyro + rng.normal(0.0, gyro_std, 3)
            accel = accel + rng.normal(0.0, accel_std, 3)
            quat = tilted(quat, rng, tilt_std)
            for field, values in ((cfg.gyro, gyro), (cfg.accel, accel), (cfg.quat, quat)):
                fmt = "<i" if field.size == 4 else "<h"
                for k, v in enumerate(values):
                    raw = int(round(float(v) / field.scale))
                    lim = 2 ** (8 * field.size - 1) - 1
                    a = field.address + k * field.size
                    dev.mem[a:a + field.size] = struct.pack(fmt, max(-lim, min(lim, raw)))

    # -- bus thread ----------------------------------------------------------------------------

    def _device(self, dxl_id: int) -> VirtualDevice | None:
        if dxl_id in self.servos:
            return self.servos[dxl_id][1]
        if self.imu is not None and dxl_id == self.imu[1].id:
            return self.imu[1]
        if self.rig is not None and dxl_id == self.rig.id:
            return self.rig
        return None

    def _devices(self) -> list[VirtualDevice]:
        devs = [dev for _, dev in self.servos.values()]
        if self.imu is not None:
            devs.append(self.imu[1])
        if self.rig is not None:
            devs.append(self.rig)
        return sorted(devs, key=lambda d: d.id)

    def _error_byte(self, dev: VirtualDevice) -> int:
        return ERR_ALERT if dev.hardware_error else 0

    def _send(self, packet: bytes) -> None:
        f = self.faults
        if f.gone:
            return
        if f.drop_rate and self._rng.random() < f.drop_rate:
            return
        if f.corrupt_next > 0 or (f.corrupt_rate and self._rng.random() < f.corrupt_rate):
            f.corrupt_next = max(0, f.corrupt_next - 1)
            packet = packet[:-1] + bytes([packet[-1] ^ 0x5A])
        os.write(self.master_fd, packet)

    def _serve(self) -> None:
        while self._running.is_set():
            if self.faults.gone:
                time.sleep(0.05)
                continue
            ready, _, _ = select.select([self.master_fd], [], [], 0.05)
            if not ready:
                continue
            try:
                data = os.read(self.master_fd, 4096)
            except OSError:
                return
            for ins in self._parser.feed(data):
                self.packets += 1
                with self._lock:
                    replies = self._handle(ins)
                if replies and self.plant.response_delay_s > 0:
                    time.sleep(self.plant.response_delay_s)  # the servo's Return Delay Time
                for r in replies:
                    self._send(r)

    def _handle(self, ins: Instruction) -> list[bytes]:
        broadcast = ins.id == BROADCAST_ID
        if not ins.crc_ok:
            dev = self._device(ins.id)
            return [status_packet(ins.id, ERR_CRC)] if dev is not None else []
        p = ins.params
        if ins.instruction == PING:
            devs = self._devices() if broadcast else [d for d in [self._device(ins.id)] if d is not None]
            return [status_packet(d.id, self._error_byte(d), (d.read(0, 2) or bytes(2)) + bytes([FIRMWARE]))
                    for d in devs]
        if ins.instruction == READ and not broadcast:
            dev = self._device(ins.id)
            if dev is None:
                return []
            if len(p) != 4:
                return [status_packet(dev.id, ERR_DATA_LENGTH)]
            addr, length = struct.unpack("<HH", p)
            data = dev.read(addr, length)
            return [status_packet(dev.id, ERR_DATA_LENGTH if data is None else self._error_byte(dev), data or b"")]
        if ins.instruction == WRITE:
            targets = self._devices() if broadcast else [d for d in [self._device(ins.id)] if d is not None]
            out = []
            for dev in targets:
                ok = len(p) > 2 and dev.write(struct.unpack("<H", p[:2])[0], p[2:])
                if not broadcast:
                    out.append(status_packet(dev.id, self._error_byte(dev) if ok else ERR_DATA_LENGTH))
            return out
        if ins.instruction == SYNC_WRITE and broadcast and len(p) >= 4:
            addr, length = struct.unpack("<HH", p[:4])
            body = p[4:]
            for k in range(0, len(body) - length, length + 1):
                dev = self._device(body[k])
                if dev is not None:
                    dev.write(addr, body[k + 1:k + 1 + length])
            return []
        if ins.instruction in (SYNC_READ, FAST_SYNC_READ) and broadcast and len(p) >= 4:
            addr, length = struct.unpack("<HH", p[:4])
            ids = list(p[4:])
            if ins.instruction == SYNC_READ:
                out = []
                for i in ids:
                    dev = self._device(i)
                    if dev is not None:
                        out.append(status_packet(i, self._error_byte(dev), dev.read(addr, length) or b""))
                return out
            return [self._fast_sync_read(ids, addr, length)]
        if broadcast:
            return []
        dev = self._device(ins.id)
        return [status_packet(ins.id, ERR_INSTRUCTION)] if dev is not None else []

    def _fast_sync_read(self, ids: list[int], addr: int, length: int) -> bytes:
        """One status packet from id 0xFE: per device ERR ID DATA CRC, each CRC over all so far.

        Not byte-stuffed: dynamixel-sdk does not unstuff fast sync read replies.
        """
        present = [i for i in ids if self._device(i) is not None]
        total = 1 + len(present) * (length + 4)
        packet = bytearray(b"\xff\xff\xfd\x00" + bytes([BROADCAST_ID, total & 0xFF, total >> 8, 0x55]))
        for i in present:
            dev = self._device(i)
            assert dev is not None
            packet += bytes([self._error_byte(dev), i]) + (dev.read(addr, length) or bytes(length))
            crc = crc16(packet)
            packet += bytes([crc & 0xFF, crc >> 8])
        return bytes(packet)
