"""Every bus payload, encoded and decoded here and nowhere else.

Payloads are UTF-8 JSON objects carrying ``"v": 1`` (the schema version) and ``"type"`` (the
message kind), so that any zenoh client in any language can read them. Frames and units: positions
m world ENU, velocities m/s world ENU, times s. ``sent_s`` is the publisher's wall clock (UNIX
time, s) at publication; ``stamp_s`` is the vehicle's own clock.

Decoding is strict: JSON types must match (no ``"1.0"`` for a number, no ``1`` for a boolean),
numbers must be finite and inside generous physical bounds, identifiers must be valid key chunks.
Anything else raises :class:`PayloadError` with a :class:`PayloadErrorKind`, and receivers count
and drop it. Unknown extra fields are ignored, so a newer minor revision of version 1 that adds an
optional field stays readable; an incompatible change bumps ``v``.
"""

from __future__ import annotations

import enum
import json
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
)

from gcs.bus.keys import IDENT_PATTERN
from links.base import LandedState, VehicleTelemetry

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "BusEvent",
    "BusMessage",
    "Command",
    "CommandName",
    "CommandResult",
    "CommandStatus",
    "EventKind",
    "Goal",
    "LandRequest",
    "PayloadError",
    "PayloadErrorKind",
    "Setpoint",
    "SwarmStatus",
    "VehicleState",
    "decode",
    "decode_any",
    "encode",
]

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024  # larger payloads are refused before parsing

# Bounds are plausibility limits that keep garbage out, not flight envelopes.
_MAX_COORD_M = 1.0e6
_MAX_SPEED_MS = 1.0e3
_MAX_TIME_S = 1.0e11  # ~ year 5138 as UNIX time; any boot clock fits too

Coord = Annotated[float, Field(allow_inf_nan=False, ge=-_MAX_COORD_M, le=_MAX_COORD_M)]
Speed = Annotated[float, Field(allow_inf_nan=False, ge=-_MAX_SPEED_MS, le=_MAX_SPEED_MS)]
Position = tuple[Coord, Coord, Coord]
Velocity = tuple[Speed, Speed, Speed]
Seconds = Annotated[float, Field(allow_inf_nan=False, ge=-_MAX_TIME_S, le=_MAX_TIME_S)]
Metres = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=_MAX_COORD_M)]
Fraction = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]
Volts = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1000.0)]
Seq = Annotated[int, Field(ge=0, le=2**63 - 1)]
Ident = Annotated[str, StringConstraints(pattern=IDENT_PATTERN)]
Name = Annotated[str, StringConstraints(max_length=64)]
Text = Annotated[str, StringConstraints(max_length=1024)]


class PayloadErrorKind(str, enum.Enum):
    TOO_LARGE = "too_large"
    NOT_JSON = "not_json"
    NOT_OBJECT = "not_object"
    WRONG_VERSION = "wrong_version"
    WRONG_TYPE = "wrong_type"
    INVALID = "invalid"


class PayloadError(ValueError):
    """A payload that is not a valid message of the expected type and version."""

    def __init__(self, kind: PayloadErrorKind, detail: str) -> None:
        super().__init__(f"{kind.value}: {detail}")
        self.kind = kind
        self.detail = detail


class BusMessage(BaseModel):
    """Base of every payload: frozen, validated on construction and on decoding."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)
    TYPE: ClassVar[str] = ""

    v: Literal[1] = 1


class EventKind(str, enum.Enum):
    VEHICLE_SEEN = "vehicle_seen"
    VEHICLE_LOST = "vehicle_lost"
    VEHICLE_BACK = "vehicle_back"
    DUPLICATE_ID = "duplicate_id"
    FAILSAFE = "failsafe"
    LINK_UP = "link_up"
    LINK_DOWN = "link_down"


class CommandName(str, enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    START_VELOCITY_CONTROL = "start_velocity_control"
    HOLD = "hold"
    LAND = "land"
    EMERGENCY_STOP = "emergency_stop"


class CommandStatus(str, enum.Enum):
    OK = "ok"
    ERROR = "error"  # the vehicle (or link) refused; ``detail`` says what it answered
    TIMEOUT = "timeout"  # no answer from the vehicle in time
    REJECTED = "rejected"  # the request itself was malformed


class VehicleState(BusMessage):
    """``P/vehicle/<id>/state``: one vehicle's snapshot (see :class:`links.base.VehicleTelemetry`).

    ``seq`` counts this vehicle's publications by its bridge; ``connected`` is the link's own
    view (heard within its link-loss timeout).
    """

    TYPE: ClassVar[str] = "vehicle_state"
    type: Literal["vehicle_state"] = "vehicle_state"
    vehicle_id: Ident
    seq: Seq
    stamp_s: Seconds
    sent_s: Seconds
    position: Position | None = None
    velocity: Velocity | None = None
    battery_v: Volts | None = None
    battery_remaining: Fraction | None = None
    armed: bool = False
    mode: Name = "UNKNOWN"
    landed: LandedState = LandedState.UNKNOWN
    link_quality: Fraction = 1.0
    autopilot: Name = "unknown"
    connected: bool = True

    @classmethod
    def from_telemetry(
        cls, t: VehicleTelemetry, *, seq: int, sent_s: float, connected: bool
    ) -> VehicleState:
        """Raises pydantic ValidationError if the snapshot holds non-finite or absurd values."""
        return cls(
            vehicle_id=t.vehicle_id,
            seq=seq,
            stamp_s=float(t.stamp_s),
            sent_s=sent_s,
            position=_vec(t.position),
            velocity=_vec(t.velocity),
            battery_v=t.battery_v,
            battery_remaining=t.battery_remaining,
            armed=bool(t.armed),
            mode=str(t.mode)[:64],
            landed=t.landed,
            link_quality=float(t.link_quality),
            autopilot=str(t.autopilot)[:64],
            connected=connected,
        )

    def to_telemetry(self, received_s: float) -> VehicleTelemetry:
        """``received_s``: the receiver's monotonic clock at arrival, s."""
        return VehicleTelemetry(
            vehicle_id=self.vehicle_id,
            stamp_s=self.stamp_s,
            received_s=received_s,
            position=None if self.position is None else np.array(self.position, dtype=float),
            velocity=None if self.velocity is None else np.array(self.velocity, dtype=float),
            battery_v=self.battery_v,
            battery_remaining=self.battery_remaining,
            armed=self.armed,
            mode=self.mode,
            landed=self.landed,
            link_quality=self.link_quality,
            autopilot=self.autopilot,
        )


class Setpoint(BusMessage):
    """``P/vehicle/<id>/setpoint``: velocity set point, m/s world ENU.

    ``state_seq`` / ``state_stamp_s`` name the state sample the set point was computed from (for
    tracing the telemetry-to-set-point path); None when unknown.
    """

    TYPE: ClassVar[str] = "setpoint"
    type: Literal["setpoint"] = "setpoint"
    vehicle_id: Ident
    seq: Seq
    velocity: Velocity
    sent_s: Seconds
    state_seq: Seq | None = None
    state_stamp_s: Seconds | None = None


class Command(BusMessage):
    """Query payload on ``P/vehicle/<id>/cmd``. ``altitude_m`` (m above take-off) for takeoff."""

    TYPE: ClassVar[str] = "command"
    type: Literal["command"] = "command"
    command: CommandName
    altitude_m: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0e4)] | None = None
    request_id: Name = ""
    sent_s: Seconds = 0.0

    @model_validator(mode="after")
    def _altitude_for_takeoff(self) -> Command:
        if self.command is CommandName.TAKEOFF and self.altitude_m is None:
            raise ValueError("takeoff needs altitude_m")
        return self


class CommandResult(BusMessage):
    """Reply to a :class:`Command`. ``detail`` carries the vehicle's answer (e.g. a MAV_RESULT)."""

    TYPE: ClassVar[str] = "command_result"
    type: Literal["command_result"] = "command_result"
    vehicle_id: Ident
    command: Name
    request_id: Name = ""
    status: CommandStatus
    detail: Text = ""


class SwarmStatus(BusMessage):
    """``P/status`` and the reply of ``P/status/query``.

    ``allocation`` maps vehicle id to formation slot index; ``goal`` is m world ENU;
    ``formation_error_m`` and ``min_separation_m`` are m (None before they can be computed).
    """

    TYPE: ClassVar[str] = "swarm_status"
    type: Literal["swarm_status"] = "swarm_status"
    mission: Name = ""
    phase: Name
    goal: Position | None = None
    goal_index: Annotated[int, Field(ge=0, le=1_000_000)] | None = None
    allocation: Annotated[
        dict[Ident, Annotated[int, Field(ge=0, le=100_000)]], Field(max_length=10_000)
    ] = Field(default_factory=dict)
    formation_error_m: Metres | None = None
    min_separation_m: Metres | None = None
    vehicles_connected: Annotated[tuple[Ident, ...], Field(max_length=10_000)] = ()
    vehicles_lost: Annotated[tuple[Ident, ...], Field(max_length=10_000)] = ()
    detail: Text = ""
    sent_s: Seconds


class Goal(BusMessage):
    """``P/goal``: a new live goal, m world ENU."""

    TYPE: ClassVar[str] = "goal"
    type: Literal["goal"] = "goal"
    position: Position
    sent_s: Seconds
    source: Name = ""


class LandRequest(BusMessage):
    """``P/land``: land every vehicle."""

    TYPE: ClassVar[str] = "land"
    type: Literal["land"] = "land"
    reason: Text = ""
    sent_s: Seconds
    source: Name = ""


class BusEvent(BusMessage):
    """``P/events``: something happened to a vehicle or to the swarm."""

    TYPE: ClassVar[str] = "event"
    type: Literal["event"] = "event"
    event: EventKind
    vehicle_id: Ident | None = None
    detail: Text = ""
    source: Name = ""
    sent_s: Seconds


MESSAGE_TYPES: dict[str, type[BusMessage]] = {
    m.TYPE: m
    for m in (
        VehicleState,
        Setpoint,
        Command,
        CommandResult,
        SwarmStatus,
        Goal,
        LandRequest,
        BusEvent,
    )
}

M = TypeVar("M", bound=BusMessage)


def _vec(v: np.ndarray | None) -> tuple[float, float, float] | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def encode(msg: BusMessage) -> bytes:
    """The UTF-8 JSON payload of ``msg`` (every field, nulls included)."""
    return msg.model_dump_json().encode()


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} is not allowed")


def _envelope(raw: bytes | bytearray | memoryview | str) -> tuple[bytes | str, dict[str, Any]]:
    if isinstance(raw, memoryview | bytearray):
        raw = bytes(raw)
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise PayloadError(PayloadErrorKind.TOO_LARGE, f"{len(raw)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        obj = json.loads(raw, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError, huge ints
        raise PayloadError(PayloadErrorKind.NOT_JSON, str(e)[:200]) from None
    if not isinstance(obj, dict):
        raise PayloadError(PayloadErrorKind.NOT_OBJECT, f"top level is {type(obj).__name__}")
    v = obj.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise PayloadError(
            PayloadErrorKind.WRONG_VERSION, f"v={v!r}, this reader speaks v={SCHEMA_VERSION}"
        )
    return raw, obj


def _validate(raw: bytes | str, model: type[M]) -> M:
    try:
        return model.model_validate_json(raw, strict=True)
    except ValidationError as e:
        first = e.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise PayloadError(
            PayloadErrorKind.INVALID,
            f"{model.TYPE}.{loc}: {first.get('msg', 'invalid')} ({e.error_count()} error(s))",
        ) from None


def decode(raw: bytes | bytearray | memoryview | str, model: type[M]) -> M:
    """Decode one payload of type ``model``; raises :class:`PayloadError`."""
    raw, obj = _envelope(raw)
    t = obj.get("type")
    if t != model.TYPE:
        raise PayloadError(PayloadErrorKind.WRONG_TYPE, f"type={t!r}, expected {model.TYPE!r}")
    return _validate(raw, model)


def decode_any(raw: bytes | bytearray | memoryview | str) -> BusMessage:
    """Decode a payload of any known type; raises :class:`PayloadError`."""
    raw, obj = _envelope(raw)
    t = obj.get("type")
    model = MESSAGE_TYPES.get(t) if isinstance(t, str) else None
    if model is None:
        raise PayloadError(PayloadErrorKind.WRONG_TYPE, f"unknown type {t!r}")
    return _validate(raw, model)
