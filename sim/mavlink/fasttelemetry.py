"""The three 10-50 Hz telemetry streams (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT)
without pymavlink message objects: field values for every due vehicle at once from the tick's
:class:`~sim.mavlink.telemetry.Snapshot`, packed straight into the payload.

The values are those :func:`sim.mavlink.telemetry.build` puts in the message (the same clamps and
roundings, vectorized: ``np.rint`` rounds half to even as ``round`` does; degrees are ``x *
(180 / pi)`` as ``math.degrees`` computes them) and the payload is packed by the message class's
own ``struct`` in wire order, so the frame is byte-for-byte what pymavlink makes of ``build``'s
message (tests/sim/test_sim_fastpath_core.py). A row whose values do not fit keeps them
unpacked and fails when its frame is made (:meth:`PackedMessage.payload`), where pymavlink's
would.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .fastframe import payload_of
from .telemetry import (
    ATTITUDE,
    GLOBAL_POSITION_INT,
    GPS_GLOBAL_ORIGIN,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    Reporter,
    Snapshot,
    gps_global_origin,
    home_position,
)

__all__ = ["FAST_STREAMS", "GEO_STREAMS", "GeoCache", "PackedMessage", "TickTelemetry"]

FAST_STREAMS = frozenset({LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT})
GEO_STREAMS = frozenset({HOME_POSITION, GPS_GLOBAL_ORIGIN})
_RAD_TO_DEG = 180.0 / math.pi
_I32 = (-(2**31), 2**31 - 1)
_I16 = (-32768, 32767)


class PackedMessage:
    """A message as its class and either its wire-ordered (flattened) values or its payload;
    quacks enough like a pymavlink message for the sender (``get_type``, ``get_msgId``,
    ``crc_extra``)."""

    __slots__ = ("_cls", "_payload", "crc_extra", "msg_id", "values")

    def __init__(self, cls: Any, values: tuple[Any, ...] = (), payload: bytes | None = None):
        self._cls = cls
        self.values = values
        self._payload = payload
        self.msg_id: int = cls.id
        self.crc_extra: int = cls.crc_extra

    def get_msgId(self) -> int:
        return self.msg_id

    def get_type(self) -> str:
        return str(self._cls.msgname)

    def payload(self) -> bytes:
        """The full payload (no truncation), as the class's generated ``pack`` makes it."""
        if self._payload is not None:
            return self._payload
        return bytes(self._cls.unpacker.pack(*self.values))


def _struct_rows(cls: Any, head: int, table: np.ndarray) -> list[PackedMessage]:
    """One message per row: ``head`` then the row of ``table`` (wire order), each payload packed
    by the class's own ``struct`` (for the few dozen rows of a tick cheaper than a numpy
    record array). A row ``struct`` refuses (a finite float too large
    for float32) keeps its values, so packing fails again where the sender packs it and drops
    it, as pymavlink's pack would."""
    pack = cls.unpacker.pack
    out = []
    for row in table.tolist():
        try:
            out.append(PackedMessage(cls, payload=pack(head, *row)))
        except (OverflowError, struct.error):
            out.append(PackedMessage(cls, (head, *row)))
    return out


def _clamp(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """``telemetry._clamp_int`` element for element (int64)."""
    finite = np.isfinite(x)
    safe = np.where(finite, x, 0.0)
    return np.where(finite, np.clip(np.rint(safe), lo, hi), lo).astype(np.int64)


def _cdeg(heading: np.ndarray) -> np.ndarray:
    """``telemetry._cdeg`` element for element (int64)."""
    finite = np.isfinite(heading)
    with np.errstate(over="ignore", invalid="ignore"):
        cdeg = np.mod(np.rint(np.where(finite, heading, 0.0) * _RAD_TO_DEG * 100.0), 36000.0)
    return np.where(finite, cdeg, 0.0).astype(np.int64)


class TickTelemetry:
    """The fast streams' messages for one tick: built for all due rows of a stream at once, on
    first use."""

    def __init__(self, snap: Snapshot, vehicles: Sequence[Reporter], now: float) -> None:
        self.snap = snap
        self.vehicles = vehicles
        self.now = now

    def messages(self, msg_id: int, rows: Sequence[int]) -> list[PackedMessage | None]:
        """Message ``msg_id`` for each of ``rows`` (None where ``build`` would send none)."""
        snap = self.snap
        idx = np.asarray(rows, dtype=np.intp)
        tb = snap.time_boot_ms
        if msg_id == ATTITUDE:
            return _struct_rows(  # type: ignore[return-value]
                mavlink.MAVLink_attitude_message, tb,
                np.concatenate([snap.attitude[idx], snap.rates[idx]], axis=1))
        now = self.now
        vehicles = self.vehicles
        valid = [vehicles[i].position_valid(now) for i in rows]
        if msg_id == LOCAL_POSITION_NED:
            packed = _struct_rows(mavlink.MAVLink_local_position_ned_message, tb,
                                  np.concatenate([snap.pos_ned[idx], snap.vel_ned[idx]], axis=1))
        elif msg_id == GLOBAL_POSITION_INT:
            packed = self._global_position(rows, idx, tb)
        else:
            raise ValueError(f"message {msg_id} has no fast path")
        return [p if ok else None for p, ok in zip(packed, valid, strict=True)]

    def _global_position(self, rows: Sequence[int], idx: np.ndarray, tb: int
                         ) -> list[PackedMessage]:
        snap = self.snap
        home_mm = np.array([(self.vehicles[i].origin.alt_m + self.vehicles[i].home[2]) * 1000.0
                            for i in rows], dtype=float)
        alt_mm = snap.alt_mm[idx]
        with np.errstate(over="ignore", invalid="ignore"):
            vel = snap.vel_ned[idx] * 100.0
            rel = alt_mm - home_mm
        # Clamped element for element as telemetry.build does field by field.
        table = np.concatenate([
            _clamp(np.stack([snap.lat_e7[idx], snap.lon_e7[idx], alt_mm, rel], axis=1), *_I32),
            _clamp(vel, *_I16), _cdeg(snap.attitude[idx, 2])[:, None]], axis=1)
        return _struct_rows(mavlink.MAVLink_global_position_int_message, tb, table)


class GeoCache:
    """HOME_POSITION and GPS_GLOBAL_ORIGIN of each vehicle, converted to geodetic once per
    (home, EKF origin, datum) and re-stamped with ``time_usec`` per message: the same values
    ``telemetry.home_position`` / ``gps_global_origin`` compute, without their per-message
    numpy work."""

    MAX_ENTRIES = 4096

    def __init__(self) -> None:
        self._cache: dict[tuple[Any, ...], tuple[Any, list[Any], int]] = {}

    def message(self, msg_id: int, v: Reporter, time_usec: int) -> PackedMessage:
        key = (msg_id, np.asarray(v.home, dtype=float).tobytes(),
               np.asarray(v.ekf_origin, dtype=float).tobytes(), v.origin)
        entry = self._cache.get(key)
        if entry is None:
            if len(self._cache) >= self.MAX_ENTRIES:
                self._cache.clear()
            make = home_position if msg_id == HOME_POSITION else gps_global_origin
            msg = make(v, 0)
            cls = type(msg)
            values = list(cls.unpacker.unpack(payload_of(msg)))
            entry = self._cache[key] = (cls, values, _flat_index(cls, "time_usec"))
        cls, values, at = entry
        stamped = list(values)
        stamped[at] = time_usec
        return PackedMessage(cls, tuple(stamped))


def _flat_index(cls: Any, name: str) -> int:
    """Where field ``name`` sits in ``cls``'s flattened wire-order values."""
    at = 0
    for field, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        if field == name:
            return at
        at += length if length and cls.fieldtypes[cls.fieldnames.index(field)] != "char" else 1
    raise ValueError(f"{cls.msgname} has no field {name}")
