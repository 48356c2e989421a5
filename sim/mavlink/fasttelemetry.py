"""The three 10-50 Hz telemetry streams (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT)
without pymavlink message objects: field values for every due vehicle at once from the tick's
:class:`~sim.mavlink.telemetry.Snapshot`, packed straight into the payload.

The values are those :func:`sim.mavlink.telemetry.build` puts in the message (the same clamps and
roundings, vectorized: ``np.rint`` rounds half to even as ``round`` does; degrees are ``x *
(180 / pi)`` as ``math.degrees`` computes them) and the payload is packed by the message class's
own ``struct`` in wire order, so the frame is byte-for-byte what pymavlink makes of ``build``'s
message (tests/sim/test_sim_fastpath_telemetry.py). Packing happens when the frame is made
(:meth:`PackedMessage.payload`), so a value that does not fit fails where pymavlink's would.
"""

from __future__ import annotations

import math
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

    __slots__ = ("_cls", "_payload", "values")

    def __init__(self, cls: Any, values: tuple[Any, ...] = (), payload: bytes | None = None):
        self._cls = cls
        self.values = values
        self._payload = payload

    @property
    def crc_extra(self) -> int:
        return int(self._cls.crc_extra)

    def get_msgId(self) -> int:
        return int(self._cls.id)

    def get_type(self) -> str:
        return str(self._cls.msgname)

    def payload(self) -> bytes:
        """The full payload (no truncation), as the class's generated ``pack`` makes it."""
        if self._payload is not None:
            return self._payload
        return bytes(self._cls.unpacker.pack(*self.values))


def _wire_dtype(cls: Any) -> np.dtype:
    """A numpy record laid out like ``cls``'s payload (scalar fields only)."""
    codes = cls.unpacker.format.lstrip("<")
    return np.dtype([(f"f{k}", "<" + c) for k, c in enumerate(codes)])


def _packed_rows(cls: Any, columns: list[np.ndarray]) -> list[PackedMessage]:
    """One message per row from wire-ordered columns, payloads made by numpy in one pass.

    A row with a float that is finite but too large for float32 is left to ``struct`` (which
    refuses it, as pymavlink's pack would), so the sender drops it the same way."""
    dtype = _wire_dtype(cls)
    n = len(columns[0])
    rec = np.empty(n, dtype=dtype)
    overflow = np.zeros(n, dtype=bool)
    for k, col in enumerate(columns):
        name = f"f{k}"
        rec[name] = col
        if dtype[name].kind == "f":
            with np.errstate(over="ignore", invalid="ignore"):
                overflow |= np.isinf(rec[name]) & np.isfinite(col)
    blob = rec.tobytes()
    size = dtype.itemsize
    out = [PackedMessage(cls, payload=blob[j * size:(j + 1) * size]) for j in range(n)]
    for j in np.flatnonzero(overflow).tolist():
        out[j] = PackedMessage(cls, tuple(np.asarray(c[j]).item() for c in columns))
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
        tb = np.full(len(rows), snap.time_boot_ms, dtype=np.int64)
        if msg_id == ATTITUDE:
            att, rates = snap.attitude[idx], snap.rates[idx]
            return _packed_rows(mavlink.MAVLink_attitude_message,  # type: ignore[return-value]
                                [tb, *att.T, *rates.T])
        valid = [self.vehicles[i].position_valid(self.now) for i in rows]
        if msg_id == LOCAL_POSITION_NED:
            pos, vel = snap.pos_ned[idx], snap.vel_ned[idx]
            packed = _packed_rows(mavlink.MAVLink_local_position_ned_message,
                                  [tb, *pos.T, *vel.T])
        elif msg_id == GLOBAL_POSITION_INT:
            packed = self._global_position(rows, idx, tb)
        else:
            raise ValueError(f"message {msg_id} has no fast path")
        return [p if ok else None for p, ok in zip(packed, valid, strict=True)]

    def _global_position(
        self, rows: Sequence[int], idx: np.ndarray, tb: np.ndarray
    ) -> list[PackedMessage]:
        snap = self.snap
        home_mm = np.array([(self.vehicles[i].origin.alt_m + self.vehicles[i].home[2]) * 1000.0
                            for i in rows], dtype=float)
        alt_mm = snap.alt_mm[idx]
        with np.errstate(over="ignore", invalid="ignore"):
            vel = snap.vel_ned[idx] * 100.0
            rel = alt_mm - home_mm
        columns = [tb, _clamp(snap.lat_e7[idx], *_I32), _clamp(snap.lon_e7[idx], *_I32),
                   _clamp(alt_mm, *_I32), _clamp(rel, *_I32),
                   *(_clamp(vel[:, k], *_I16) for k in range(3)), _cdeg(snap.attitude[idx, 2])]
        return _packed_rows(mavlink.MAVLink_global_position_int_message, columns)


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
