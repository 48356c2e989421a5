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
    head = _HEADER.pack(_MAGIC_V2, len(body), 0, 0, seq, system_id, component_id,
                        msg_id & 0xFFFF, msg_id >> 16)
    # The checksum runs over header (without the magic byte), payload and CRC_EXTRA, fed to
    # crc_hqx piece by piece (it continues from the value it is given).
    c = binascii.crc_hqx(head[1:].translate(_REV8), 0xFFFF)
    c = binascii.crc_hqx(body.translate(_REV8), c)
    c = binascii.crc_hqx(_REV8[crc_extra : crc_extra + 1], c)
    crc = (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]
    return head + body + bytes((crc & 0xFF, crc >> 8))


def decode_unsigned(data: bytes) -> list[mavlink.MAVLink_message] | None:
    """The messages of ``data`` if it is nothing but complete, unsigned MAVLink 2 frames of
    known messages with good checksums (decoded as pymavlink's ``MAVLink.decode`` does), else
    None."""
    if not data:
        return None
    spans = []
    i, n = 0, len(data)
    while i < n:
        if n - i < _HEADER_LEN + 2 or data[i] != _MAGIC_V2 or data[i + 2] != 0:
            return None
        end = i + _HEADER_LEN + data[i + 1] + 2
        if end > n:
            return None
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        cls = _MAP.get(msg_id)
        if cls is None:
            return None
        crc = data[end - 2] | (data[end - 1] << 8)
        if x25crc(data[i + 1 : end - 2] + bytes((cls.crc_extra,))) != crc:
            return None
        spans.append((i, end, cls, crc))
        i = end
    out = []
    for start, end, cls, crc in spans:
        msg = _decode(bytearray(data[start:end]), cls, crc)
        if msg is None:
            return None
        out.append(msg)
    return out


def _decode(msgbuf: bytearray, cls: Any, crc: int) -> mavlink.MAVLink_message | None:
    """pymavlink's ``MAVLink.decode`` for one checked, unsigned MAVLink 2 frame."""
    _, mlen, incompat, compat, seq, src_system, src_component, lo, hi = _HEADER.unpack_from(msgbuf)
    unpacker = cls.unpacker
    size = unpacker.size
    mbuf = msgbuf[_HEADER_LEN:-2]
    if len(mbuf) < size:
        mbuf.extend(bytes(size - len(mbuf)))
    try:
        t = unpacker.unpack(mbuf[:size])
    except struct.error:
        return None
    orders, lengths = cls.orders, cls.lengths
    if sum(lengths) == len(lengths):
        fields: list[Any] = [t[k] for k in orders]
    else:
        fields = []
        for order in orders:
            length = lengths[order]
            tip = sum(lengths[:order])
            field = t[tip]
            if length == 1 or isinstance(field, bytes):
                fields.append(field)
            else:
                fields.append(list(t[tip : tip + length]))
    for k, elem in enumerate(fields):
        if isinstance(elem, bytes):
            fields[k] = elem.rstrip(b"\x00")
    try:
        m = cls(*fields)
    except Exception:  # pymavlink would make this a MAVLink_bad_data: let it
        return None
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-2]
    m._crc = crc
    m._header = mavlink.MAVLink_header(lo | (hi << 16), incompat, compat, mlen, seq, src_system,
                                       src_component)
    return m
