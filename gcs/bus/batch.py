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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from gcs.bus.batch_columns import (
    BATCH_VERSION,
    F_ARMED,
    F_BATTERY_REM,
    F_BATTERY_V,
    F_CONNECTED,
    F_POSITION,
    F_STATE_SEQ,
    F_STATE_STAMP,
    F_VELOCITY,
    KIND_SETPOINT,
    KIND_STATE,
    LANDED_CODE,
    MAX_BATCH_BYTES,
    MAX_BATCH_ENTRIES,
    MAX_COORD_M,
    MAX_SEQ,
    MAX_SPEED_MS,
    MAX_TIME_S,
    NAME_MAX,
    SETPOINT_DTYPE,
    STATE_DTYPE,
    built,
    decode_setpoint_columns,
    decode_state_columns,
    encode_setpoint_columns,
    encode_state_columns,
)
from gcs.bus.schema import Setpoint, VehicleState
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


class BatchType:
    STATE = KIND_STATE
    SETPOINT = KIND_SETPOINT


_MAX_COORD_M, _MAX_SPEED_MS, _MAX_TIME_S, _MAX_SEQ = MAX_COORD_M, MAX_SPEED_MS, MAX_TIME_S, MAX_SEQ
_NAME_MAX = NAME_MAX
_LANDED_CODE = LANDED_CODE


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
_new = object.__new__


def _built(cls: type[_M], values: dict[str, object]) -> _M:
    return built(cls, values)  # type: ignore[return-value]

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


def _vec(v: object) -> tuple[float, float, float]:
    return (0.0, 0.0, 0.0) if v is None else v  # type: ignore[return-value]


def encode_states(states: Sequence[VehicleState], *, sent_s: float, source: str) -> bytes:
    """One state batch of ``states`` (already validated models, e.g.
    :meth:`VehicleState.from_telemetry`); ``sent_s`` UNIX s; ``source`` the bridge's name."""
    flags = [
        (F_POSITION if s.position is not None else 0)
        | (F_VELOCITY if s.velocity is not None else 0)
        | (F_BATTERY_V if s.battery_v is not None else 0)
        | (F_BATTERY_REM if s.battery_remaining is not None else 0)
        | (F_ARMED if s.armed else 0)
        | (F_CONNECTED if s.connected else 0)
        for s in states
    ]
    return encode_state_columns(
        source=source, sent_s=sent_s, ids=[s.vehicle_id for s in states], flags=flags,
        landed=[LANDED_CODE[s.landed] for s in states], modes=[s.mode for s in states],
        autopilots=[s.autopilot for s in states], seq=[s.seq for s in states],
        stamp_s=[s.stamp_s for s in states],
        position=np.array([_vec(s.position) for s in states], dtype=float).reshape(-1, 3),
        velocity=np.array([_vec(s.velocity) for s in states], dtype=float).reshape(-1, 3),
        battery_v=[s.battery_v or 0.0 for s in states],
        battery_remaining=[s.battery_remaining or 0.0 for s in states],
        link_quality=[s.link_quality for s in states],
    )


def encode_setpoints(setpoints: Sequence[Setpoint], *, sent_s: float, source: str) -> bytes:
    """One set-point batch of ``setpoints`` (validated models); ``sent_s`` UNIX s."""
    return encode_setpoint_columns(
        source=source, sent_s=sent_s, ids=[sp.vehicle_id for sp in setpoints],
        flags=[(F_STATE_SEQ if sp.state_seq is not None else 0)
               | (F_STATE_STAMP if sp.state_stamp_s is not None else 0) for sp in setpoints],
        seq=[sp.seq for sp in setpoints],
        velocity=np.array([sp.velocity for sp in setpoints], dtype=float).reshape(-1, 3),
        sent=[sp.sent_s for sp in setpoints], state_seq=[sp.state_seq or 0 for sp in setpoints],
        state_stamp_s=[sp.state_stamp_s or 0.0 for sp in setpoints],
    )


# decoding


def decode_states(raw: bytes | bytearray | memoryview) -> StateBatch:
    """Decode one state batch; raises :class:`PayloadError` (and nothing else)."""
    c = decode_state_columns(raw)
    return StateBatch(c.source, c.sent_s, tuple(c.state(i) for i in range(len(c))))


def decode_setpoints(raw: bytes | bytearray | memoryview) -> SetpointBatch:
    """Decode one set-point batch; raises :class:`PayloadError` (and nothing else)."""
    c = decode_setpoint_columns(raw)
    return SetpointBatch(c.source, c.sent_s, tuple(c.setpoint(i) for i in range(len(c))))
