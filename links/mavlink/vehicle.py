"""One MAVLink vehicle as the service sees it: telemetry in the planning frame, commands, and the
velocity set-point stream.

The link (:mod:`links.mavlink.link`) routes each accepted frame of this vehicle's autopilot to
one of the ``on_*`` decoders below (via :attr:`MavlinkVehicle.dispatch`) and drives the timers
(:meth:`keepalive`, link-loss). Everything runs on the event loop's thread.

Set-point streaming, and why it is bounded:
    :meth:`set_velocity` sends SET_POSITION_TARGET_LOCAL_NED at once (lowest latency). Between
    calls, :meth:`keepalive` re-sends the last set point whenever none went out for one period
    of ``control_rate_hz`` (>= 5 Hz), so a planner running slower than the autopilot's offboard
    timeout, or a dropped datagram, does not throw the vehicle out of OFFBOARD. The re-sending
    stops ``setpoint_keepalive_s`` (1 s by default) after the caller's last set point: a planner
    that died must not be impersonated by the link forever; the autopilot's own offboard-loss
    failsafe (PX4 COM_OF_LOSS_T, ArduPilot GUIDED timeout) then takes over. Worst case from the
    planner's death to the failsafe: keep-alive window + the autopilot's timeout.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable

import numpy as np

from links.base import CommandError, LandedState, VehicleHandle, VehicleTelemetry
from links.mavlink.autopilots import AutopilotStrategy, UnsupportedOperation, strategy_for
from links.mavlink.commands import CommandChannel
from links.mavlink.frames import LocalFrame
from links.mavlink.messages import Encoder, Inbound, mavlink
from links.mavlink.options import MavlinkOptions

__all__ = ["MavlinkVehicle", "RateMeter"]

log = logging.getLogger(__name__)

MSG = mavlink
_LANDED = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: LandedState.UNKNOWN,
    mavlink.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    mavlink.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    mavlink.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKING_OFF,
    mavlink.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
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


class MavlinkVehicle(VehicleHandle):
    """A vehicle behind a MAVLink link, matched by system id.

    Args:
        vehicle_id: the mission's id.
        system_id: its MAVLink system id.
        options: the link's options.
        encoder: the link's packer (shared sequence numbers).
        send: ``send(vehicle, data)`` sends packed bytes to it; False when it has no address.
        inbound: decoders by message id (shared by the link's vehicles).
        clock: monotonic seconds.
        emit: called with each new snapshot, or None when nobody listens.
    """

    def __init__(
        self,
        vehicle_id: str,
        system_id: int,
        options: MavlinkOptions,
        encoder: Encoder,
        send: Callable[[MavlinkVehicle, bytes], bool],
        inbound: dict[int, Inbound],
        clock: Callable[[], float],
        emit: Callable[[VehicleTelemetry], None] | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.system_id = system_id
        self.options = options
        self.frame = LocalFrame(np.asarray(options.origins.get(vehicle_id, (0.0, 0.0, 0.0))))
        self._encoder = encoder
        self._send_raw = send
        self._clock = clock
        self.emit = emit
        self._t0 = clock()
        # Routing state (owned by the link): the source that is this vehicle's autopilot.
        self.owner_addr: object | None = None
        self.owner_comp: int | None = None
        self.rogues: set[tuple[object, int]] = set()
        self.last_heard = -math.inf
        self.lost = False
        # Telemetry.
        self.strategy: AutopilotStrategy | None = None
        self._autopilot_id: int | None = None
        self._stamp_s = 0.0
        self._received_s = 0.0
        self._position: np.ndarray | None = None
        self._velocity: np.ndarray | None = None
        self._battery_v: float | None = None
        self._battery_remaining: float | None = None
        self._armed = False
        self._mode = "UNKNOWN"
        self._landed = LandedState.UNKNOWN
        self._home_amsl: float | None = None
        self._snapshot: VehicleTelemetry | None = None
        self._snapshot_at = -math.inf
        self.position_rate = RateMeter()
        self.expected_position_hz = options.position_rate_hz
        self._peak_position_hz = 0.0
        # Set points: last local NED velocity, when the caller gave it, when it last went out.
        self._sp: tuple[float, float, float] | None = None
        self._sp_user_s = -math.inf
        self._sp_sent_s = -math.inf
        self._sp_forced = 0
        self.setpoints_sent = 0
        self.commands = CommandChannel(
            vehicle_id,
            self._send_command,
            options.command_timeout_s,
            options.command_retries,
            options.in_progress_timeout_s,
        )
        self._in = inbound
        self.dispatch: dict[int, Callable[[bytes, float], None]] = {
            MSG.MAVLINK_MSG_ID_HEARTBEAT: self.on_heartbeat,
            MSG.MAVLINK_MSG_ID_SYS_STATUS: self.on_sys_status,
            MSG.MAVLINK_MSG_ID_BATTERY_STATUS: self.on_battery_status,
            MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.on_local_position,
            MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.on_extended_sys_state,
            MSG.MAVLINK_MSG_ID_COMMAND_ACK: self.on_command_ack,
            MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.on_global_position,
            MSG.MAVLINK_MSG_ID_HOME_POSITION: self.on_home_position,
            MSG.MAVLINK_MSG_ID_STATUSTEXT: self.on_statustext,
        }
        self._lpn = inbound[MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED].unpacker

    # ---- telemetry -------------------------------------------------------------------------

    def _changed(self, now: float) -> None:
        self._snapshot = None
        if self.emit is not None:
            self.emit(self._build(now))

    def _build(self, now: float) -> VehicleTelemetry:
        snap = VehicleTelemetry(
            self.vehicle_id,
            self._stamp_s,
            self._received_s,
            self._position,
            self._velocity,
            self._battery_v,
            self._battery_remaining,
            self._armed,
            self._mode,
            self._landed,
            self.link_quality(now),
            self.strategy.name if self.strategy else "unknown",
        )
        self._snapshot = snap
        self._snapshot_at = now
        return snap

    def telemetry(self) -> VehicleTelemetry | None:
        if self.owner_addr is None:
            return None
        now = self._clock()
        snap = self._snapshot
        if snap is None or now - self._snapshot_at > RateMeter.BUCKET_S:
            snap = self._build(now)
        return snap

    def connected(self) -> bool:
        return (
            self.owner_addr is not None
            and self._clock() - self.last_heard <= self.options.link_loss_timeout_s
        )

    def link_quality(self, now: float) -> float:
        """Share of the expected LOCAL_POSITION_NED samples that arrived in the last second."""
        rate = self.position_rate.rate(now)
        if rate is None:
            return 1.0 if now - self.last_heard <= self.options.link_loss_timeout_s else 0.0
        if rate > self._peak_position_hz:
            self._peak_position_hz = rate
        expected = self.expected_position_hz or max(self._peak_position_hz, 1.0)
        return min(1.0, rate / expected)

    @property
    def home_amsl_m(self) -> float | None:
        return self._home_amsl

    def on_heartbeat(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_HEARTBEAT]
        v = spec.decode(payload)
        s = spec.slots
        autopilot = v[s["autopilot"]]
        if autopilot != self._autopilot_id:
            self._autopilot_id = autopilot
            self.strategy = strategy_for(autopilot, self.options.offboard_lead_s)
        base_mode = v[s["base_mode"]]
        self._armed = bool(base_mode & MSG.MAV_MODE_FLAG_SAFETY_ARMED)
        self._mode = self.strategy.mode_name(base_mode, v[s["custom_mode"]])
        self._changed(now)

    def on_local_position(self, payload: bytes, now: float) -> None:
        if len(payload) < 28:
            payload = payload + bytes(28 - len(payload))
        # Wire order of LOCAL_POSITION_NED (checked against pymavlink in the tests).
        t_ms, x, y, z, vx, vy, vz = self._lpn.unpack_from(payload)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return
        self._position = self.frame.position_to_world(x, y, z)
        if math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz):
            self._velocity = self.frame.velocity_to_world(vx, vy, vz)
        else:
            self._velocity = None
        self._stamp_s = t_ms * 1e-3
        self._received_s = now
        self.position_rate.add(now)
        self._changed(now)

    def on_sys_status(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_SYS_STATUS]
        v = spec.decode(payload)
        mv = v[spec.slots["voltage_battery"]]
        remaining = v[spec.slots["battery_remaining"]]
        self._battery_v = mv / 1000.0 if mv != 0xFFFF else None
        self._battery_remaining = remaining / 100.0 if 0 <= remaining <= 100 else None
        self._changed(now)

    def on_battery_status(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_BATTERY_STATUS]
        v = spec.decode(payload)
        s = spec.slots
        if v[s["id"]] != 0:
            return  # only the main battery
        cells = [c for c in v[s["voltages"] : s["voltages"] + 10] if c != 0xFFFF]
        cells += [c for c in v[s["voltages_ext"] : s["voltages_ext"] + 4] if c not in (0, 1)]
        if cells:
            self._battery_v = sum(cells) / 1000.0
        remaining = v[s["battery_remaining"]]
        if 0 <= remaining <= 100:
            self._battery_remaining = remaining / 100.0
        self._changed(now)

    def on_extended_sys_state(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE]
        landed = _LANDED.get(spec.decode(payload)[spec.slots["landed_state"]], LandedState.UNKNOWN)
        if landed != self._landed:
            self._landed = landed
            self._changed(now)

    def on_global_position(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        v = spec.decode(payload)
        self._home_amsl = (v[spec.slots["alt"]] - v[spec.slots["relative_alt"]]) / 1000.0

    def on_home_position(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_HOME_POSITION]
        self._home_amsl = spec.decode(payload)[spec.slots["altitude"]] / 1000.0

    def on_command_ack(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_COMMAND_ACK]
        v = spec.decode(payload)
        s = spec.slots
        target = v[s["target_system"]]
        if target not in (0, self._encoder.system_id):
            return  # an answer to another GCS
        self.commands.on_ack(v[s["command"]], v[s["result"]], v[s["progress"]])

    def on_statustext(self, payload: bytes, now: float) -> None:
        spec = self._in[MSG.MAVLINK_MSG_ID_STATUSTEXT]
        v = spec.decode(payload)
        text = v[spec.slots["text"]].split(b"\0", 1)[0].decode("utf-8", "replace")
        log.info("%s says (severity %d): %s", self.vehicle_id, v[spec.slots["severity"]], text)

    # ---- commands --------------------------------------------------------------------------

    def _send(self, data: bytes) -> bool:
        return self._send_raw(self, data)

    def _send_command(self, command: int, confirmation: int, params: tuple) -> bool:
        data = self._encoder.command_long(
            self.system_id, self.owner_comp or 1, command, confirmation, params
        )
        return self._send(data)

    async def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG ``command`` with up to 7 params; raises CommandError/CommandTimeout."""
        padded = (tuple(float(p) for p in params) + (0.0,) * 7)[:7]
        await self.commands.run(command, padded)  # type: ignore[arg-type]

    async def _strategy_call(self, what: str, call: Callable[[AutopilotStrategy], Awaitable]):
        if self.strategy is None:
            raise CommandError(self.vehicle_id, what, "autopilot unknown (no HEARTBEAT yet)")
        try:
            await call(self.strategy)
        except UnsupportedOperation as e:
            raise CommandError(self.vehicle_id, what, str(e)) from None

    async def arm(self) -> None:
        await self.command(MSG.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def disarm(self) -> None:
        self.stop_setpoints()
        await self.command(MSG.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def takeoff(self, altitude_m: float) -> None:
        """Accepted take-off to ``altitude_m`` m above the take-off point (returns on the
        autopilot's acceptance, not on reaching the altitude: watch telemetry for that)."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise CommandError(self.vehicle_id, "takeoff", f"bad altitude {altitude_m!r}")
        await self._strategy_call("takeoff", lambda s: s.takeoff(self, altitude_m))

    async def start_velocity_control(self) -> None:
        await self._strategy_call("velocity control", lambda s: s.start_velocity_control(self))

    async def hold(self) -> None:
        self.stop_setpoints()
        await self._strategy_call("hold", lambda s: s.hold(self))

    async def land(self) -> None:
        self.stop_setpoints()
        await self._strategy_call("land", lambda s: s.land(self))

    async def emergency_stop(self) -> None:
        """Force disarm (MAV_CMD_COMPONENT_ARM_DISARM param2 = 21196): motors stop in the air."""
        self.stop_setpoints()
        await self.command(MSG.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)

    # ---- set points ------------------------------------------------------------------------

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        try:
            vn, ve, vd = self.frame.velocity_to_local(np.asarray(velocity_enu, dtype=float))
        except (TypeError, ValueError, IndexError) as e:
            log.warning("%s: set_velocity(%r) ignored: %s", self.vehicle_id, velocity_enu, e)
            return
        if not (math.isfinite(vn) and math.isfinite(ve) and math.isfinite(vd)):
            log.warning("%s: non-finite velocity set point ignored", self.vehicle_id)
            return
        now = self._clock()
        self._sp = (vn, ve, vd)
        self._sp_user_s = now
        self._send_setpoint(now)

    def _send_setpoint(self, now: float) -> None:
        sp = self._sp
        if sp is None:
            return
        ms = int((now - self._t0) * 1000.0)
        data = self._encoder.velocity_setpoint(
            ms, self.system_id, self.owner_comp or 1, sp[0], sp[1], sp[2]
        )
        if self._send(data):
            self._sp_sent_s = now
            self.setpoints_sent += 1

    def keepalive(self, now: float) -> None:
        """Re-send the last set point if none went out for a control period, within the
        keep-alive window (see the module docstring)."""
        if self._sp is None:
            return
        if self._sp_forced:
            self._sp_user_s = now
        elif now - self._sp_user_s > self.options.setpoint_keepalive_s:
            log.info(
                "%s: no new set point for %.2f s, stopping the stream",
                self.vehicle_id,
                now - self._sp_user_s,
            )
            self._sp = None
            return
        if now - self._sp_sent_s >= 0.8 / self.options.control_rate_hz:
            self._send_setpoint(now)

    def stop_setpoints(self) -> None:
        self._sp = None

    def streaming(self) -> bool:
        """Whether set points are currently being (re-)sent."""
        return self._sp is not None

    async def with_zero_velocity_stream(
        self, lead_s: float, action: Callable[[], Awaitable]
    ) -> None:
        """Stream zero velocity for ``lead_s`` s, then run ``action`` while streaming on; the
        keep-alive window starts when ``action`` ends."""
        now = self._clock()
        # Zero, not the caller's last set point: entering OFFBOARD must not replay a stale one.
        self._sp = (0.0, 0.0, 0.0)
        self._sp_forced += 1
        try:
            self._send_setpoint(now)
            await asyncio.sleep(lead_s)
            await action()
        finally:
            self._sp_forced -= 1
            self._sp_user_s = self._clock()
