"""pymavlink used strictly as a codec: one encoder per simulated vehicle, one parser per socket.

Only ``MAVLink.parse_buffer`` and ``MAVLink_message.pack`` are used (no ``mavutil``, no global
dialect). UDP datagrams are parsed one at a time: a datagram that leaves a partial frame behind
(garbage that looked like a frame start) resets the parser, so it cannot swallow the next one.
A TCP byte stream (:class:`StreamParser`) keeps a partial frame for the next read instead, and
counts the garbage bytes it skips.

With ``fast`` (the default) both sides skip pymavlink's per-byte Python checksum and its header
objects (:mod:`.fastframe`): unsigned frames are packed, and datagrams of nothing but unsigned
well-formed frames decoded, by an exact re-implementation; signed frames, garbage and anything
unusual still go through pymavlink. ``fast=False`` is the old path (benchmarks compare the two).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .fastframe import decode_unsigned, frame_v2, payload_of
from .fasttelemetry import PackedMessage
from .signing import VehicleSigning

__all__ = ["DatagramParser", "ParseCounters", "StreamParser", "VehicleEncoder"]

GCS_PLACEHOLDER_SYSTEM = 255


class VehicleEncoder:
    """Packs messages as MAVLink 2 frames sent by one vehicle (system_id, component_id), with
    that vehicle's own sequence number; signed by pymavlink when ``signing`` has a key."""

    def __init__(
        self,
        system_id: int,
        component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        signing: VehicleSigning | None = None,
        *,
        fast: bool = True,
    ) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.system_id = system_id
        self.component_id = component_id
        self.signing = signing
        self.fast = fast

    def _unsigned(self) -> bool:
        return self.fast and (self.signing is None or self.signing.state is None)

    def encode(self, msg: mavlink.MAVLink_message | PackedMessage) -> bytes:
        if isinstance(msg, PackedMessage):
            if self.fast and (self.signing is None or self.signing.state is None):
                # encode_payload's unsigned branch, inline: most frames a sender makes
                payload = msg.payload()  # first: a value that does not fit takes no seq
                mav = self._mav
                seq = mav.seq
                mav.seq = (seq + 1) % 256
                return frame_v2(msg.msg_id, msg.crc_extra, payload, seq, self.system_id,
                                self.component_id)
            return self.encode_payload(msg.msg_id, msg.crc_extra, msg.payload())
        if self._unsigned():
            return self.encode_payload(msg.get_msgId(), msg.crc_extra, payload_of(msg))
        if self.signing is not None:
            self.signing.configure(self._mav)
        buf = msg.pack(self._mav)
        # pack() takes the sequence number but only send() advances it; we never send().
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def encode_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """The frame of an already packed payload (full length, wire field order): framed
        here when unsigned, else decoded and handed to pymavlink's signer."""
        if not self._unsigned():
            return self.encode(_message_of(msg_id, crc_extra, payload))
        seq = self._mav.seq
        self._mav.seq = (seq + 1) % 256
        return frame_v2(msg_id, crc_extra, payload, seq, self.system_id, self.component_id)


def _message_of(msg_id: int, crc_extra: int, payload: bytes) -> mavlink.MAVLink_message:
    """The pymavlink message whose payload is ``payload`` (for the signed path)."""
    frame = frame_v2(msg_id, crc_extra, payload, 0, 0, 0)
    msgs = decode_unsigned(frame)
    if not msgs:
        raise ValueError(f"cannot decode a payload of message {msg_id}")
    return msgs[0]


@dataclass
class ParseCounters:
    """What a parser saw: good messages, bad frames (CRC, unknown id), parser resets, and (on a
    stream) the bytes dropped as garbage."""

    messages: int = 0
    bad_frames: int = 0
    resets: int = 0
    garbage_bytes: int = 0


class DatagramParser:
    """Parses one UDP datagram at a time into messages; never raises on bad input."""

    def __init__(self, *, fast: bool = True) -> None:
        self.counters = ParseCounters()
        self.fast = fast
        self._mav = self._fresh()

    @staticmethod
    def _fresh() -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, srcSystem=GCS_PLACEHOLDER_SYSTEM, srcComponent=0)
        mav.robust_parsing = True
        return mav

    def feed(self, datagram: bytes) -> list[mavlink.MAVLink_message]:
        """All well-formed, known messages in ``datagram`` (bad frames counted and dropped)."""
        if self.fast and self._mav.buf_len() == 0:
            quick = decode_unsigned(datagram)
            if quick is not None:
                self.counters.messages += len(quick)
                return quick
        try:
            parsed = self._mav.parse_buffer(datagram) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.counters.resets += 1
            self._mav = self._fresh()
            return []
        if self._mav.buf_len() > 0:
            self.counters.resets += 1
            self._mav = self._fresh()
        good = []
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data) or msg.get_type().startswith("UNKNOWN"):
                self.counters.bad_frames += 1
            else:
                good.append(msg)
        self.counters.messages += len(good)
        return good


class StreamParser:
    """Parses a byte stream (a TCP serial port) into messages; never raises on bad input.

    A frame split across reads is kept until the rest arrives; bytes that are not part of a good
    frame (noise, a CRC failure, an unknown message) are counted in ``garbage_bytes`` and dropped.
    """

    def __init__(self) -> None:
        self.counters = ParseCounters()
        self._mav = DatagramParser._fresh()

    def reset(self) -> None:
        """Forget any partial frame (a new connection starts a new stream)."""
        self._mav = DatagramParser._fresh()

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """All well-formed, known messages completed by ``data``."""
        try:
            parsed = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.counters.resets += 1
            self.counters.garbage_bytes += len(data)
            self.reset()
            return []
        good = []
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data) or msg.get_type().startswith("UNKNOWN"):
                self.counters.bad_frames += 1
                self.counters.garbage_bytes += len(msg.get_msgbuf() or b"")
            else:
                good.append(msg)
        self.counters.messages += len(good)
        return good
