"""A push rig on the Dynamixel bus: a device that pushes the robot and stands it back up.

Labs that measure push recovery push with a rig (a pendulum released by a servo, a linear
actuator, a tether), not by hand, so that every push of a grid is the same push. The virtual
robot (:mod:`backends.dynamixel.virtual`) has one on its bus at :data:`RIG_ID` (250); ``pushlab
transfer`` looks for it and, when there is none (a robot pushed by hand), asks the user to push.

Its control table (Protocol 2.0, little-endian), away from the servos' addresses so that the
backend's broadcast torque-off (address 64) never reaches it:

====  ====  =========================================================================
addr  size  meaning
====  ====  =========================================================================
200   1     write 1: stand the robot up at its nominal pose and hold it there until the
            servos are armed again (a person lifting a fallen robot onto its feet)
202   2     impulse [mN*s]
204   2     direction [0.1 deg], signed (0 pushes the robot forward, 90 to its left)
206   2     duration [ms]
208   1     write 1: push with the three values above
212   4     pushes done
216   4     stand-ups done
====  ====  =========================================================================
"""

from __future__ import annotations

import logging
import struct
import time
from typing import Any

from backends.base import BackendError, PushRequest
from controller.errors import RequestError

log = logging.getLogger("pushlab.push_rig")

RIG_ID = 250
RIG_MODEL_NUMBER = 0x5052  # "PR"
STAND, IMPULSE, DIRECTION, DURATION, FIRE, PUSHES, STANDS = 200, 202, 204, 206, 208, 212, 216


def encode_push(request: PushRequest) -> bytes:
    """The 7 bytes from :data:`IMPULSE` to :data:`FIRE` that push once."""
    impulse = request.impulse_ns
    if not 0.0 <= impulse <= 65.0 or not 0.0 < request.duration <= 65.0:
        raise BackendError(f"push rig: {impulse:.3f} N*s over {request.duration:.3f} s is outside what it takes")
    direction = (request.direction_deg + 180.0) % 360.0 - 180.0
    return struct.pack("<HhH", round(1000 * impulse), round(10 * direction), round(1000 * request.duration)) + b"\x01"


def decode_push(data: bytes) -> PushRequest:
    impulse, direction, duration = struct.unpack("<HhH", data[:6])
    return PushRequest(impulse=impulse / 1000.0, direction_deg=direction / 10.0, duration=duration / 1000.0)


def take_requests(mem: bytearray) -> tuple[bool, PushRequest | None]:
    """The rig's side (the virtual robot, its bus lock held): whether the host asked for a
    stand-up, and the push it fired, since the last look; both cleared."""
    stand, push = mem[STAND] == 1, None
    mem[STAND] = 0
    if mem[FIRE] == 1:
        mem[FIRE] = 0
        try:
            push = decode_push(bytes(mem[IMPULSE:FIRE]))
        except RequestError as exc:
            log.warning("push rig: %s", exc)
    return stand, push


def count_done(mem: bytearray, stood: bool, pushed: bool) -> None:
    """The rig's side: count a stand-up and a push done (the host waits on the counts)."""
    for address, done in ((STANDS, stood), (PUSHES, pushed)):
        if done:
            count = struct.unpack("<I", mem[address:address + 4])[0]
            mem[address:address + 4] = struct.pack("<I", (count + 1) & 0xFFFFFFFF)


class PushRig:
    """The rig as the host drives it, through a Dynamixel backend's port (between ticks)."""

    def __init__(self, ph: Any, port: Any, dxl_id: int = RIG_ID) -> None:
        self.ph, self.port, self.id = ph, port, dxl_id

    @classmethod
    def find(cls, backend: Any, dxl_id: int = RIG_ID) -> PushRig | None:
        """The rig on ``backend``'s bus, or None (a robot pushed by hand)."""
        for _ in range(3):
            number, result, _ = backend.ph.ping(backend.port, dxl_id)
            if result == 0:
                return cls(backend.ph, backend.port, dxl_id) if number == RIG_MODEL_NUMBER else None
        return None

    def _write(self, address: int, data: bytes) -> None:
        for _ in range(3):
            result, _ = self.ph.writeTxRx(self.port, self.id, address, len(data), list(data))
            if result == 0:
                return
        raise BackendError(f"push rig (id {self.id}): write @{address} failed: {self.ph.getTxRxResult(result)}")

    def _count(self, address: int) -> int:
        for _ in range(3):
            value, result, _ = self.ph.read4ByteTxRx(self.port, self.id, address)
            if result == 0:
                return int(value)
        raise BackendError(f"push rig (id {self.id}): read @{address} failed")

    def push(self, request: PushRequest) -> None:
        self._write(IMPULSE, encode_push(request))

    def pushes_done(self) -> int:
        """How many pushes the rig has given (its count, read from it)."""
        return self._count(PUSHES)

    def stand_up(self, timeout_s: float = 2.0) -> None:
        """Stand the robot up (with its servos disarmed: the rig holds it until they are armed)."""
        before = self._count(STANDS)
        self._write(STAND, b"\x01")
        deadline = time.monotonic() + timeout_s
        while self._count(STANDS) == before:
            if time.monotonic() > deadline:
                raise BackendError(f"push rig (id {self.id}): the robot was not stood up in {timeout_s} s")
            time.sleep(0.01)
