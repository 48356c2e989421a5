"""CRTP packet framing as cflib's UDP driver puts it on the wire (cflib 0.1.34 and later).

One UDP datagram carries exactly one CRTP packet::

    byte 0      header: port (bits 7..4), two legacy bits 3..2 (cflib sets both), channel (1..0)
    bytes 1..   payload, 0 to 30 bytes

There is no checksum and no connect handshake. (The older UDP driver of cflib, fixed to
localhost:7777, sent ``FF 01 01 01`` on connect and appended a checksum byte to every packet;
that framing is not supported.)

A header whose port is 15 and channel 3 (``0xF3`` / ``0xFF``) is a *null packet*: the firmware
ignores it, and cflib's ``scan_interface`` sends one as a probe and waits for any answer.

Everything here is pure: bytes in, tuples out.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "MAX_PAYLOAD",
    "CrtpPacket",
    "FrameError",
    "Port",
    "build",
    "is_null",
    "parse",
]

MAX_PAYLOAD = 30  # bytes, CRTP_MAX_DATA_SIZE in the firmware


class Port(enum.IntEnum):
    CONSOLE = 0
    PARAM = 2
    COMMANDER = 3
    MEM = 4
    LOGGING = 5
    LOCALIZATION = 6
    COMMANDER_GENERIC = 7
    SETPOINT_HL = 8
    SUPERVISOR = 9
    PLATFORM = 13
    LINKCTRL = 15


class FrameError(ValueError):
    """A datagram that is not a CRTP packet (empty, or longer than 31 bytes)."""


@dataclass(frozen=True)
class CrtpPacket:
    port: int
    channel: int
    payload: bytes


def parse(datagram: bytes) -> CrtpPacket:
    """Split one datagram into port, channel, payload; :class:`FrameError` if it is none."""
    if not datagram:
        raise FrameError("empty datagram")
    if len(datagram) > MAX_PAYLOAD + 1:
        raise FrameError(f"{len(datagram)} bytes, a CRTP packet has at most {MAX_PAYLOAD + 1}")
    header = datagram[0]
    return CrtpPacket((header >> 4) & 0x0F, header & 0x03, bytes(datagram[1:]))


def is_null(packet: CrtpPacket) -> bool:
    return packet.port == Port.LINKCTRL and packet.channel == 3


def build(port: int, channel: int, payload: bytes = b"") -> bytes:
    """One datagram; the two legacy header bits are set as the firmware and cflib set them."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"CRTP payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    return bytes(((port & 0x0F) << 4 | 0x0C | (channel & 0x03),)) + payload
