"""What one MAVLink vehicle last reported, decoded into the planning frame (world ENU, m, m/s, s).

Pure: each decoder takes a payload and its receive time ``now`` (s, the link's clock) and returns
whether the vehicle's snapshot changed; nothing here reads a clock or does I/O. The link core
(:mod:`links.mavlink.core`) routes each accepted frame of the vehicle's autopilot to one of them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

import numpy as np

from links.base import LandedState, VehicleTelemetry
from links.mavlink.autopilots import AutopilotStrategy, strategy_for
from links.mavlink.coordinates import LocalFrame
from links.mavlink.messages import Inbound, mavlink

__all__ = ["INBOUND_IDS", "Decoder", "RateMeter", "TelemetryState"]

Decoder = Callable[[bytes, float], bool]  # (payload, receive time s) -> snapshot changed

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
)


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
        self._counts[b % self._n] += 1

    def rate(self, now: float) -> float | None:
        """Rate over the completed buckets of the last second, Hz (None until one completed)."""
        if self._first is None or self._current is None:
            return None
        b = int(now // self.BUCKET_S)
        start = max(self._first + 1, b - self.WINDOW)
        if b <= start:
            return None
        cur = self._current
        total = 0
        for k in range(start, b):
            if cur - self._n < k <= cur:
                total += self._counts[k % self._n]
        return total / ((b - start) * self.BUCKET_S)


class TelemetryState:
    """The newest values one vehicle reported, in the planning frame.

    Args:
        vehicle_id: the mission's id.
        frame: the vehicle's local NED frame placed in the world.
        inbound: decoders by message id (shared by the link's vehicles).
        offboard_lead_s: passed to the PX4 strategy (zero-velocity streaming before OFFBOARD).
    """

    def __init__(
        self,
        vehicle_id: str,
        frame: LocalFrame,
        inbound: Mapping[int, Inbound],
        offboard_lead_s: float,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.frame = frame
        self._in = inbound
        self._offboard_lead_s = offboard_lead_s
        self.strategy: AutopilotStrategy | None = None
        self._autopilot_id: int | None = None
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
        }

    def snapshot(self, link_quality: float) -> VehicleTelemetry:
        return VehicleTelemetry(
            vehicle_id=self.vehicle_id,
            stamp_s=self.stamp_s,
            received_s=self.received_s,
            position=self.position,
            velocity=self.velocity,
            battery_v=self.battery_v,
            battery_remaining=self.battery_remaining,
            armed=self.armed,
            mode=self.mode,
            landed=self.landed,
            link_quality=link_quality,
            autopilot=self.strategy.name if self.strategy else "unknown",
        )

    def on_heartbeat(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_HEARTBEAT]
        v = spec.decode(payload)
        s = spec.slots
        autopilot = v[s["autopilot"]]
        strategy = self.strategy
        if autopilot != self._autopilot_id or strategy is None:
            self._autopilot_id = autopilot
            strategy = self.strategy = strategy_for(autopilot, self._offboard_lead_s)
        base_mode = v[s["base_mode"]]
        self.armed = bool(base_mode & MSG.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = strategy.mode_name(base_mode, v[s["custom_mode"]])
        return True

    def on_local_position(self, payload: bytes, now: float) -> bool:
        if len(payload) < 28:
            payload = payload + bytes(28 - len(payload))
        # Wire order of LOCAL_POSITION_NED (checked against pymavlink in the tests).
        t_ms, x, y, z, vx, vy, vz = self._lpn.unpack_from(payload)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return False
        self.position = self.frame.position_to_world(x, y, z)
        if math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz):
            self.velocity = self.frame.velocity_to_world(vx, vy, vz)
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
        self.battery_v = mv / 1000.0 if mv != 0xFFFF else None
        self.battery_remaining = remaining / 100.0 if 0 <= remaining <= 100 else None
        return True

    def on_battery_status(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_BATTERY_STATUS]
        v = spec.decode(payload)
        s = spec.slots
        if v[s["id"]] != 0:
            return False  # only the main battery
        cells = [c for c in v[s["voltages"] : s["voltages"] + 10] if c != 0xFFFF]
        cells += [c for c in v[s["voltages_ext"] : s["voltages_ext"] + 4] if c not in (0, 1)]
        if cells:
            self.battery_v = sum(cells) / 1000.0
        remaining = v[s["battery_remaining"]]
        if 0 <= remaining <= 100:
            self.battery_remaining = remaining / 100.0
        return True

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
        self.home_amsl_m = spec.decode(payload)[spec.slots["altitude"]] / 1000.0
        return False

    def on_statustext(self, payload: bytes, now: float) -> bool:
        spec = self._in[MSG.MAVLINK_MSG_ID_STATUSTEXT]
        v = spec.decode(payload)
        text = v[spec.slots["text"]].split(b"\0", 1)[0].decode("utf-8", "replace")
        log.info("%s says (severity %d): %s", self.vehicle_id, v[spec.slots["severity"]], text)
        return False
