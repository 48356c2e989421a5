"""The batches of :mod:`gcs.bus.batch` as columns: encoded from arrays, decoded into arrays.

The hot paths (a link bridge publishing a thousand vehicles' states per period, the planner
answering them) work on whole columns here: bounds are checked once per column with numpy,
and no :class:`~gcs.bus.schema.VehicleState` / :class:`~gcs.bus.schema.Setpoint` is built
unless a consumer asks for one (:meth:`StateColumns.state`, :meth:`SetpointColumns.setpoint`).
The byte layout is :mod:`gcs.bus.batch`'s (docs/bus.md, "Batches").

Decoding untrusted bytes is bounded and total: anything but a well-formed batch within the
JSON schema's bounds raises :class:`~gcs.bus.schema.PayloadError`; nothing else escapes.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.bus.keys import IDENT_PATTERN
from gcs.bus.schema import PayloadError, PayloadErrorKind, Setpoint, VehicleState
from links.base import LandedState, VehicleTelemetry

__all__ = [
    "SETPOINT_DTYPE",
    "STATE_DTYPE",
    "SetpointColumns",
    "StateColumns",
    "TableCache",
    "decode_setpoint_columns",
    "decode_state_columns",
    "encode_setpoint_columns",
    "encode_state_columns",
]

BATCH_VERSION = 1
MAGIC = b"SB"
MAX_BATCH_ENTRIES = 10_000
MAX_BATCH_BYTES = 4 * 1024 * 1024
KIND_STATE, KIND_SETPOINT = 1, 2

_HEAD = struct.Struct("<2sBBHd")
_U16 = struct.Struct("<H")
_IDENT = re.compile(IDENT_PATTERN)
NAME_MAX = 64

# Same plausibility bounds as gcs.bus.schema's JSON models.
MAX_COORD_M = 1.0e6
MAX_SPEED_MS = 1.0e3
MAX_TIME_S = 1.0e11
MAX_SEQ = 2**63 - 1
MAX_BATTERY_V = 1000.0

# flags of a state entry: which optional fields are present, and the booleans
F_POSITION, F_VELOCITY, F_BATTERY_V, F_BATTERY_REM, F_ARMED, F_CONNECTED = (1, 2, 4, 8, 16, 32)
# flags of a set point entry
F_STATE_SEQ, F_STATE_STAMP = 1, 2

LANDED = list(LandedState)
LANDED_CODE = {s: i for i, s in enumerate(LANDED)}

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

_FIELDS: dict[type, frozenset[str]] = {m: frozenset(m.model_fields) for m in (VehicleState,
                                                                          Setpoint)}
_new = object.__new__
_set = object.__setattr__


def built(cls: type, values: dict[str, object]) -> object:
    """``cls.model_construct(**values)`` for ``values`` that name every field but ``v`` and
    ``type``, without its per-field default lookups (the values were checked already)."""
    values["v"] = 1
    values["type"] = cls.TYPE  # type: ignore[attr-defined]
    m = _new(cls)
    _set(m, "__dict__", values)
    _set(m, "__pydantic_fields_set__", _FIELDS[cls])
    _set(m, "__pydantic_extra__", None)
    _set(m, "__pydantic_private__", None)
    return m


def _bad(detail: str, kind: PayloadErrorKind = PayloadErrorKind.INVALID) -> PayloadError:
    return PayloadError(kind, f"batch: {detail}")


# encoding


class TableCache:
    """String tables of recent batches, encoded and decoded (a sender's vehicle ids, modes and
    autopilots rarely change from one batch to the next, so most batches reuse one). Bounded:
    ``size`` tables each way. Used by one thread at a time (the loop's)."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self.encoded: dict[tuple[str, ...], bytes] = {}
        # table bytes -> (its strings, id column bytes -> the checked vehicle ids)
        self.decoded: dict[bytes, tuple[list[str], dict[bytes, list[str]]]] = {}

    @staticmethod
    def put(d: dict, key: object, value: object, size: int) -> None:
        if len(d) >= size:
            del d[next(iter(d))]
        d[key] = value


def _table(cache: TableCache | None, *columns: Sequence[str]) -> tuple[bytes, list[list[int]]]:
    """The string table of ``columns`` and each column as indices into it."""
    uniq: dict[str, None] = {}
    for col in columns:
        uniq.update(dict.fromkeys(col))
    index = {s: i for i, s in enumerate(uniq)}
    get = index.__getitem__
    cols = [list(map(get, col)) for col in columns]
    key = tuple(uniq)
    raw = None if cache is None else cache.encoded.get(key)
    if raw is None:
        parts = [_U16.pack(len(key))]
        for s in key:
            b = s.encode("ascii", "replace")[:NAME_MAX]
            parts.append(bytes((len(b),)) + b)
        raw = b"".join(parts)
        if cache is not None:
            cache.put(cache.encoded, key, raw, cache.size)
    return raw, cols


def _header(kind: int, count: int, sent_s: float, source: str) -> bytes:
    if count > MAX_BATCH_ENTRIES:
        raise ValueError(f"{count} entries > {MAX_BATCH_ENTRIES} in one batch")
    src = source.encode("ascii", "replace")[:NAME_MAX]
    return _HEAD.pack(MAGIC, BATCH_VERSION, kind, count, float(sent_s)) + bytes((len(src),)) + src


def encode_state_columns(
    *, source: str, sent_s: float, ids: Sequence[str], flags: Sequence[int],
    landed: Sequence[int], modes: Sequence[str], autopilots: Sequence[str],
    seq: Sequence[int], stamp_s: Sequence[float], position: object, velocity: object,
    battery_v: Sequence[float], battery_remaining: Sequence[float],
    link_quality: Sequence[float], tables: TableCache | None = None,
) -> bytes:
    """One state batch from columns of equal length (values already within the schema's
    bounds; absent optional values as 0 with their flag clear). ``landed``: indices into
    ``list(LandedState)``; ``position`` / ``velocity``: (n, 3), m and m/s world ENU."""
    table, (id_idx, mode_idx, ap_idx) = _table(tables, ids, modes, autopilots)
    n = len(ids)
    a = np.zeros(n, dtype=STATE_DTYPE)
    if n:
        a["id"] = id_idx
        a["mode"] = mode_idx
        a["autopilot"] = ap_idx
        a["flags"] = flags
        a["landed"] = landed
        a["seq"] = seq
        a["stamp_s"] = stamp_s
        a["position"] = position
        a["velocity"] = velocity
        a["battery_v"] = battery_v
        a["battery_remaining"] = battery_remaining
        a["link_quality"] = link_quality
    return _header(KIND_STATE, n, sent_s, source) + table + a.tobytes()


def encode_setpoint_columns(
    *, source: str, sent_s: float, ids: Sequence[str], flags: Sequence[int],
    seq: Sequence[int], velocity: object, sent: Sequence[float], state_seq: Sequence[int],
    state_stamp_s: Sequence[float], tables: TableCache | None = None,
) -> bytes:
    """One set-point batch from columns of equal length (values within the schema's bounds;
    absent ``state_seq`` / ``state_stamp_s`` as 0 with their flag clear); ``velocity`` (n, 3)
    m/s world ENU, ``sent`` each set point's UNIX time, s."""
    table, (id_idx,) = _table(tables, ids)
    n = len(ids)
    a = np.zeros(n, dtype=SETPOINT_DTYPE)
    if n:
        a["id"] = id_idx
        a["flags"] = flags
        a["seq"] = seq
        a["velocity"] = velocity
        a["sent_s"] = sent
        a["state_seq"] = state_seq
        a["state_stamp_s"] = state_stamp_s
    return _header(KIND_SETPOINT, n, sent_s, source) + table + a.tobytes()


# decoding


def _read_name(raw: bytes, off: int) -> tuple[str, int]:
    if off >= len(raw):
        raise _bad("truncated")
    n = raw[off]
    end = off + 1 + n
    if n > NAME_MAX or end > len(raw):
        raise _bad("truncated or overlong name")
    b = raw[off + 1 : end]
    if not b.isascii():
        raise _bad("name is not ASCII")
    return b.decode("ascii"), end


def _open(raw: bytes | bytearray | memoryview, kind: int, dtype: np.dtype,
          tables: TableCache | None) -> tuple[str, float, list[str], np.ndarray, list[str]]:
    """Header, string table, entries and the checked vehicle ids of one batch."""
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
    if not (np.isfinite(sent_s) and abs(sent_s) <= MAX_TIME_S):
        raise _bad("sent_s is not a plausible time")
    source, start = _read_name(raw, _HEAD.size)
    if source and not _IDENT.match(source):
        raise _bad(f"source {source!r} is not a valid name")
    end = len(raw) - count * dtype.itemsize  # where the table must end
    if end < start:
        raise _bad(f"{len(raw) - start} bytes for {count} entries of {dtype.itemsize}")
    key = raw[start:end]
    hit = None if tables is None else tables.decoded.get(key)
    if hit is None:
        hit = (_read_table(raw, start, end, count), {})
        if tables is not None:
            tables.put(tables.decoded, key, hit, tables.size)
    strings, id_lists = hit
    a = np.frombuffer(raw, dtype=dtype, count=count, offset=end)
    id_col = a["id"]
    id_key = id_col.tobytes()
    ids = id_lists.get(id_key)
    if ids is None:
        ids = _ids(strings, id_col)
        TableCache.put(id_lists, id_key, ids, 4)
    return source, float(sent_s), strings, a, ids


def _read_table(raw: bytes, off: int, end: int, count: int) -> list[str]:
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
    if off != end:
        raise _bad(f"{len(raw) - off} entry bytes, expected {count} entries")
    return strings


def _index(a: np.ndarray, n: int, what: str) -> None:
    if a.size and int(a.max()) >= n:
        raise _bad(f"{what} index beyond the string table")


def _bounded(a: np.ndarray, bound: float, what: str) -> None:
    if a.size and not (np.isfinite(a).all() and (np.abs(a) <= bound).all()):
        raise _bad(f"{what}: non-finite or beyond {bound:g}")


def _ids(strings: list[str], idx: np.ndarray) -> list[str]:
    _index(idx, len(strings), "id")
    ids = [strings[i] for i in idx.tolist()]
    unique = set(ids)
    if len(unique) != len(ids):
        raise _bad("a vehicle appears twice")
    for vid in unique:
        if not _IDENT.match(vid):
            raise _bad(f"vehicle id {vid!r} is not valid")
    return ids


def _total(fn, raw, tables):  # type: ignore[no-untyped-def]
    try:
        return fn(raw, tables)
    except PayloadError:
        raise
    except Exception as e:  # belt and braces: decoding is total
        raise _bad(f"unreadable: {type(e).__name__}") from None


@dataclass(frozen=True, eq=False)
class StateColumns:
    """A decoded state batch as columns (row ``i`` is one vehicle; every value checked).

    Scalar columns are Python lists; ``position`` / ``velocity`` are (n, 3) arrays (m, m/s,
    world ENU; rows whose flag is clear hold zeros)."""

    source: str
    sent_s: float
    ids: list[str]
    flags: list[int]
    seq: list[int]
    stamp_s: list[float]
    position: np.ndarray
    velocity: np.ndarray
    battery_v: list[float]
    battery_remaining: list[float]
    link_quality: list[float]
    modes: list[str]
    autopilots: list[str]
    landed: list[LandedState]

    def __len__(self) -> int:
        return len(self.ids)

    def state(self, i: int) -> VehicleState:
        """Row ``i`` as the :class:`VehicleState` it carries (``sent_s``/``source`` the
        batch's)."""
        f = self.flags[i]
        return built(VehicleState, dict(  # type: ignore[return-value]
            vehicle_id=self.ids[i], seq=self.seq[i], stamp_s=self.stamp_s[i],
            sent_s=self.sent_s,
            position=tuple(self.position[i].tolist()) if f & F_POSITION else None,
            velocity=tuple(self.velocity[i].tolist()) if f & F_VELOCITY else None,
            battery_v=self.battery_v[i] if f & F_BATTERY_V else None,
            battery_remaining=self.battery_remaining[i] if f & F_BATTERY_REM else None,
            armed=bool(f & F_ARMED), mode=self.modes[i], landed=self.landed[i],
            link_quality=self.link_quality[i], autopilot=self.autopilots[i],
            connected=bool(f & F_CONNECTED), source=self.source,
        ))

    def telemetry(self, i: int, received_s: float) -> VehicleTelemetry:
        """Row ``i`` as :class:`VehicleTelemetry` (position/velocity rows of this batch's own
        arrays, not shared with anything else)."""
        f = self.flags[i]
        t = _new(VehicleTelemetry)
        t.__dict__.update(
            vehicle_id=self.ids[i], stamp_s=self.stamp_s[i], received_s=received_s,
            position=self.position[i] if f & F_POSITION else None,
            velocity=self.velocity[i] if f & F_VELOCITY else None,
            battery_v=self.battery_v[i] if f & F_BATTERY_V else None,
            battery_remaining=self.battery_remaining[i] if f & F_BATTERY_REM else None,
            armed=bool(f & F_ARMED), mode=self.modes[i], landed=self.landed[i],
            link_quality=self.link_quality[i], autopilot=self.autopilots[i],
        )
        return t


def decode_state_columns(raw: bytes | bytearray | memoryview,
                         tables: TableCache | None = None) -> StateColumns:
    """Decode one state batch into columns; raises :class:`PayloadError` (and nothing else).
    ``tables``: the reader's cache of recent string tables."""
    return _total(_decode_state_columns, raw, tables)  # type: ignore[no-any-return]


def _decode_state_columns(raw: bytes | bytearray | memoryview,
                          tables: TableCache | None) -> StateColumns:
    source, sent_s, strings, a, ids = _open(raw, KIND_STATE, STATE_DTYPE, tables)
    _index(a["mode"], len(strings), "mode")
    _index(a["autopilot"], len(strings), "autopilot")
    if a.size and int(a["landed"].max()) >= len(LANDED):
        raise _bad("unknown landed state")
    if a.size and int(a["seq"].max()) > MAX_SEQ:
        raise _bad("seq beyond 2**63 - 1")
    _bounded(a["stamp_s"], MAX_TIME_S, "stamp_s")
    _bounded(a["position"], MAX_COORD_M, "position")
    _bounded(a["velocity"], MAX_SPEED_MS, "velocity")
    _bounded(a["battery_v"], MAX_BATTERY_V, "battery_v")
    for col in ("battery_v", "battery_remaining", "link_quality"):
        if a.size and (a[col] < 0).any():
            raise _bad(f"{col} below 0")
    for col in ("battery_remaining", "link_quality"):
        _bounded(a[col], 1.0, col)
    landed = LANDED
    return StateColumns(
        source=source, sent_s=sent_s, ids=ids, flags=a["flags"].tolist(),
        seq=a["seq"].tolist(), stamp_s=a["stamp_s"].tolist(),
        position=a["position"].copy(), velocity=a["velocity"].copy(),
        battery_v=a["battery_v"].tolist(), battery_remaining=a["battery_remaining"].tolist(),
        link_quality=a["link_quality"].tolist(),
        modes=[strings[i] for i in a["mode"].tolist()],
        autopilots=[strings[i] for i in a["autopilot"].tolist()],
        landed=[landed[i] for i in a["landed"].tolist()],
    )


@dataclass(frozen=True, eq=False)
class SetpointColumns:
    """A decoded set-point batch as columns; ``velocity`` (n, 3) m/s world ENU."""

    source: str
    sent_s: float
    ids: list[str]
    flags: list[int]
    seq: list[int]
    velocity: np.ndarray
    sent: list[float]
    state_seq: list[int]
    state_stamp_s: list[float]

    def __len__(self) -> int:
        return len(self.ids)

    def state_seq_of(self, i: int) -> int | None:
        return self.state_seq[i] if self.flags[i] & F_STATE_SEQ else None

    def setpoint(self, i: int) -> Setpoint:
        """Row ``i`` as the :class:`Setpoint` it carries."""
        f = self.flags[i]
        return built(Setpoint, dict(  # type: ignore[return-value]
            vehicle_id=self.ids[i], seq=self.seq[i],
            velocity=tuple(self.velocity[i].tolist()), sent_s=self.sent[i],
            state_seq=self.state_seq[i] if f & F_STATE_SEQ else None,
            state_stamp_s=self.state_stamp_s[i] if f & F_STATE_STAMP else None,
        ))


def decode_setpoint_columns(raw: bytes | bytearray | memoryview,
                            tables: TableCache | None = None) -> SetpointColumns:
    """Decode one set-point batch into columns; raises :class:`PayloadError` only."""
    return _total(_decode_setpoint_columns, raw, tables)  # type: ignore[no-any-return]


def _decode_setpoint_columns(raw: bytes | bytearray | memoryview,
                             tables: TableCache | None) -> SetpointColumns:
    source, sent_s, _strings, a, ids = _open(raw, KIND_SETPOINT, SETPOINT_DTYPE, tables)
    for col in ("seq", "state_seq"):
        if a.size and int(a[col].max()) > MAX_SEQ:
            raise _bad(f"{col} beyond 2**63 - 1")
    _bounded(a["velocity"], MAX_SPEED_MS, "velocity")
    _bounded(a["sent_s"], MAX_TIME_S, "sent_s")
    _bounded(a["state_stamp_s"], MAX_TIME_S, "state_stamp_s")
    return SetpointColumns(
        source=source, sent_s=sent_s, ids=ids, flags=a["flags"].tolist(),
        seq=a["seq"].tolist(), velocity=a["velocity"].copy(), sent=a["sent_s"].tolist(),
        state_seq=a["state_seq"].tolist(), state_stamp_s=a["state_stamp_s"].tolist(),
    )
