"""MAVLink 2 framing and unframing at C speed for the simulator's hot paths, byte-for-byte
pymavlink's.

pymavlink computes the frame checksum (CRC-16/MCRF4XX) one byte at a time in Python unless the
optional ``fastcrc`` package is installed, and builds a header object per frame; at thousands
of frames a second that is most of a simulator's CPU. Here the checksum comes from the
standard library: MCRF4XX is the reflected form of the CCITT polynomial that
:func:`binascii.crc_hqx` computes MSB-first, so reversing the bits of every input byte
(``bytes.translate``) and of the 16-bit result gives it (same init 0xFFFF, no final xor).

- :func:`payload_of`: a message's payload exactly as pymavlink packs it (its own generated
  ``pack``, with the framing step captured), before MAVLink 2's zero truncation.
- :func:`frame_v2`: an unsigned MAVLink 2 frame from a payload, truncating trailing zero bytes
  as pymavlink does (one byte always stays).
- :func:`decode_unsigned`: every frame of a datagram made only of complete, unsigned MAVLink 2
  frames of known messages with good checksums, decoded as pymavlink's ``decode`` would; None
  for anything else (the caller then hands the datagram to pymavlink, which has the rules for
  garbage, signatures and MAVLink 1).
"""

from __future__ import annotations

import binascii
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["decode_unsigned", "frame_v2", "payload_of", "x25crc"]

_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_HEADER = struct.Struct("<BBBBBBBHB")
_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_MAP: dict[int, Any] = mavlink.mavlink_map


def x25crc(data: bytes | bytearray) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum; init 0xFFFF)."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def _capture(mav: object, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    del mav, crc_extra, force_mavlink1
    return payload


def payload_of(msg: mavlink.MAVLink_message) -> bytes:
    """``msg``'s full payload (wire field order, no truncation), packed by pymavlink itself."""
    d = msg.__dict__
    d["_pack"] = _capture  # shadows MAVLink_message._pack for this one call
    try:
        return msg.pack(None)  # type: ignore[arg-type]
    finally:
        del d["_pack"]


def frame_v2(
    msg_id: int, crc_extra: int, payload: bytes, seq: int, system_id: int, component_id: int
) -> bytes:
    """An unsigned MAVLink 2 frame, trailing zero bytes of ``payload`` truncated (never the
    first byte), as pymavlink's ``MAVLink_message._pack`` makes it."""
    body = payload.rstrip(b"\x00") or payload[:1]
    frame = _HEADER.pack(_MAGIC_V2, len(body), 0, 0, seq, system_id, component_id,
                         msg_id & 0xFFFF, msg_id >> 16) + body
    # The checksum runs over header (without the magic byte), payload and CRC_EXTRA: bit
    # reversed and checked in one call.
    c = binascii.crc_hqx((frame + _EXTRA_BYTE[crc_extra])[1:].translate(_REV8), 0xFFFF)
    # MCRF4XX is crc_hqx's result bit reversed: its low byte (sent first) is the reversed
    # high byte, and the other way round.
    return frame + bytes((_REV8[c >> 8], _REV8[c & 0xFF]))


_EXTRA_BYTE = [bytes((b,)) for b in range(256)]


def decode_unsigned(data: bytes) -> list[mavlink.MAVLink_message] | None:
    """The messages of ``data`` if it is nothing but complete, unsigned MAVLink 2 frames of
    known messages with good checksums (decoded as pymavlink's ``MAVLink.decode`` does), else
    None.

    Per datagram, the bit reversal the checksum needs is done once for all its frames; per frame
    only the checksum over its span of that and the decode remain."""
    if not data:
        return None
    spans = []
    i, n = 0, len(data)
    crc_hqx = binascii.crc_hqx
    rev8 = _REV8
    rev: memoryview | None = None
    while i < n:
        if n - i < _HEADER_LEN + 2 or data[i] != _MAGIC_V2 or data[i + 2] != 0:
            return None
        end = i + _HEADER_LEN + data[i + 1] + 2
        if end > n:
            return None
        cls = _MAP.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if cls is None:
            return None
        if rev is None:
            rev = memoryview(data.translate(rev8))
        c = crc_hqx(_REV_BYTE[cls.crc_extra], crc_hqx(rev[i + 1 : end - 2], 0xFFFF))
        crc = data[end - 2] | (data[end - 1] << 8)
        if ((rev8[c & 0xFF] << 8) | rev8[c >> 8]) != crc:
            return None
        spans.append((i, end, cls, crc))
        i = end
    out = []
    for start, end, cls, crc in spans:
        msg = _decode(data, start, end, cls, crc)
        if msg is None:
            return None
        out.append(msg)
    return out


_REV_BYTE = [bytes((_REV8[b],)) for b in range(256)]


class _Plan:
    """How to turn one message class's unpacked payload into its constructor's arguments (what
    pymavlink's ``decode`` works out per frame, worked out once per class)."""

    __slots__ = ("arrays", "lengths", "orders", "size", "strings", "unpacker")

    def __init__(self, cls: Any) -> None:
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        self.lengths = cls.lengths
        self.orders = cls.orders
        # Arrays (other than strings) make the general loop of pymavlink's decode necessary.
        self.arrays = sum(cls.lengths) != len(cls.lengths)
        zero = self.unpacker.unpack(bytes(self.size))
        fields = self._fields(zero)
        self.strings = [k for k, f in enumerate(fields) if isinstance(f, bytes)]

    def _fields(self, t: tuple[Any, ...]) -> list[Any]:
        if not self.arrays:
            return [t[k] for k in self.orders]
        lengths = self.lengths
        fields = []
        for order in self.orders:
            length = lengths[order]
            tip = sum(lengths[:order])
            field = t[tip]
            if length == 1 or isinstance(field, bytes):
                fields.append(field)
            else:
                fields.append(list(t[tip : tip + length]))
        return fields

    def arguments(self, t: tuple[Any, ...]) -> list[Any]:
        fields = self._fields(t)
        for k in self.strings:
            fields[k] = fields[k].rstrip(b"\x00")
        return fields


_PLANS: dict[Any, _Plan] = {}


def _decode(
    data: bytes, start: int, end: int, cls: Any, crc: int
) -> mavlink.MAVLink_message | None:
    """pymavlink's ``MAVLink.decode`` for the checked, unsigned MAVLink 2 frame
    ``data[start:end]``."""
    plan = _PLANS.get(cls)
    if plan is None:
        plan = _PLANS[cls] = _Plan(cls)
    _, mlen, incompat, compat, seq, src_system, src_component, lo, hi = _HEADER.unpack_from(
        data, start)
    size = plan.size
    body = start + _HEADER_LEN
    try:
        if end - 2 - body >= size:
            t = plan.unpacker.unpack_from(data, body)
        else:  # zero truncated: pad as pymavlink does
            t = plan.unpacker.unpack(data[body : end - 2] + bytes(size - (end - 2 - body)))
    except struct.error:
        return None
    try:
        m = cls(*plan.arguments(t))
    except Exception:  # pymavlink would make this a MAVLink_bad_data: let it
        return None
    msgbuf = bytearray(data[start:end])
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-2]
    m._crc = crc
    m._header = mavlink.MAVLink_header(lo | (hi << 16), incompat, compat, mlen, seq, src_system,
                                       src_component)
    return m
