"""The send half of the codec and the payload decoders, both from pymavlink's generated dialect.

pymavlink is used as a codec only: the ``ardupilotmega`` v2.0 dialect (a superset of
``common``) supplies the message classes, their ``crc_extra`` and wire ``struct`` layouts, and
``pack``. Nothing here touches ``mavutil`` (global state, dialect from an environment variable).

Inbound payloads are decoded straight with the message class's ``unpacker`` (MAVLink 2 strips
trailing zero bytes, so short payloads are zero-padded first, as pymavlink does), giving the
fields in *wire order* (largest type first). :class:`Inbound` maps field names to positions in
that tuple once, so handlers index by name without building pymavlink message objects.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavlink.framing import mcrf4xx

__all__ = [
    "Encoder",
    "Inbound",
    "WirePacker",
    "command_name",
    "crc_extras",
    "mavlink",
    "result_name",
]

VELOCITY_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # 0x0DC7 = 3527: vx, vy, vz only


def crc_extras() -> dict[int, int]:
    """Message id -> crc_extra for every message of the dialect."""
    return {msgid: cls.crc_extra for msgid, cls in mavlink.mavlink_map.items()}


def command_name(command: int) -> str:
    """MAV_CMD name of a command id (``MAV_CMD_<id>`` if the dialect does not know it)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int) -> str:
    """MAV_RESULT name of an acknowledgement result."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


@dataclass(frozen=True)
class Inbound:
    """How to decode one message type's payload.

    Attributes:
        msgid: message id.
        unpacker: pymavlink's wire-order ``struct.Struct`` of the full (extended) payload.
        slots: field name -> index in the unpacked tuple (an array field -> its first index).
    """

    msgid: int
    unpacker: struct.Struct
    slots: dict[str, int]

    @classmethod
    def of(cls, msgid: int) -> Inbound:
        msgtype = mavlink.mavlink_map[msgid]
        slots: dict[str, int] = {}
        at = 0
        for name, length in zip(msgtype.ordered_fieldnames, msgtype.lengths, strict=True):
            slots[name] = at
            at += length
        return cls(msgid, msgtype.unpacker, slots)

    @classmethod
    def table(cls, msgids: Iterable[int]) -> dict[int, Inbound]:
        return {m: cls.of(m) for m in msgids}

    def decode(self, payload: bytes) -> tuple:
        """Payload bytes -> field values in wire order. Raises struct.error only if the
        dialect's layout is broken (payloads are padded or cut to the full size)."""
        size = self.unpacker.size
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))
        return self.unpacker.unpack_from(payload)


class WirePacker:
    """Packs one message type as MAVLink 2 frames with ``struct`` and the C CRC, byte for byte
    as pymavlink's ``MAVLink_message.pack`` does (unsigned: the link's guard signs), without
    building a message object: the fields are given in *wire order* (the class's
    ``ordered_fieldnames``: largest type first).

    Args:
        msgtype: the pymavlink message class (its id, ``crc_extra`` and wire ``struct``).
    """

    def __init__(self, msgtype: type[mavlink.MAVLink_message]) -> None:
        msgid = msgtype.id
        self._pack = msgtype.unpacker.pack
        self._extra = bytes((msgtype.crc_extra & 0xFF,))
        self._id = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))

    def frame(self, seq: int, system_id: int, component_id: int, *fields: object) -> bytes:
        """The frame of ``fields`` (wire order) from (``system_id``, ``component_id``)."""
        payload = self._pack(*fields)
        # MAVLink 2 drops trailing zero bytes of the payload, keeping at least one.
        short = payload.rstrip(b"\x00") or payload[:1]
        head = bytes((len(short), 0, 0, seq, system_id, component_id)) + self._id + short
        crc = mcrf4xx(head + self._extra, 0xFFFF)
        return b"\xfd" + head + bytes((crc & 0xFF, crc >> 8))


class Encoder:
    """Packs outgoing messages as one MAVLink 2 source (the GCS), with its own sequence number.

    The messages the link sends all the time (HEARTBEAT, COMMAND_LONG, the velocity set point)
    are packed by :class:`WirePacker` (byte-identical to pymavlink's frames, checked in the
    tests); any other goes through pymavlink's ``pack``.

    Args:
        system_id: our MAVLink system id (255 is the GCS convention).
        component_id: our component id (MAV_COMP_ID_MISSIONPLANNER, 190, by default).
    """

    def __init__(self, system_id: int = 255, component_id: int = 190) -> None:
        # file=None: the MAVLink object is only a packer here; we never call its send().
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.system_id = system_id
        self.component_id = component_id
        self._heartbeat = WirePacker(mavlink.MAVLink_heartbeat_message)
        self._command_long = WirePacker(mavlink.MAVLink_command_long_message)
        self._setpoint = WirePacker(mavlink.MAVLink_set_position_target_local_ned_message)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        return buf

    def _next_seq(self) -> int:
        mav = self._mav
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        return seq

    def heartbeat(self) -> bytes:
        """A GCS HEARTBEAT (type GCS, autopilot INVALID, state ACTIVE)."""
        # Wire order: custom_mode, type, autopilot, base_mode, system_status, mavlink_version.
        return self._heartbeat.frame(
            self._next_seq(),
            self.system_id,
            self.component_id,
            0,
            mavlink.MAV_TYPE_GCS,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )

    def command_long(
        self,
        target_system: int,
        target_component: int,
        command: int,
        confirmation: int,
        params: tuple[float, float, float, float, float, float, float],
    ) -> bytes:
        # Wire order: param1..7, command, target_system, target_component, confirmation.
        return self._command_long.frame(
            self._next_seq(),
            self.system_id,
            self.component_id,
            *params,
            command,
            target_system,
            target_component,
            confirmation & 0xFF,
        )

    def velocity_setpoint(
        self,
        time_boot_ms: int,
        target_system: int,
        target_component: int,
        vn: float,
        ve: float,
        vd: float,
    ) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only, MAV_FRAME_LOCAL_NED, m/s NED."""
        # Wire order: time_boot_ms, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate,
        # type_mask, target_system, target_component, coordinate_frame.
        return self._setpoint.frame(
            self._next_seq(),
            self.system_id,
            self.component_id,
            time_boot_ms & 0xFFFFFFFF,
            0.0,
            0.0,
            0.0,
            vn,
            ve,
            vd,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            VELOCITY_ONLY_MASK,
            target_system,
            target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
        )
