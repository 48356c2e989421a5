"""Batched bus traffic: every vehicle of one link process in one binary message.

``P/batch/<link>/state`` carries the newest state of each vehicle a link bridge serves (one
message per publish period), ``P/batch/<link>/setpoint`` the planner's set points for that
link's vehicles (one message per control step). Each entry carries exactly what the JSON
:class:`~gcs.bus.schema.VehicleState` / :class:`~gcs.bus.schema.Setpoint` carry, and decodes to
those same models, so every check downstream (trust, guard) is the per-vehicle one.

Byte layout (little endian; docs/bus.md has the table)::

    header   magic b"SB" | version u8 (1) | type u8 (1 state, 2 setpoint) | count u16 |
             sent_s f64 | source: len u8 + ASCII
    strings  n u16, then n x (len u8 + ASCII): ids, modes, autopilots (indexed by u16)
    entries  count x the fixed record of the type (STATE_DTYPE / SETPOINT_DTYPE)

Decoding untrusted bytes is bounded and total: any garbage, truncation, trailing bytes, wrong
magic/version/type, absurd counts, indices out of the table, invalid identifiers, NaN/inf or
values beyond the JSON schema's bounds raise :class:`~gcs.bus.schema.PayloadError`; nothing
else escapes.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from gcs.bus.keys import IDENT_PATTERN
from gcs.bus.schema import PayloadError, PayloadErrorKind, Setpoint, VehicleState
from links.base import LandedState, VehicleTelemetry

__all__ = [
    "BATCH_VERSION",
    "MAX_BATCH_BYTES",
    "MAX_BATCH_ENTRIES",
    "SETPOINT_DTYPE",
    "STATE_DTYPE",
    "BatchType",
    "SetpointBatch",
    "StateBatch",
    "decode_setpoints",
    "decode_states",
    "encode_setpoints",
    "encode_states",
    "setpoint_of",
    "state_of",
    "telemetry_of",
]

BATCH_VERSION = 1
MAGIC = b"SB"
MAX_BATCH_ENTRIES = 10_000
MAX_BATCH_BYTES = 4 * 1024 * 1024


class BatchType:
    STATE = 1
    SETPOINT = 2


_HEAD = struct.Struct("<2sBBHd")
_U16 = struct.Struct("<H")
_IDENT = re.compile(IDENT_PATTERN)
_NAME_MAX = 64

# Same plausibility bounds as gcs.bus.schema's JSON models.
_MAX_COORD_M = 1.0e6
_MAX_SPEED_MS = 1.0e3
_MAX_TIME_S = 1.0e11
_MAX_SEQ = 2**63 - 1

# flags of a state entry: which optional fields are present, and the booleans
F_POSITION, F_VELOCITY, F_BATTERY_V, F_BATTERY_REM, F_ARMED, F_CONNECTED = (1, 2, 4, 8, 16, 32)
# flags of a set point entry
F_STATE_SEQ, F_STATE_STAMP = 1, 2

_LANDED = list(LandedState)
_LANDED_CODE = {s: i for i, s in enumerate(_LANDED)}

STATE_DTYPE = np.dtype(
    [
        ("id", "<u2"),
        ("flags", "u1"),
        ("landed", "u1"),
        ("mode", "<u2"),
        ("autopilot", "<u2"),
        ("seq", "<u8"),
        ("stamp_s", "<f8"),
        ("position", "<f8", (3,)),
        ("velocity", "<f8", (3,)),
        ("battery_v", "<f8"),
        ("battery_remaining", "<f8"),
        ("link_quality", "<f8"),
    ]
)
SETPOINT_DTYPE = np.dtype(
    [
        ("id", "<u2"),
        ("flags", "u1"),
        ("seq", "<u8"),
        ("velocity", "<f8", (3,)),
        ("sent_s", "<f8"),
        ("state_seq", "<u8"),
        ("state_stamp_s", "<f8"),
    ]
)


@dataclass(frozen=True)
class StateBatch:
    """A decoded ``P/batch/<link>/state``: the bridge's name, its wall clock at publication
    (UNIX s), and one :class:`VehicleState` per vehicle (``sent_s``/``source`` the batch's)."""

    source: str
    sent_s: float
    states: tuple[VehicleState, ...]


@dataclass(frozen=True)
class SetpointBatch:
    """A decoded ``P/batch/<link>/setpoint``: the sender's name, its wall clock (UNIX s) and
    one :class:`Setpoint` per vehicle."""

    source: str
    sent_s: float
    setpoints: tuple[Setpoint, ...]


# fast construction (the hot paths: every vehicle, every period)

_M = TypeVar("_M", VehicleState, Setpoint)
_FIELDS: dict[type, frozenset[str]] = {m: frozenset(m.model_fields) for m in (VehicleState,
                                                                          Setpoint)}
_new = object.__new__
_set = object.__setattr__


def _built(cls: type[_M], values: dict[str, object]) -> _M:
    """``cls.model_construct(**values)`` for ``values`` that name every field but ``v`` and
    ``type``, without its per-field default lookups (the values were checked already)."""
    values["v"] = 1
    values["type"] = cls.TYPE
    m = _new(cls)
    _set(m, "__dict__", values)
    _set(m, "__pydantic_fields_set__", _FIELDS[cls])
    _set(m, "__pydantic_extra__", None)
    _set(m, "__pydantic_private__", None)
    return m


def telemetry_of(s: VehicleState, received_s: float) -> VehicleTelemetry:
    """:meth:`VehicleState.to_telemetry`, built directly (the planner's hot path)."""
    t = _new(VehicleTelemetry)
    p, v = s.position, s.velocity
    t.__dict__.update(
        vehicle_id=s.vehicle_id, stamp_s=s.stamp_s, received_s=received_s,
        position=None if p is None else np.array(p, dtype=float),
        velocity=None if v is None else np.array(v, dtype=float),
        battery_v=s.battery_v, battery_remaining=s.battery_remaining, armed=s.armed,
        mode=s.mode, landed=s.landed, link_quality=s.link_quality, autopilot=s.autopilot,
    )
    return t


def _finite_vec(v: object, bound: float, what: str) -> tuple[float, float, float] | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(3)
    x, y, z = float(a[0]), float(a[1]), float(a[2])
    if not (abs(x) <= bound and abs(y) <= bound and abs(z) <= bound):  # False for NaN too
        raise ValueError(f"{what} {v!r} is non-finite or beyond {bound:g}")
    return (x, y, z)


def _in(x: object, lo: float, hi: float, what: str) -> float:
    f = float(x)  # type: ignore[arg-type]
    if not lo <= f <= hi:
        raise ValueError(f"{what} {x!r} is not in [{lo:g}, {hi:g}]")
    return f


def state_of(t: VehicleTelemetry, *, seq: int, sent_s: float, connected: bool,
             source: str = "") -> VehicleState:
    """:meth:`VehicleState.from_telemetry` with the same bounds, checked by hand (some 20 times
    faster than pydantic's validation); raises ValueError for non-finite or absurd values."""
    if not isinstance(t.landed, LandedState) or not 0 <= seq <= _MAX_SEQ:
        raise ValueError("invalid landed state or seq")
    return _built(VehicleState, dict(
        vehicle_id=t.vehicle_id, seq=seq,
        stamp_s=_in(t.stamp_s, -_MAX_TIME_S, _MAX_TIME_S, "stamp_s"),
        sent_s=_in(sent_s, -_MAX_TIME_S, _MAX_TIME_S, "sent_s"),
        position=_finite_vec(t.position, _MAX_COORD_M, "position"),
        velocity=_finite_vec(t.velocity, _MAX_SPEED_MS, "velocity"),
        battery_v=None if t.battery_v is None else _in(t.battery_v, 0.0, 1000.0, "battery_v"),
        battery_remaining=None if t.battery_remaining is None
        else _in(t.battery_remaining, 0.0, 1.0, "battery_remaining"),
        armed=bool(t.armed), mode=str(t.mode)[:_NAME_MAX], landed=t.landed,
        link_quality=_in(t.link_quality, 0.0, 1.0, "link_quality"),
        autopilot=str(t.autopilot)[:_NAME_MAX], connected=bool(connected),
        source=source[:_NAME_MAX],
    ))


def setpoint_of(vehicle_id: str, seq: int, velocity: object, sent_s: float,
                state_seq: int | None, state_stamp_s: float | None) -> Setpoint:
    """A :class:`Setpoint` with the schema's bounds checked by hand; ValueError otherwise."""
    v = _finite_vec(velocity, _MAX_SPEED_MS, "velocity")
    if v is None or not 0 <= seq <= _MAX_SEQ or (
            state_seq is not None and not 0 <= state_seq <= _MAX_SEQ):
        raise ValueError("invalid velocity or seq")
    return _built(Setpoint, dict(
        vehicle_id=vehicle_id, seq=seq, velocity=v,
        sent_s=_in(sent_s, -_MAX_TIME_S, _MAX_TIME_S, "sent_s"), state_seq=state_seq,
        state_stamp_s=None if state_stamp_s is None
        else _in(state_stamp_s, -_MAX_TIME_S, _MAX_TIME_S, "state_stamp_s"),
    ))


# encoding


class _Table:
    def __init__(self) -> None:
        self.index: dict[str, int] = {}

    def __call__(self, s: str) -> int:
        i = self.index.get(s)
        if i is None:
            i = self.index[s] = len(self.index)
        return i

    def encode(self) -> bytes:
        parts = [_U16.pack(len(self.index))]
        for s in self.index:
            b = s.encode("ascii", "replace")[:_NAME_MAX]
            parts.append(bytes((len(b),)) + b)
        return b"".join(parts)


def _header(kind: int, count: int, sent_s: float, source: str) -> bytes:
    if count > MAX_BATCH_ENTRIES:
        raise ValueError(f"{count} entries > {MAX_BATCH_ENTRIES} in one batch")
    src = source.encode("ascii", "replace")[:_NAME_MAX]
    return _HEAD.pack(MAGIC, BATCH_VERSION, kind, count, float(sent_s)) + bytes((len(src),)) + src


def _vec(v: object) -> tuple[float, float, float]:
    return (0.0, 0.0, 0.0) if v is None else v  # type: ignore[return-value]


def encode_states(states: Sequence[VehicleState], *, sent_s: float, source: str) -> bytes:
    """One state batch of ``states`` (already validated models, e.g.
    :meth:`VehicleState.from_telemetry`); ``sent_s`` UNIX s; ``source`` the bridge's name."""
    table = _Table()
    a = np.zeros(len(states), dtype=STATE_DTYPE)
    for i, s in enumerate(states):
        flags = (
            (F_POSITION if s.position is not None else 0)
            | (F_VELOCITY if s.velocity is not None else 0)
            | (F_BATTERY_V if s.battery_v is not None else 0)
            | (F_BATTERY_REM if s.battery_remaining is not None else 0)
            | (F_ARMED if s.armed else 0)
            | (F_CONNECTED if s.connected else 0)
        )
        a[i] = (
            table(s.vehicle_id), flags, _LANDED_CODE[s.landed], table(s.mode),
            table(s.autopilot), s.seq, s.stamp_s, _vec(s.position), _vec(s.velocity),
            s.battery_v or 0.0, s.battery_remaining or 0.0, s.link_quality,
        )
    return _header(BatchType.STATE, len(states), sent_s, source) + table.encode() + a.tobytes()


def encode_setpoints(setpoints: Sequence[Setpoint], *, sent_s: float, source: str) -> bytes:
    """One set-point batch of ``setpoints`` (validated models); ``sent_s`` UNIX s."""
    table = _Table()
    a = np.zeros(len(setpoints), dtype=SETPOINT_DTYPE)
    for i, sp in enumerate(setpoints):
        flags = (F_STATE_SEQ if sp.state_seq is not None else 0) | (
            F_STATE_STAMP if sp.state_stamp_s is not None else 0
        )
        a[i] = (
            table(sp.vehicle_id), flags, sp.seq, sp.velocity, sp.sent_s,
            sp.state_seq or 0, sp.state_stamp_s or 0.0,
        )
    return (_header(BatchType.SETPOINT, len(setpoints), sent_s, source) + table.encode()
            + a.tobytes())


# decoding


def _bad(detail: str, kind: PayloadErrorKind = PayloadErrorKind.INVALID) -> PayloadError:
    return PayloadError(kind, f"batch: {detail}")


def _read_name(raw: bytes, off: int) -> tuple[str, int]:
    if off >= len(raw):
        raise _bad("truncated")
    n = raw[off]
    end = off + 1 + n
    if n > _NAME_MAX or end > len(raw):
        raise _bad("truncated or overlong name")
    b = raw[off + 1 : end]
    if not b.isascii():
        raise _bad("name is not ASCII")
    return b.decode("ascii"), end


def _open(raw: bytes | bytearray | memoryview, kind: int, dtype: np.dtype
          ) -> tuple[str, float, list[str], np.ndarray]:
    if not isinstance(raw, bytes):
        raw = bytes(raw)
    if len(raw) > MAX_BATCH_BYTES:
        raise _bad(f"{len(raw)} bytes > {MAX_BATCH_BYTES}", PayloadErrorKind.TOO_LARGE)
    if len(raw) < _HEAD.size:
        raise _bad("shorter than its header")
    magic, version, t, count, sent_s = _HEAD.unpack_from(raw, 0)
    if magic != MAGIC:
        raise _bad(f"magic {magic!r}, expected {MAGIC!r}", PayloadErrorKind.NOT_OBJECT)
    if version != BATCH_VERSION:
        raise _bad(f"version {version}, this reader speaks {BATCH_VERSION}",
                   PayloadErrorKind.WRONG_VERSION)
    if t != kind:
        raise _bad(f"type {t}, expected {kind}", PayloadErrorKind.WRONG_TYPE)
    if count > MAX_BATCH_ENTRIES:
        raise _bad(f"{count} entries > {MAX_BATCH_ENTRIES}")
    if not (np.isfinite(sent_s) and abs(sent_s) <= _MAX_TIME_S):
        raise _bad("sent_s is not a plausible time")
    source, off = _read_name(raw, _HEAD.size)
    if source and not _IDENT.match(source):
        raise _bad(f"source {source!r} is not a valid name")
    if off + 2 > len(raw):
        raise _bad("truncated string table")
    (n_str,) = _U16.unpack_from(raw, off)
    off += 2
    if n_str > 3 * count + 3:
        raise _bad(f"{n_str} strings for {count} entries")
    strings = []
    for _ in range(n_str):
        s, off = _read_name(raw, off)
        strings.append(s)
    if len(raw) - off != count * dtype.itemsize:
        raise _bad(f"{len(raw) - off} entry bytes, expected {count} x {dtype.itemsize}")
    a = np.frombuffer(raw, dtype=dtype, count=count, offset=off)
    return source, float(sent_s), strings, a


def _index(a: np.ndarray, n: int, what: str) -> None:
    if a.size and int(a.max()) >= n:
        raise _bad(f"{what} index beyond the string table")


def _bounded(a: np.ndarray, bound: float, what: str) -> None:
    if a.size and not (np.isfinite(a).all() and (np.abs(a) <= bound).all()):
        raise _bad(f"{what}: non-finite or beyond {bound:g}")


def _ids(strings: list[str], idx: np.ndarray) -> list[str]:
    _index(idx, len(strings), "id")
    ids = [strings[i] for i in idx.tolist()]
    for vid in set(ids):
        if not _IDENT.match(vid):
            raise _bad(f"vehicle id {vid!r} is not valid")
    if len(set(ids)) != len(ids):
        raise _bad("a vehicle appears twice")
    return ids


def decode_states(raw: bytes | bytearray | memoryview) -> StateBatch:
    """Decode one state batch; raises :class:`PayloadError` (and nothing else)."""
    try:
        return _decode_states(raw)
    except PayloadError:
        raise
    except Exception as e:  # belt and braces: decoding is total
        raise _bad(f"unreadable: {type(e).__name__}") from None


def _decode_states(raw: bytes | bytearray | memoryview) -> StateBatch:
    source, sent_s, strings, a = _open(raw, BatchType.STATE, STATE_DTYPE)
    ids = _ids(strings, a["id"])
    _index(a["mode"], len(strings), "mode")
    _index(a["autopilot"], len(strings), "autopilot")
    if a.size and int(a["landed"].max()) >= len(_LANDED):
        raise _bad("unknown landed state")
    if a.size and int(a["seq"].max()) > _MAX_SEQ:
        raise _bad("seq beyond 2**63 - 1")
    _bounded(a["stamp_s"], _MAX_TIME_S, "stamp_s")
    _bounded(a["position"], _MAX_COORD_M, "position")
    _bounded(a["velocity"], _MAX_SPEED_MS, "velocity")
    _bounded(a["battery_v"], 1000.0, "battery_v")
    for col in ("battery_v", "battery_remaining", "link_quality"):
        if a.size and (a[col] < 0).any():
            raise _bad(f"{col} below 0")
    for col in ("battery_remaining", "link_quality"):
        _bounded(a[col], 1.0, col)
    flags = a["flags"].tolist()
    seqs, stamps = a["seq"].tolist(), a["stamp_s"].tolist()
    pos, vel = a["position"].tolist(), a["velocity"].tolist()
    bv, br = a["battery_v"].tolist(), a["battery_remaining"].tolist()
    lq = a["link_quality"].tolist()
    modes, aps, landed = a["mode"].tolist(), a["autopilot"].tolist(), a["landed"].tolist()
    out = []
    for i, vid in enumerate(ids):
        f = flags[i]
        # The columns were checked above as a whole: no per-entry validation needed.
        out.append(_built(VehicleState, dict(
            vehicle_id=vid, seq=seqs[i], stamp_s=stamps[i], sent_s=sent_s,
            position=tuple(pos[i]) if f & F_POSITION else None,
            velocity=tuple(vel[i]) if f & F_VELOCITY else None,
            battery_v=bv[i] if f & F_BATTERY_V else None,
            battery_remaining=br[i] if f & F_BATTERY_REM else None,
            armed=bool(f & F_ARMED), mode=strings[modes[i]], landed=_LANDED[landed[i]],
            link_quality=lq[i], autopilot=strings[aps[i]], connected=bool(f & F_CONNECTED),
            source=source,
        )))
    return StateBatch(source, sent_s, tuple(out))


def decode_setpoints(raw: bytes | bytearray | memoryview) -> SetpointBatch:
    """Decode one set-point batch; raises :class:`PayloadError` (and nothing else)."""
    try:
        return _decode_setpoints(raw)
    except PayloadError:
        raise
    except Exception as e:
        raise _bad(f"unreadable: {type(e).__name__}") from None


def _decode_setpoints(raw: bytes | bytearray | memoryview) -> SetpointBatch:
    source, sent_s, strings, a = _open(raw, BatchType.SETPOINT, SETPOINT_DTYPE)
    ids = _ids(strings, a["id"])
    for col in ("seq", "state_seq"):
        if a.size and int(a[col].max()) > _MAX_SEQ:
            raise _bad(f"{col} beyond 2**63 - 1")
    _bounded(a["velocity"], _MAX_SPEED_MS, "velocity")
    _bounded(a["sent_s"], _MAX_TIME_S, "sent_s")
    _bounded(a["state_stamp_s"], _MAX_TIME_S, "state_stamp_s")
    flags, seqs, vel = a["flags"].tolist(), a["seq"].tolist(), a["velocity"].tolist()
    sent, sseq, sstamp = a["sent_s"].tolist(), a["state_seq"].tolist(), a["state_stamp_s"].tolist()
    out = []
    for i, vid in enumerate(ids):
        f = flags[i]
        out.append(_built(Setpoint, dict(
            vehicle_id=vid, seq=seqs[i], velocity=tuple(vel[i]), sent_s=sent[i],
            state_seq=sseq[i] if f & F_STATE_SEQ else None,
            state_stamp_s=sstamp[i] if f & F_STATE_STAMP else None,
        )))
    return SetpointBatch(source, sent_s, tuple(out))
