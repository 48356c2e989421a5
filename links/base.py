"""The one vehicle interface every link implements (MAVLink, Crazyflie), and that the bus carries.

A *link* owns one transport endpoint (a UDP port, a serial line, a Crazyradio) and the vehicles
reached through it. The service (or the bus adapter that stands in for it) sees only
:class:`VehicleHandle` objects and :class:`VehicleTelemetry` snapshots, in the planning frame:
world ENU, metres, seconds. Frame and protocol conversion happen inside the link, once.

Telemetry is latest-value: a handle keeps the newest snapshot and hands it out on request; nothing
queues. Commands are coroutines that either return once the vehicle accepted them or raise
:class:`CommandError` saying what the vehicle answered.
"""

from __future__ import annotations

import abc
import contextlib
import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CommandError",
    "CommandTimeout",
    "LandedState",
    "Link",
    "LinkCounters",
    "LinkEvent",
    "LinkTarget",
    "VehicleHandle",
    "VehicleTelemetry",
]


class LandedState(str, enum.Enum):
    UNKNOWN = "unknown"
    ON_GROUND = "on_ground"
    TAKING_OFF = "taking_off"
    IN_AIR = "in_air"
    LANDING = "landing"


@dataclass(frozen=True)
class VehicleTelemetry:
    """A snapshot of one vehicle, planning frame.

    Attributes:
        vehicle_id: the mission's id of the vehicle.
        stamp_s: the vehicle's own timestamp of the position sample, s (its boot clock), or the
            receive time when the protocol carries none.
        received_s: local monotonic time at which the sample arrived, s.
        position: (3,) m, world ENU, or None before the first position sample.
        velocity: (3,) m/s, world ENU, or None when the vehicle reports none.
        battery_v: battery voltage, V (None if unknown).
        battery_remaining: 0..1 (None if unknown).
        armed: motors armed.
        mode: the autopilot's flight mode name ("OFFBOARD", "HOLD", "LAND", "GUIDED", ...).
        landed: landed state.
        link_quality: 0..1, share of expected packets received recently.
        autopilot: "px4", "ardupilot", "crazyflie", ...
    """

    vehicle_id: str
    stamp_s: float
    received_s: float
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    battery_v: float | None = None
    battery_remaining: float | None = None
    armed: bool = False
    mode: str = "UNKNOWN"
    landed: LandedState = LandedState.UNKNOWN
    link_quality: float = 1.0
    autopilot: str = "unknown"


@dataclass(frozen=True)
class LinkTarget:
    """One vehicle to reach through a link: the mission's id and, where the protocol has one,
    its address on the link (MAVLink system id; a Crazyflie's radio address is in the URI)."""

    vehicle_id: str
    system_id: int | None = None


class CommandError(Exception):
    """A vehicle refused a command, or the command could not be delivered.

    ``result`` is the vehicle's own answer (e.g. the MAV_RESULT name) or a short reason, with
    the autopilot's own words when it gave any (``reason``, also in ``result``: e.g.
    "MAV_RESULT_FAILED (autopilot: Arm: Battery 1 below minimum arming voltage)").
    """

    def __init__(self, vehicle_id: str, command: str, result: str, reason: str = "") -> None:
        super().__init__(f"vehicle {vehicle_id}: {command} failed: {result}")
        self.vehicle_id = vehicle_id
        self.command = command
        self.result = result
        self.reason = reason


class CommandTimeout(CommandError):
    """No answer after every retry."""


class LinkEvent(str, enum.Enum):
    VEHICLE_SEEN = "vehicle_seen"  # first message from a vehicle
    VEHICLE_LOST = "vehicle_lost"  # silent for longer than the link-loss timeout
    VEHICLE_BACK = "vehicle_back"  # heard again after being lost
    DUPLICATE_ID = "duplicate_id"  # two sources claim the same vehicle id / system id
    VEHICLE_PLACED = "vehicle_placed"  # its local origin was placed in the world frame
    ORIGIN_CONFLICT = "origin_conflict"  # a re-reported origin moved; not applied
    STATUSTEXT = "statustext"  # the autopilot said something of severity WARNING or worse
    AUTOPILOT_CHANGED = "autopilot_changed"  # the vehicle's autopilot identity changed


@dataclass
class LinkCounters:
    """What a link counted since it started (for status displays and tests)."""

    bytes_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_crc: int = 0
    bad_frames: int = 0  # garbage, truncated, unknown message ids
    dropped_unknown_source: int = 0
    duplicate_ids: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class VehicleHandle(abc.ABC):
    """One vehicle, as the service sees it. Implemented per protocol."""

    vehicle_id: str

    @abc.abstractmethod
    def telemetry(self) -> VehicleTelemetry | None:
        """The newest snapshot, or None before the vehicle was heard."""

    @abc.abstractmethod
    def connected(self) -> bool:
        """Heard within the link-loss timeout."""

    @abc.abstractmethod
    async def arm(self) -> None: ...

    @abc.abstractmethod
    async def disarm(self) -> None: ...

    @abc.abstractmethod
    async def takeoff(self, altitude_m: float) -> None:
        """Climb to ``altitude_m`` metres above the take-off point and hold there."""

    @abc.abstractmethod
    async def start_velocity_control(self) -> None:
        """Enter the mode that follows streamed velocity set points (PX4 OFFBOARD, AP GUIDED)."""

    @abc.abstractmethod
    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        """Stream one velocity set point, (3,) m/s world ENU. Never blocks, never raises."""

    @abc.abstractmethod
    async def hold(self) -> None:
        """Stop and hover in place."""

    @abc.abstractmethod
    async def land(self) -> None: ...

    @abc.abstractmethod
    async def emergency_stop(self) -> None:
        """Motors off now (the vehicle falls)."""

    def diagnosis(self) -> str:
        """What keeps the vehicle from being ready to fly, in one line for a connect timeout
        (nothing heard where, no position yet, autopilot not recognised, not placed...); ""
        when nothing is missing or the link cannot tell."""
        return ""

    async def explain(self) -> str:
        """:meth:`diagnosis`, from wherever it is known: a handle across the bus asks the link's
        own bridge (bytes heard, addresses), which a local handle knows itself."""
        return self.diagnosis()


StateCallback = Callable[[VehicleTelemetry], None]
EventCallback = Callable[[str, LinkEvent, str], None]  # (vehicle_id, event, detail)


class Link(abc.ABC):
    """A transport endpoint and the vehicles behind it."""

    uri: str

    def __init__(self) -> None:
        self._state_callbacks: list[StateCallback] = []
        self._event_callbacks: list[EventCallback] = []

    def on_state(self, callback: StateCallback) -> None:
        """Call ``callback`` with every new telemetry snapshot (on the event loop's thread)."""
        self._state_callbacks.append(callback)

    def on_event(self, callback: EventCallback) -> None:
        self._event_callbacks.append(callback)

    def _emit_state(self, snapshot: VehicleTelemetry) -> None:
        for cb in self._state_callbacks:
            cb(snapshot)

    def _emit_event(self, vehicle_id: str, event: LinkEvent, detail: str = "") -> None:
        for cb in self._event_callbacks:
            cb(vehicle_id, event, detail)

    @abc.abstractmethod
    async def start(self) -> None:
        """Open the transport and begin reading (returns once it is open)."""

    @abc.abstractmethod
    async def close(self) -> None: ...

    @abc.abstractmethod
    def vehicles(self) -> dict[str, VehicleHandle]:
        """The vehicles this link serves, by mission id."""

    @abc.abstractmethod
    def counters(self) -> LinkCounters: ...

    def batched(self) -> contextlib.AbstractContextManager[None]:
        """A block whose sends (set points to many vehicles) may leave together at its end;
        a link that cannot gain from that sends at once (this default)."""
        return contextlib.nullcontext()
