"""What one MAVLink vehicle last reported, decoded into the planning frame (world ENU, m, m/s, s).

Pure: each decoder takes a payload and its receive time ``now`` (s, the link's clock) and returns
whether the vehicle's snapshot changed; nothing here reads a clock or does I/O. The link core
(:mod:`links.mavlink.core`) routes each accepted frame of the vehicle's autopilot to one of them.

Placement in the world (:mod:`links.mavlink.worldframe`). The vehicle's local origin is reported
to the process's :class:`~links.mavlink.worldframe.WorldFrame`: GPS_GLOBAL_ORIGIN (msg 49,
degE7 and mm AMSL) is preferred; the origin derived from HOME_POSITION (home's geodetic position
minus home's local x, y, z) is used only when no GPS_GLOBAL_ORIGIN arrived within
:data:`HOME_FALLBACK_S` (2 s) of the first HOME_POSITION (PX4 streams both; ArduPilot answers a
request for each, not always in order), and never once a GPS_GLOBAL_ORIGIN was heard. Until the
world frame places the vehicle its position is None (velocities are published: they do not
depend on the origin). A (0, 0) latitude/longitude is "not set" and ignored.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Callable, Mapping

import numpy as np

from links.base import LandedState, LinkEvent, VehicleTelemetry
from links.mavlink.autopilots import AutopilotStrategy
from links.mavlink.coordinates import Geodetic, LocalFrame, enu_of, geodetic_of
from links.mavlink.identity import AutopilotIdentity
from links.mavlink.messages import Inbound, mavlink
from links.mavlink.refusals import StatusTexts
from links.mavlink.worldframe import WorldFrame

__all__ = ["HOME_FALLBACK_S", "INBOUND_IDS", "Decoder", "RateMeter", "TelemetryState"]

Decoder = Callable[[bytes, float], bool]  # (payload, receive time s) -> snapshot changed
_array = np.array
_new = object.__new__
_TELEMETRY_FIELDS = (
    "vehicle_id", "stamp_s", "received_s", "position", "velocity", "battery_v",
    "battery_remaining", "armed", "mode", "landed", "link_quality", "autopilot",
)


@functools.cache
def _plain_telemetry() -> bool:
    """Whether :class:`VehicleTelemetry` is still a plain dataclass of exactly these fields
    (no slots, no __post_init__): then a snapshot may be built by filling its __dict__."""
    names = tuple(f.name for f in dataclasses.fields(VehicleTelemetry))
    return (
        names == _TELEMETRY_FIELDS
        and "__slots__" not in VehicleTelemetry.__dict__
        and not hasattr(VehicleTelemetry, "__post_init__")
    )

log = logging.getLogger(__name__)

MSG = mavlink
_LANDED = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: LandedState.UNKNOWN,
    mavlink.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    mavlink.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    mavlink.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKING_OFF,
    mavlink.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
# Every message id the link decodes (telemetry below, plus COMMAND_ACK for the commands).
INBOUND_IDS = (
    mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    mavlink.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
)
# How long after the first HOME_POSITION a GPS_GLOBAL_ORIGIN may still come first, s: PX4
# streams it (about 1 Hz), ArduPilot answers REQUEST_MESSAGE within a few hundred ms.
HOME_FALLBACK_S = 2.0


class RateMeter:
    """Messages per second over the last second, in 0.25 s buckets (O(1) per message).

    Only completed buckets count (the current one is still filling), and the bucket in which
    the first message arrived is skipped (it was only partly observed).
    """

    BUCKET_S = 0.25
    WINDOW = 4  # completed buckets per window: 1 s

    def __init__(self) -> None:
        self._n = self.WINDOW + 1
        self._counts = [0] * self._n
        self._current: int | None = None
        self._first: int | None = None
        # The rate changes only when a bucket completes: cached for the bucket it was asked in.
        self._cached_b: int | None = None
        self._cached: float | None = None

    def add(self, now: float) -> None:
        b = int(now // self.BUCKET_S)
        cur = self._current
        if b != cur:
            if cur is None:
                self._first = b
            elif b > cur:
                for k in range(cur + 1, min(b, cur + self._n) + 1):
                    self._counts[k % self._n] = 0
            else:
                return  # the clock went backwards: ignore the sample
            self._current = b
        if b != self._cached_b:
            self._cached_b = None  # (only a sample in the asked bucket leaves the rate as it is)
        self._counts[b % self._n] += 1

    def rate(self, now: float) -> float | None:
        """Rate over the completed buckets of the last second, Hz (None until one completed)."""
        if self._first is None or self._current is None:
            return None
        b = int(now // self.BUCKET_S)
        if b == self._cached_b:
            return self._cached
        start = max(self._first + 1, b - self.WINDOW)
        if b <= start:
            return None
        cur = self._current
        total = 0
        for k in range(start, b):
            if cur - self._n < k <= cur:
                total += self._counts[k % self._n]
        rate = total / ((b - start) * self.BUCKET_S)
        if b > cur:  # every bucket counted is complete: nothing can change this value
            self._cached_b, self._cached = b, rate
        return rate


class TelemetryState:
    """The newest values one vehicle reported, in the planning frame.

    Args:
        vehicle_id: the mission's id.
        world: the process's world frame, which places the vehicle's local origin.
        inbound: decoders by message id (shared by the link's vehicles).
        offboard_lead_s: passed to the PX4 strategy (zero-velocity streaming before OFFBOARD).

    Attributes:
        frame: the vehicle's local NED frame in the world; its origin is meaningful only once
            ``placed`` (velocities, which need no origin, use it before).
        notices: link events that arose while decoding (placement, an origin conflict), taken
            by the core after each message.
    """

    def __init__(
        self,
        vehicle_id: str,
        world: WorldFrame,
        inbound: Mapping[int, Inbound],
        offboard_lead_s: float,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.world = world
        self.frame = LocalFrame()
        self._origin: tuple[float, ...] = (0.0, 0.0, 0.0)  # frame.origin_enu as floats, m
        self.placed = False
        self.notices: list[tuple[LinkEvent, str]] = []
        self.origin_source: str | None = None  # what the world frame was told, for diagnosis
        self._gps_origin_seen = False
        self._home_origin: Geodetic | None = None  # derived from the newest HOME_POSITION
        self._first_home_s: float | None = None
        self._home_pending = False  # a HOME_POSITION origin not yet told to the world frame
        self._home_reported = False
        # The last HOME_POSITION / GPS_GLOBAL_ORIGIN payload and what it gave (both are
        # streamed unchanged: decoded and converted once).
        self._home_key: tuple | None = None
        self._gps_key: tuple | None = None
        self._gps_origin: Geodetic | None = None
        self._in = inbound
        self._offboard_lead_s = offboard_lead_s
        self.strategy: AutopilotStrategy | None = None
        self.identity = AutopilotIdentity(vehicle_id, offboard_lead_s)
        self.heartbeat_s = -math.inf  # when the autopilot's own HEARTBEAT last arrived, s
        # SYS_STATUS pre-arm check: None while not reported (absent or not enabled), else
        # whether it passes; and when SYS_STATUS last arrived, s.
        self.prearm_ok: bool | None = None
        self.sys_status_s = -math.inf
        self.texts = StatusTexts()  # STATUSTEXTs of severity WARNING or worse
        self.stamp_s = 0.0
        self.received_s = 0.0
        self.position: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        self.battery_v: float | None = None
        self.battery_remaining: float | None = None
        self.armed = False
        self.mode = "UNKNOWN"
        self.landed = LandedState.UNKNOWN
        self.home_amsl_m: float | None = None
        self.position_rate = RateMeter()
        self._lpn = inbound[MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED].unpacker

    def decoders(self) -> dict[int, Decoder]:
        """Message id -> ``decoder(payload, now) -> changed``."""
        return {
            MSG.MAVLINK_MSG_ID_HEARTBEAT: self.on_heartbeat,
            MSG.MAVLINK_MSG_ID_SYS_STATUS: self.on_sys_status,
            MSG.MAVLINK_MSG_ID_BATTERY_STATUS: self.on_battery_status,
            MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.on_local_position,
            MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.on_extended_sys_state,
            MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.on_global_position,
            MSG.MAVLINK_MSG_ID_HOME_POSITION: self.on_home_position,
            MSG.MAVLINK_MSG_ID_STATUSTEXT: self.on_statustext,
            MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.on_gps_global_origin,
        }

    def snapshot(self, link_quality: float) -> VehicleTelemetry:
        fields = {
            "vehicle_id": self.vehicle_id,
            "stamp_s": self.stamp_s,
            "received_s": self.received_s,
            "position": self.position,
            "velocity": self.velocity,
            "battery_v": self.battery_v,
            "battery_remaining": self.battery_remaining,
            "armed": self.armed,
            "mode": self.mode,
            "landed": self.landed,
            "link_quality": link_quality,
            "autopilot": self.strategy.name if self.strategy else "unknown",
        }
        if not _plain_telemetry():
            return VehicleTelemetry(**fields)
        # The frozen dataclass's __init__ sets each field through object.__setattr__ (about
        # 10 us); a snapshot is built per position sample of every vehicle, so its __dict__
        # is filled at once instead: the same object (fields, eq, hash, repr; the tests check).
        snap = _new(VehicleTelemetry)
        snap.__dict__.update(fields)
        return snap

    def on_heartbeat(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_HEARTBEAT]
        v = spec.decode(payload)
        s = spec.slots
        base_mode = v[s["base_mode"]]
        armed = bool(base_mode & MSG.MAV_MODE_FLAG_SAFETY_ARMED)
        # Only the autopilot's own identity counts (links.mavlink.identity): another voice
        # under the vehicle's ids never switches the strategy, nor the mode or armed state.
        own, change = self.identity.observe(v[s["autopilot"]], armed, now)
        if change:
            self.notices.append((LinkEvent.AUTOPILOT_CHANGED, change))
        strategy = self.identity.strategy
        if not own or strategy is None:
            return False
        mode = strategy.mode_name(base_mode, v[s["custom_mode"]])
        changed = strategy is not self.strategy or armed != self.armed or mode != self.mode
        self.strategy = strategy
        self.heartbeat_s = now
        self.armed = armed
        self.mode = mode
        return changed

    def on_local_position(self, payload: bytes, now: float) -> bool:
        if len(payload) < 28:
            payload = payload + bytes(28 - len(payload))
        # Wire order of LOCAL_POSITION_NED (checked against pymavlink in the tests).
        t_ms, x, y, z, vx, vy, vz = self._lpn.unpack_from(payload)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return False
        if not self.placed:
            self._try_place(now, (y, x, -z))
        if self.placed:
            ox, oy, oz = self._origin  # (NED -> ENU here, as LocalFrame.position_to_world)
            self.position = _array((ox + y, oy + x, oz - z))
        else:
            self.position = None
        if math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz):
            self.velocity = _array((vy, vx, -vz))  # as LocalFrame.velocity_to_world
        else:
            self.velocity = None
        self.stamp_s = t_ms * 1e-3
        self.received_s = now
        self.position_rate.add(now)
        return True

    def on_sys_status(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_SYS_STATUS]
        v = spec.decode(payload)
        mv = v[spec.slots["voltage_battery"]]
        remaining = v[spec.slots["battery_remaining"]]
        before = (self.battery_v, self.battery_remaining)
        self.battery_v = mv / 1000.0 if mv != 0xFFFF else None
        self.battery_remaining = remaining / 100.0 if 0 <= remaining <= 100 else None
        prearm = MSG.MAV_SYS_STATUS_PREARM_CHECK
        present = v[spec.slots["onboard_control_sensors_present"]]
        enabled = v[spec.slots["onboard_control_sensors_enabled"]]
        if present & enabled & prearm:
            self.prearm_ok = bool(v[spec.slots["onboard_control_sensors_health"]] & prearm)
        else:
            self.prearm_ok = None
        self.sys_status_s = now
        return (self.battery_v, self.battery_remaining) != before

    def on_battery_status(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_BATTERY_STATUS]
        v = spec.decode(payload)
        s = spec.slots
        if v[s["id"]] != 0:
            return False  # only the main battery
        before = (self.battery_v, self.battery_remaining)
        cells = [c for c in v[s["voltages"] : s["voltages"] + 10] if c != 0xFFFF]
        cells += [c for c in v[s["voltages_ext"] : s["voltages_ext"] + 4] if c not in (0, 1)]
        if cells:
            self.battery_v = sum(cells) / 1000.0
        remaining = v[s["battery_remaining"]]
        if 0 <= remaining <= 100:
            self.battery_remaining = remaining / 100.0
        return (self.battery_v, self.battery_remaining) != before

    def on_extended_sys_state(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE]
        landed = _LANDED.get(spec.decode(payload)[spec.slots["landed_state"]], LandedState.UNKNOWN)
        if landed == self.landed:
            return False
        self.landed = landed
        return True

    def on_global_position(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        v = spec.decode(payload)
        self.home_amsl_m = (v[spec.slots["alt"]] - v[spec.slots["relative_alt"]]) / 1000.0
        return False

    def on_home_position(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_HOME_POSITION]
        v = spec.decode(payload)
        s = spec.slots
        self.home_amsl_m = v[s["altitude"]] / 1000.0
        lat, lon = v[s["latitude"]], v[s["longitude"]]
        x, y, z = v[s["x"]], v[s["y"]], v[s["z"]]
        key = (lat, lon, v[s["altitude"]], x, y, z)
        if key == self._home_key and self._home_origin is not None:
            # The same home again (it is streamed): the origin derived from it stands.
            self._home_pending = True
            self._home_fallback(now)
            return False
        if (lat, lon) == (0, 0) or not all(math.isfinite(c) for c in (x, y, z)):
            return False  # home not set, or not placeable in the local frame
        try:
            home = Geodetic.from_mavlink(lat, lon, v[s["altitude"]])
        except ValueError as e:
            log.warning("%s: HOME_POSITION ignored: %s", self.vehicle_id, e)
            return False
        # The origin is home minus home's local position (NED -> ENU), in home's tangent plane.
        olat, olon, oalt = geodetic_of(np.array((-y, -x, z)), home)
        self._home_origin = Geodetic(float(olat), float(olon), float(oalt))
        self._home_key = key
        if self._first_home_s is None:
            self._first_home_s = now
        self._home_pending = True
        self._home_fallback(now)
        return False

    def on_gps_global_origin(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN]
        v = spec.decode(payload)
        s = spec.slots
        if (v[s["latitude"]], v[s["longitude"]]) == (0, 0):
            return False  # origin not set yet
        key = (v[s["latitude"]], v[s["longitude"]], v[s["altitude"]])
        if key == self._gps_key and self._gps_origin is not None:
            self._report(self._gps_origin, "GPS_GLOBAL_ORIGIN")  # the same origin: streamed
            return False
        try:
            origin = Geodetic.from_mavlink(v[s["latitude"]], v[s["longitude"]], v[s["altitude"]])
        except ValueError as e:
            log.warning("%s: GPS_GLOBAL_ORIGIN ignored: %s", self.vehicle_id, e)
            return False
        self._gps_key, self._gps_origin = key, origin
        if not self._gps_origin_seen and self._home_reported and self._home_origin is not None:
            ho = self._home_origin
            moved = float(np.linalg.norm(enu_of(origin.lat_deg, origin.lon_deg, origin.alt_m, ho)))
            log.info(
                "%s: GPS_GLOBAL_ORIGIN arrived after the HOME_POSITION fallback (%.3f m apart)",
                self.vehicle_id,
                moved,
            )
        self._gps_origin_seen = True
        self._report(origin, "GPS_GLOBAL_ORIGIN")
        return False

    def _home_fallback(self, now: float) -> None:
        """Report the origin HOME_POSITION gives once GPS_GLOBAL_ORIGIN has had its chance."""
        if self._gps_origin_seen or not self._home_pending or self._home_origin is None:
            return
        if self._first_home_s is None or now - self._first_home_s < HOME_FALLBACK_S:
            return
        self._home_pending = False
        self._home_reported = True
        self._report(self._home_origin, "HOME_POSITION")

    def _report(self, origin: Geodetic, source: str) -> None:
        self.origin_source = source
        warning = self.world.report_origin(self.vehicle_id, origin)
        if warning is not None:
            detail = f"{source}: {warning}"
            log.warning("%s: %s", self.vehicle_id, detail)
            self.notices.append((LinkEvent.ORIGIN_CONFLICT, detail))

    def _try_place(self, now: float, local_enu: tuple[float, float, float]) -> None:
        """Tell the world frame the first local position, then take its placement if any."""
        self._home_fallback(now)
        world = self.world
        world.report_local_position(self.vehicle_id, local_enu)
        placed = world.placement(self.vehicle_id)
        if placed is None:
            return
        self.frame = LocalFrame(placed.origin_enu)
        self._origin = tuple(float(c) for c in self.frame.origin_enu)
        self.placed = True
        if placed.how:
            o = placed.origin_enu
            detail = (
                f"local origin at world ENU ({o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}) m: {placed.how}"
            )
            log.info("%s: %s", self.vehicle_id, detail)
            self.notices.append((LinkEvent.VEHICLE_PLACED, detail))

    def placement_problem(self) -> str | None:
        """Why the vehicle has no position in the world yet (None once it is placed)."""
        if self.placed:
            return None
        why = self.world.problem(self.vehicle_id)
        if why is None:
            return "placed in the world frame; waiting for a LOCAL_POSITION_NED"
        if not self._gps_origin_seen and not self._home_reported and self._first_home_s is not None:
            why += f" (HOME_POSITION heard: used if no GPS_GLOBAL_ORIGIN in {HOME_FALLBACK_S:g} s)"
        return why

    def on_statustext(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_STATUSTEXT]
        v = spec.decode(payload)
        s = spec.slots
        severity = v[s["severity"]]
        said = self.texts.receive(severity, v[s["text"]], v[s["id"]], now)
        if said is None:
            return False  # a chunk of a longer text, or empty
        log.info("%s says (severity %d): %s", self.vehicle_id, severity, said.text)
        if self.texts.announce(said):  # warnings and worse go to the display and the bus
            self.notices.append((LinkEvent.STATUSTEXT, f"{said.severity_name}: {said.text}"))
        return False
