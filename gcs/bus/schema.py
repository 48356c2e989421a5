"""Every bus payload, encoded and decoded here and nowhere else.

Payloads are UTF-8 JSON objects carrying ``"v": 1`` (the schema version) and ``"type"`` (the
message kind), so that any zenoh client in any language can read them. Frames and units: positions
m world ENU, velocities m/s world ENU, times s. ``sent_s`` is the publisher's wall clock (UNIX
time, s) at publication; ``stamp_s`` is the vehicle's own clock.

Both sides of the bus handle the in-process types: vehicle snapshots are
:class:`links.base.VehicleTelemetry`, the mission's status is
:class:`gcs.mission.status.MissionStatus`, events are :class:`links.base.LinkEvent` and
:class:`gcs.mission.status.MissionEvent`. Each wire model
converts from and back to its in-process type here (``VehicleState.from_telemetry`` /
``to_telemetry``, ``SwarmStatus.from_status`` / ``to_status``, ``EventKind.of_link`` /
``of_mission``), so that each mapping exists once.

Decoding is strict: JSON types must match (no ``"1.0"`` for a number, no ``1`` for a boolean),
numbers must be finite and inside generous physical bounds, identifiers must be valid key chunks.
Anything else raises :class:`PayloadError` with a :class:`PayloadErrorKind`, and receivers count
and drop it. Unknown extra fields are ignored, so a newer minor revision of version 1 that adds an
optional field stays readable; an incompatible change bumps ``v``.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Literal, NoReturn, TypeVar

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
from gcs.mission.status import MissionEvent, MissionStatus, Phase
from links.base import LandedState, LinkEvent, VehicleTelemetry

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MAX_SWARM_PAYLOAD_BYTES",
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
    "GoalReply",
    "LandRequest",
    "PayloadError",
    "PayloadErrorKind",
    "Setpoint",
    "ShardInfo",
    "SwarmStatus",
    "VehicleState",
    "decode",
    "decode_any",
    "encode",
]

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024  # larger payloads are refused before parsing
# ... except the swarm-wide messages: a 1000-vehicle swarm's status (allocation, slots, vehicle
# lists) is about 80 KiB of JSON. 1 MiB leaves room and still parses in milliseconds.
MAX_SWARM_PAYLOAD_BYTES = 1024 * 1024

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
# A distance to a surface: negative once a vehicle is past it (inside an obstacle, beyond a wall).
SignedMetres = Annotated[float, Field(allow_inf_nan=False, ge=-_MAX_COORD_M, le=_MAX_COORD_M)]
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
    MAX_BYTES: ClassVar[int] = MAX_PAYLOAD_BYTES  # refused before parsing beyond this

    v: Literal[1] = 1


class EventKind(str, enum.Enum):
    """What a :class:`BusEvent` reports: the operator's view of link and mission events.

    The wire keeps this short list rather than every in-process event: a link's events map one
    to one (:meth:`of_link`); of the mission's, the failsafes become ``failsafe`` and a vehicle
    leaving or rejoining the formation ``vehicle_lost`` / ``vehicle_back`` (:meth:`of_mission`);
    goals and land requests are in the status already and do not go out as events.
    """

    VEHICLE_SEEN = "vehicle_seen"
    VEHICLE_LOST = "vehicle_lost"
    VEHICLE_BACK = "vehicle_back"
    DUPLICATE_ID = "duplicate_id"
    VEHICLE_PLACED = "vehicle_placed"
    ORIGIN_CONFLICT = "origin_conflict"
    STATUSTEXT = "statustext"  # an autopilot's warning (its STATUSTEXT), for the operator
    AUTOPILOT_CHANGED = "autopilot_changed"
    FAILSAFE = "failsafe"
    LINK_UP = "link_up"
    LINK_DOWN = "link_down"
    # The link side's guard (gcs.bus.guard): what it refused or did on its own.
    STALE_SETPOINT = "stale_setpoint"
    PLANNER_SILENT = "planner_silent"
    IMPLAUSIBLE = "implausible"
    GEOFENCE = "geofence"
    # The planner side (gcs.bus.trust): states of a vehicle that contradict its bridge's stream.
    STATE_CONFLICT = "state_conflict"
    # The planner side (gcs.bus.shards): a link process whose telemetry falls behind.
    SHARD_BEHIND = "shard_behind"

    @classmethod
    def of_link(cls, event: LinkEvent) -> EventKind:
        """The wire kind of a link's event (``failsafe`` for one this table does not know)."""
        return _LINK_EVENTS.get(event, cls.FAILSAFE)

    @classmethod
    def of_mission(cls, event: MissionEvent) -> EventKind | None:
        """The wire kind of a mission event, or None for one that is not published."""
        if event.is_failsafe:
            return cls.FAILSAFE
        return _MISSION_EVENTS.get(event)


_LINK_EVENTS: dict[LinkEvent, EventKind] = {
    LinkEvent.VEHICLE_SEEN: EventKind.VEHICLE_SEEN,
    LinkEvent.VEHICLE_LOST: EventKind.VEHICLE_LOST,
    LinkEvent.VEHICLE_BACK: EventKind.VEHICLE_BACK,
    LinkEvent.DUPLICATE_ID: EventKind.DUPLICATE_ID,
    LinkEvent.VEHICLE_PLACED: EventKind.VEHICLE_PLACED,
    LinkEvent.ORIGIN_CONFLICT: EventKind.ORIGIN_CONFLICT,
    LinkEvent.STATUSTEXT: EventKind.STATUSTEXT,
    LinkEvent.AUTOPILOT_CHANGED: EventKind.AUTOPILOT_CHANGED,
}
# Mission events published besides the failsafes (MissionEvent.is_failsafe).
_MISSION_EVENTS: dict[MissionEvent, EventKind] = {
    MissionEvent.VEHICLE_LOST: EventKind.VEHICLE_LOST,
    MissionEvent.VEHICLE_BACK: EventKind.VEHICLE_BACK,
}


class CommandName(str, enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    START_VELOCITY_CONTROL = "start_velocity_control"
    HOLD = "hold"
    LAND = "land"
    EMERGENCY_STOP = "emergency_stop"
    # Not a command to the vehicle: the bridge answers with its link's diagnosis in ``detail``
    # (what it has and has not heard of the vehicle), for the planner's connect timeout.
    DIAGNOSE = "diagnose"


class CommandStatus(str, enum.Enum):
    OK = "ok"
    ERROR = "error"  # the vehicle (or link) refused; ``detail`` says what it answered
    TIMEOUT = "timeout"  # no answer from the vehicle in time
    REJECTED = "rejected"  # the request itself was malformed


class VehicleState(BusMessage):
    """``P/vehicle/<id>/state``: one :class:`links.base.VehicleTelemetry` snapshot on the wire.

    Every telemetry field is carried under its own name, except ``received_s``: each receiver
    stamps its own arrival time (:meth:`to_telemetry`). The bus adds ``seq`` (this vehicle's
    publications by its bridge), ``sent_s``, ``connected`` (the link's own view: heard within
    its link-loss timeout) and ``source`` (the bridge's name; a minor revision of version 1,
    "" from older bridges): the planner believes one bridge's numbered stream per vehicle
    (:mod:`gcs.bus.trust`). The field types below carry the wire's bounds; the conversions are
    derived from the telemetry type's fields, so a field added there is carried once it is
    declared here (a test checks that none is missing).
    """

    TYPE: ClassVar[str] = "vehicle_state"
    BUS_FIELDS: ClassVar[frozenset[str]] = frozenset(
        {"v", "type", "seq", "sent_s", "connected", "source"}
    )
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
    source: Name = ""

    @classmethod
    def from_telemetry(
        cls, t: VehicleTelemetry, *, seq: int, sent_s: float, connected: bool, source: str = ""
    ) -> VehicleState:
        """The wire form of ``t``; ``sent_s`` UNIX time, s; ``source`` the bridge's name.

        Raises pydantic's ValidationError if the snapshot holds non-finite or absurd values.
        """
        values = {name: getattr(t, name) for name in _CARRIED}
        for name, to_wire in _TO_WIRE.items():
            values[name] = to_wire(values[name])
        return cls(**values, seq=seq, sent_s=sent_s, connected=connected, source=source[:64])

    def to_telemetry(self, received_s: float) -> VehicleTelemetry:
        """The snapshot back; ``received_s``: the receiver's monotonic clock at arrival, s."""
        values = {name: getattr(self, name) for name in _CARRIED}
        for name, from_wire in _FROM_WIRE.items():
            values[name] = from_wire(values[name])
        return VehicleTelemetry(**values, received_s=received_s)


def _vec(v: np.ndarray | None) -> tuple[float, float, float] | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _array(v: tuple[float, float, float] | None) -> np.ndarray | None:
    return None if v is None else np.array(v, dtype=float)


def _name(v: object) -> str:
    return str(v)[:64]


# VehicleTelemetry fields that stay local: every receiver stamps its own arrival time.
_LOCAL_ONLY = frozenset({"received_s"})
_CARRIED = tuple(f.name for f in dataclasses.fields(VehicleTelemetry) if f.name not in _LOCAL_ONLY)
# Conversions where the in-process and the wire types differ (numpy arrays, numpy scalars,
# free-length names); every other field crosses as it is.
_TO_WIRE: dict[str, Callable[[Any], object]] = {
    "stamp_s": float,
    "position": _vec,
    "velocity": _vec,
    "armed": bool,
    "mode": _name,
    "link_quality": float,
    "autopilot": _name,
}
_FROM_WIRE: dict[str, Callable[[Any], object]] = {"position": _array, "velocity": _array}


class Setpoint(BusMessage):
    """``P/vehicle/<id>/setpoint``: velocity set point, m/s world ENU.

    ``sent_s`` is when it was computed (the planner's UNIX time); ``state_seq`` /
    ``state_stamp_s`` name the newest state sample of the vehicle the planner had then. The link
    side flies a set point only if the sample it names went out from that link at most
    ``max_age_s`` ago (:mod:`gcs.bus.guard`): a set point without ``state_seq`` is never flown.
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


Count = Annotated[int, Field(ge=0, le=1_000_000)]
Idents = Annotated[tuple[Ident, ...], Field(max_length=10_000)]


class ShardInfo(BaseModel):
    """One link process as the planner sees it (:meth:`gcs.bus.remote.BusFleet.shards`):
    ``vehicles`` its batches carry, ``heard`` (a batch lately), ``age_max_s`` the oldest
    telemetry of its vehicles, s (None before any)."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)
    vehicles: Count = 0
    heard: bool = False
    age_max_s: Seconds | None = None


class SwarmStatus(BusMessage):
    """``P/status`` and the reply of ``P/status/query``: a :class:`MissionStatus` on the wire.

    Field by field: ``phase`` is the :class:`~gcs.mission.status.Phase` value; ``goal`` m world
    ENU; ``allocation`` vehicle id -> formation slot index; ``formation_error_m``,
    ``min_separation_m`` (now) and ``lowest_separation_m`` (over the run) m, None before they can
    be computed; ``vehicles_connected`` / ``vehicles_active`` (flying in the formation) /
    ``vehicles_lost``; ``detail`` is the status message; ``sent_s`` UNIX time, s.
    ``goal_source`` is "" for a goal of the mission file, else the live goal's sender.
    ``obstacle_distance_m`` / ``wall_distance_m`` (now) and their ``lowest_`` (over the run), m,
    are the nearest obstacle surface and room face over the vehicles; ``slots`` vehicle id ->
    the position of the slot it steers towards, m world ENU.
    ``shards`` link name -> :class:`ShardInfo` (the planner's link processes).
    ``goals_total``, ``vehicles_active``, ``lowest_separation_m``, ``goal_source``, the obstacle
    and wall distances, ``slots`` and ``shards`` were added in minor revisions of version 1:
    older publishers leave them out.
    """

    TYPE: ClassVar[str] = "swarm_status"
    MAX_BYTES: ClassVar[int] = MAX_SWARM_PAYLOAD_BYTES
    type: Literal["swarm_status"] = "swarm_status"
    mission: Name = ""
    phase: Name
    goal: Position | None = None
    goal_index: Count | None = None
    goals_total: Count | None = None
    allocation: Annotated[
        dict[Ident, Annotated[int, Field(ge=0, le=100_000)]], Field(max_length=10_000)
    ] = Field(default_factory=dict)
    formation_error_m: Metres | None = None
    min_separation_m: Metres | None = None
    lowest_separation_m: Metres | None = None
    obstacle_distance_m: SignedMetres | None = None
    lowest_obstacle_distance_m: SignedMetres | None = None
    wall_distance_m: SignedMetres | None = None
    lowest_wall_distance_m: SignedMetres | None = None
    slots: Annotated[dict[Ident, Position], Field(max_length=10_000)] = Field(
        default_factory=dict)
    vehicles_connected: Idents = ()
    vehicles_active: Idents = ()
    vehicles_lost: Idents = ()
    detail: Text = ""
    goal_source: Name = ""
    shards: Annotated[dict[Ident, ShardInfo], Field(max_length=10_000)] = Field(
        default_factory=dict)
    sent_s: Seconds

    @classmethod
    def from_status(cls, status: MissionStatus, sent_s: float,
                    shards: dict[str, Any] | None = None) -> SwarmStatus:
        """The wire form of ``status``, sent at ``sent_s`` (UNIX time, s).

        Non-finite distances become None (unknown); the message is cut to 1024 characters.
        Raises pydantic's ValidationError for values the wire cannot carry (an absurd goal, an
        invalid vehicle id).
        """
        return cls(
            mission=status.mission[:64],
            phase=Phase(status.phase).value,
            goal=None if status.goal is None else tuple(status.goal),
            goal_index=status.goal_index,
            goals_total=status.goals_total,
            allocation=dict(status.allocation),
            formation_error_m=_metres(status.formation_error_m),
            min_separation_m=_metres(status.min_separation_m),
            lowest_separation_m=_metres(status.lowest_separation_m),
            obstacle_distance_m=_metres(status.obstacle_distance_m),
            lowest_obstacle_distance_m=_metres(status.lowest_obstacle_distance_m),
            wall_distance_m=_metres(status.wall_distance_m),
            lowest_wall_distance_m=_metres(status.lowest_wall_distance_m),
            slots=dict(status.slots),  # (x, y, z) each, checked as Position by the model
            vehicles_connected=tuple(status.connected),
            vehicles_active=tuple(status.active),
            vehicles_lost=tuple(status.lost),
            detail=status.message[:1024],
            goal_source=status.goal_source[:64],
            shards={k: ShardInfo(**v) for k, v in (shards or {}).items()},
            sent_s=sent_s,
        )

    def to_status(self) -> MissionStatus:
        """The status back, as the rest of the service handles it.

        Fields an older publisher left out take the :class:`MissionStatus` defaults. Raises
        :class:`PayloadError` (``invalid``) for a phase this reader does not know.
        """
        try:
            phase = Phase(self.phase)
        except ValueError:
            raise PayloadError(
                PayloadErrorKind.INVALID, f"{self.TYPE}.phase: unknown phase {self.phase!r}"
            ) from None
        return MissionStatus(
            mission=self.mission,
            phase=phase,
            goal_index=self.goal_index or 0,
            goals_total=self.goals_total or 0,
            goal=self.goal,
            connected=self.vehicles_connected,
            active=self.vehicles_active,
            lost=self.vehicles_lost,
            formation_error_m=self.formation_error_m,
            min_separation_m=self.min_separation_m,
            lowest_separation_m=self.lowest_separation_m,
            obstacle_distance_m=self.obstacle_distance_m,
            lowest_obstacle_distance_m=self.lowest_obstacle_distance_m,
            wall_distance_m=self.wall_distance_m,
            lowest_wall_distance_m=self.lowest_wall_distance_m,
            allocation=dict(self.allocation),
            slots=dict(self.slots),
            message=self.detail,
            goal_source=self.goal_source,
        )


def _metres(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


class Goal(BusMessage):
    """``P/goal``: a new live goal, m world ENU, as the payload of a query (acknowledged by a
    :class:`GoalReply`) or of a put (not acknowledged). ``source`` is the sender's name
    (``gcs goal --sender``, default ``user@host``), recorded by the planner."""

    TYPE: ClassVar[str] = "goal"
    type: Literal["goal"] = "goal"
    position: Position
    sent_s: Seconds
    source: Name = ""


class GoalReply(BusMessage):
    """The planner's answer to a ``P/goal`` query: the goal ``accepted`` (flown from the next
    control step) or refused, and why (``reason``, one line: the check of a mission goal it
    failed). ``position`` and ``source`` repeat the goal; ``received_s`` is the planner's UNIX
    time when it decided."""

    TYPE: ClassVar[str] = "goal_reply"
    type: Literal["goal_reply"] = "goal_reply"
    accepted: bool
    reason: Text = ""
    position: Position
    source: Name = ""
    received_s: Seconds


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
        GoalReply,
        LandRequest,
        BusEvent,
    )
}

M = TypeVar("M", bound=BusMessage)


def encode(msg: BusMessage) -> bytes:
    """The UTF-8 JSON payload of ``msg`` (every field, nulls included)."""
    return msg.model_dump_json().encode()


def _reject_constant(name: str) -> NoReturn:
    raise ValueError(f"non-finite number {name} is not allowed")


def _envelope(raw: bytes | bytearray | memoryview | str,
              limit: int = MAX_PAYLOAD_BYTES) -> tuple[bytes | str, dict[str, Any]]:
    if isinstance(raw, memoryview | bytearray):
        raw = bytes(raw)
    if len(raw) > limit:
        raise PayloadError(PayloadErrorKind.TOO_LARGE, f"{len(raw)} bytes > {limit}")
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
    raw, obj = _envelope(raw, model.MAX_BYTES)
    t = obj.get("type")
    if t != model.TYPE:
        raise PayloadError(PayloadErrorKind.WRONG_TYPE, f"type={t!r}, expected {model.TYPE!r}")
    return _validate(raw, model)


def decode_any(raw: bytes | bytearray | memoryview | str) -> BusMessage:
    """Decode a payload of any known type; raises :class:`PayloadError`."""
    raw, obj = _envelope(raw, MAX_SWARM_PAYLOAD_BYTES)
    t = obj.get("type")
    model = MESSAGE_TYPES.get(t) if isinstance(t, str) else None
    if model is None:
        raise PayloadError(PayloadErrorKind.WRONG_TYPE, f"unknown type {t!r}")
    if len(raw) > model.MAX_BYTES:
        raise PayloadError(PayloadErrorKind.TOO_LARGE, f"{len(raw)} bytes > {model.MAX_BYTES}")
    return _validate(raw, model)
