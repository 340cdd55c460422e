"""Dynamixel Protocol 2.0 framing for the *device* side (the virtual robot).

The robot side never uses this: it talks through dynamixel-sdk's own packet
handling. Here: CRC-16 (polynomial 0x8005, as the protocol specifies), byte
stuffing, and a streaming parser of instruction packets.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE

PING, READ, WRITE, REBOOT, SYNC_READ, SYNC_WRITE, FAST_SYNC_READ = 0x01, 0x02, 0x03, 0x08, 0x82, 0x83, 0x8A
STATUS = 0x55

# Status packet error byte (Protocol 2.0).
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = range(1, 8)
ERR_ALERT = 0x80
"""Bit 7: the device has a hardware error (read its Hardware Error Status)."""


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of the protocol (poly 0x8005, initial value 0, MSB first)."""
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in the instruction/parameter bytes."""
    out = bytearray()
    run = 0
    for b in payload:
        out.append(b)
        if run == 2 and b == 0xFD:
            out.append(0xFD)
            run = 0
        elif b == 0xFF:
            run = min(run + 1, 2)
        else:
            run = 0
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(payload):
        out.append(payload[i])
        if i >= 2 and payload[i - 2:i + 1] == b"\xff\xff\xfd" and i + 1 < len(payload) and payload[i + 1] == 0xFD:
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def status_packet(dxl_id: int, error: int, params: bytes = b"", *, stuffing: bool = True) -> bytes:
    body = bytes([STATUS, error]) + params
    if stuffing:
        body = stuff(body)
    length = len(body) + 2
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


@dataclass(frozen=True)
class Instruction:
    id: int
    instruction: int
    params: bytes
    crc_ok: bool


class Parser:
    """Feed bytes, get whole instruction packets (resynchronising on garbage)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Instruction]:
        self._buf += data
        out: list[Instruction] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                del self._buf[: max(0, len(self._buf) - 3)]
                return out
            if start:
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            length = self._buf[5] | (self._buf[6] << 8)
            total = 7 + length
            if length < 3 or length > 1024:
                del self._buf[:4]
                continue
            if len(self._buf) < total:
                return out
            packet = bytes(self._buf[:total])
            del self._buf[:total]
            crc = packet[-2] | (packet[-1] << 8)
            body = unstuff(packet[7:-2])
            out.append(Instruction(id=packet[4], instruction=body[0] if body else 0, params=body[1:],
                                   crc_ok=crc16(packet[:-2]) == crc))
