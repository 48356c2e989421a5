"""One simulated PX4 multicopter's commander and navigator: (message, time) in, messages out.

:class:`Px4Vehicle` holds what PX4's commander and navigator decide (armed, flight mode,
failsafes, home, the active set point) and writes its row of
:class:`~sim.mavlink.control.ControlTargets`; it never touches sockets or clocks. ``handle`` takes
one decoded MAVLink message and returns the replies; ``update`` runs the periodic logic (auto
disarm, offboard-loss failsafe, takeoff completion, RTL phases) and returns any messages that
produces (STATUSTEXT). Times are seconds on the caller's clock; positions world ENU.

Where this simulator departs from PX4 (documented, deliberate):
- MAV_CMD_NAV_TAKEOFF is refused while disarmed (PX4 accepts it and switches mode).
- There is no RC: MANUAL/STABILIZED/ACRO are refused; POSCTL/ALTCTL behave as position hold
  with centred sticks; the offboard-loss actions that need RC (COM_OBL_RC_ACT 0, 1, 2) land,
  as PX4's failsafe falls back when manual control is missing.
- Missions are not simulated (AUTO_MISSION is refused).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .control import ControlTargets
from .frames import GeoOrigin
from .params import ParamTable, decode_wire_value
from .px4 import NavState, base_mode_for, custom_mode_for, nav_state_from_custom
from .setpoints import Setpoint, parse_local_ned
from .telemetry import autopilot_version, home_position

__all__ = ["Failsafe", "Px4Vehicle", "StreamControl", "Truth"]

M = mavlink
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips checks
TAKEOFF_ACCEPT_M = 0.1
RTL_ACCEPT_M = 0.3
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
MAX_ALTITUDE_M = 100_000.0  # beyond this an altitude is nonsense (and overflows int32 mm)

Out = list[M.MAVLink_message]
Result = tuple[int, Out]  # MAV_RESULT and the messages to send before the COMMAND_ACK


class StreamControl(Protocol):
    """What a vehicle may ask of whoever schedules its telemetry."""

    def set_message_interval(self, index: int, msg_id: int, interval_us: float) -> bool: ...

    def message_interval_us(self, index: int, msg_id: int) -> int | None: ...

    def build_message(self, index: int, msg_id: int, now: float) -> M.MAVLink_message | None: ...


@dataclass(frozen=True)
class Truth:
    """The plant's state of one vehicle: position (3,) m ENU, velocity (3,) m/s ENU, yaw (rad,
    ENU), touching the floor, battery state of charge 0..1."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    on_ground: bool
    remaining: float


class Failsafe(enum.Enum):
    NONE = "none"
    HOLD = "hold"  # COM_FAIL_ACT_T delay: hold, the condition may still clear
    ACTION = "action"  # the configured action runs until the user changes mode or disarms


@dataclass
class VehicleCounters:
    """Inputs this vehicle dropped (not for it, malformed, unsupported)."""

    setpoints: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    unknown_params: int = 0
    not_for_me: int = 0
    extra: dict[str, int] = field(default_factory=dict)


def _statustext(severity: int, text: str) -> M.MAVLink_statustext_message:
    return M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0)


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _dist_xy(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def _finite(value: float, default: float = math.nan) -> float:
    return value if isinstance(value, float) and math.isfinite(value) else default


class Px4Vehicle:
    """Commander + navigator of one simulated PX4 multicopter (row ``index`` of the swarm)."""

    def __init__(
        self,
        index: int,
        system_id: int,
        *,
        targets: ControlTargets,
        streams: StreamControl,
        params: ParamTable,
        origin: GeoOrigin,
        home: np.ndarray,
        boot_s: float,
        position_ready_s: float = 1.0,
    ) -> None:
        self.index = index
        self.system_id = system_id
        self.component_id = M.MAV_COMP_ID_AUTOPILOT1
        self.params = params
        self.origin = origin
        self.home = np.array(home, dtype=float).reshape(3)
        self.counters = VehicleCounters()
        self.armed = False
        # Without RC, PX4 SITL shows Hold after boot; we start there.
        self.nav = NavState.AUTO_LOITER
        self.user_nav = NavState.AUTO_LOITER
        self.failsafe = Failsafe.NONE
        self.setpoint: Setpoint | None = None
        self._targets = targets
        self._streams = streams
        self._position_ready_at = boot_s + position_ready_s
        self._position_lost = False
        self._failsafe_since = 0.0
        self._armed_at = 0.0
        self._took_off = False
        self._landed_since: float | None = None
        self._hold = self.home.copy()
        self._hold_yaw = 0.0
        self._takeoff_z = 0.0
        self._land_xy = self.home[:2].copy()
        self._rtl_phase = "climb"
        self._rtl_z = 0.0
        self._remaining = 1.0
        self._battery_level = 0
        self._dirty = True
        self._handlers: dict[str, Callable[[M.MAVLink_message, float, Truth], Out]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
        }
        self._commands: dict[int, Callable[[list[float], float, Truth], Result]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_terminate,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

    # ----------------------------------------------------------------- state others read

    def position_valid(self, now: float) -> bool:
        """True once the (simulated) estimator has a position, unless a test took it away."""
        return now >= self._position_ready_at and not self._position_lost

    def set_position_lost(self, lost: bool) -> None:
        """Test hook: make the position estimate (in)valid, like losing mocap or GPS."""
        self._position_lost = lost

    def offboard_signal(self, now: float) -> bool:
        """A set point arrived within COM_OF_LOSS_T: PX4's "offboard control signal" is valid."""
        sp = self.setpoint
        return sp is not None and now - sp.received_s <= self.params["COM_OF_LOSS_T"]

    def can_arm(self, now: float, remaining: float) -> tuple[bool, str]:
        """PX4-like pre-arm checks: (ok, reason for refusal)."""
        if not self.position_valid(now):
            return False, "no position estimate"
        if remaining <= self.params["BAT_EMERGEN_THR"]:
            return False, "battery empty"
        if remaining < self.params["BAT_CRIT_THR"]:
            return False, "battery critically low"
        if self.nav == NavState.OFFBOARD and not self.offboard_signal(now):
            return False, "no offboard signal"
        return True, ""

    def landed_state(self, on_ground: bool) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.armed and self.nav == NavState.AUTO_TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if on_ground:
            return M.MAV_LANDED_STATE_ON_GROUND
        landing = self.nav == NavState.AUTO_LAND or (
            self.nav == NavState.AUTO_RTL and self._rtl_phase == "land"
        )
        return M.MAV_LANDED_STATE_LANDING if landing else M.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        """MAV_STATE for HEARTBEAT."""
        if self.nav == NavState.TERMINATION:
            return M.MAV_STATE_FLIGHT_TERMINATION
        if self.armed and self._remaining <= self.params["BAT_EMERGEN_THR"]:
            return M.MAV_STATE_EMERGENCY
        if self.failsafe != Failsafe.NONE or (
            self.armed and self._remaining < self.params["BAT_CRIT_THR"]
        ):
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    def battery_charge_state(self, remaining: float) -> int:
        """MAV_BATTERY_CHARGE_STATE from BAT_*_THR."""
        p = self.params
        if remaining <= 0.0:
            return M.MAV_BATTERY_CHARGE_STATE_FAILED
        if remaining < p["BAT_EMERGEN_THR"]:
            return M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        if remaining < p["BAT_CRIT_THR"]:
            return M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        if remaining < p["BAT_LOW_THR"]:
            return M.MAV_BATTERY_CHARGE_STATE_LOW
        return M.MAV_BATTERY_CHARGE_STATE_OK

    def heartbeat(self, now: float) -> M.MAVLink_heartbeat_message:
        del now
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR,
            M.MAV_AUTOPILOT_PX4,
            base_mode_for(self.nav, self.armed),
            custom_mode_for(self.nav),
            self.system_status(),
            3,
        )

    # ----------------------------------------------------------------- inputs

    def handle(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        """Replies to one message from the ground (possibly none)."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return []
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.system_id) or target_component not in (
            0,
            self.component_id,
        ):
            self.counters.not_for_me += 1
            return []
        out = handler(msg, now, truth)
        self._apply_targets(truth)
        return out

    def update(self, now: float, truth: Truth) -> Out:
        """Periodic commander/navigator logic; writes the control targets."""
        out: Out = []
        self._remaining = truth.remaining
        out += self._battery_warnings(truth.remaining)
        if self.armed:
            out += self._auto_disarm(now, truth)
        if self.armed:
            out += self._failsafes(now, truth)
            self._navigate(truth)
        self._apply_targets(truth)
        return out

    # ----------------------------------------------------------------- messages

    def _ack(self, command: int, result: int, msg: M.MAVLink_message) -> M.MAVLink_message:
        return M.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _run_command(
        self, command: int, params: list[float], msg: M.MAVLink_message, now: float, truth: Truth
    ) -> Out:
        self.counters.commands += 1
        handler = self._commands.get(command)
        if handler is None:
            return [self._ack(command, M.MAV_RESULT_UNSUPPORTED, msg)]
        result, out = handler(params, now, truth)
        return [*out, self._ack(command, result, msg)]

    def _on_command_long(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        params = [float(getattr(msg, f"param{k}")) for k in range(1, 8)]
        return self._run_command(int(msg.command), params, msg, now, truth)

    def _on_command_int(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        scale = 1e-7 if int(msg.frame) in GLOBAL_FRAMES else 1.0
        params = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                  msg.x * scale, msg.y * scale, float(msg.z)]
        return self._run_command(int(msg.command), params, msg, now, truth)

    def _on_set_mode(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        custom = int(msg.custom_mode)
        params = [float(msg.base_mode), float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF),
                  0.0, 0.0, 0.0, 0.0]
        # PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE and acknowledges that command.
        return self._run_command(M.MAV_CMD_DO_SET_MODE, params, msg, now, truth)

    def _on_setpoint(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        sp = parse_local_ned(msg, truth.yaw, now)
        if sp is None or not sp.moves:
            self.counters.setpoints_rejected += 1
            return []
        self.counters.setpoints += 1
        self.setpoint = sp
        if self.nav == NavState.OFFBOARD:
            self._dirty = True
        return []

    def _on_param_request_list(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        return [self.params.param_value_message(name) for name in self.params]

    def _on_param_request_read(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        index = int(msg.param_index)
        name = self.params.name_at(index) if index >= 0 else _param_name(msg.param_id)
        if name is None or self.params.spec(name) is None:
            self.counters.unknown_params += 1
            return []  # PX4 stays silent about parameters it does not have
        return [self.params.param_value_message(name)]

    def _on_param_set(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        name = _param_name(msg.param_id)
        spec = self.params.spec(name)
        if spec is None:
            self.counters.unknown_params += 1
            return []
        value = decode_wire_value(float(msg.param_value), int(msg.param_type), spec.type)
        if value is not None:
            self.params.set(name, value)
            self._dirty = True
        # The answer carries the value now in force, whether or not it changed.
        return [self.params.param_value_message(name)]

    def _on_ping(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        if msg.target_system != 0:
            return []  # a reply to someone's ping, not a request
        return [M.MAVLink_ping_message(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
        )]

    def _on_timesync(self, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
        if msg.tc1 != 0:
            return []
        return [M.MAVLink_timesync_message(int(now * 1e9), int(msg.ts1))]

    # ----------------------------------------------------------------- commands

    def _cmd_arm_disarm(self, p: list[float], now: float, truth: Truth) -> Result:
        action = round(p[0]) if math.isfinite(p[0]) else -1
        forced = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        if action == 1:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED, []
            ok, reason = (True, "") if forced else self.can_arm(now, truth.remaining)
            if not ok:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                    _statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                ]
            self._arm(now, truth)
            armed = _statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
            return M.MAV_RESULT_ACCEPTED, [armed]
        if action == 0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED, []
            if not forced and not truth.on_ground:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                    _statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                ]
            return M.MAV_RESULT_ACCEPTED, self._disarm("external command")
        return M.MAV_RESULT_DENIED, []

    def _cmd_takeoff(self, p: list[float], now: float, truth: Truth) -> Result:
        if not self.armed:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                _statustext(M.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            ]
        if not self.position_valid(now):
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                _statustext(M.MAV_SEVERITY_CRITICAL, "Takeoff denied: no position estimate")
            ]
        alt = _finite(p[6])
        if abs(alt) > MAX_ALTITUDE_M:
            return M.MAV_RESULT_DENIED, []
        target = alt - self.origin.alt_m if math.isfinite(alt) else None
        self._enter(NavState.AUTO_TAKEOFF, truth, takeoff_z=target)
        return M.MAV_RESULT_ACCEPTED, []

    def _cmd_land(self, p: list[float], now: float, truth: Truth) -> Result:
        self._enter(NavState.AUTO_LAND, truth)
        landing = _statustext(M.MAV_SEVERITY_INFO, "Landing at current position")
        return M.MAV_RESULT_ACCEPTED, [landing]

    def _cmd_rtl(self, p: list[float], now: float, truth: Truth) -> Result:
        return self._request_mode(NavState.AUTO_RTL, now, truth)

    def _cmd_set_mode(self, p: list[float], now: float, truth: Truth) -> Result:
        base = int(_finite(p[0], 0.0))
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED, []  # base-mode-only requests map to RC/mission modes
        want = nav_state_from_custom(int(_finite(p[1], 0.0)), int(_finite(p[2], 0.0)))
        if want is None:
            return M.MAV_RESULT_DENIED, []
        return self._request_mode(want, now, truth)

    def _cmd_set_home(self, p: list[float], now: float, truth: Truth) -> Result:
        if _finite(p[0], 0.0) > 0.5:
            self.home = truth.position.copy()
        elif (all(math.isfinite(v) for v in p[4:7]) and abs(p[4]) <= 90 and abs(p[5]) <= 180
              and abs(p[6]) <= MAX_ALTITUDE_M):
            self.home = self.origin.to_enu(p[4], p[5], p[6])
        else:
            return M.MAV_RESULT_DENIED, []
        return M.MAV_RESULT_ACCEPTED, [home_position(self)]

    def _cmd_terminate(self, p: list[float], now: float, truth: Truth) -> Result:
        if _finite(p[0], 0.0) <= 0.5:
            return M.MAV_RESULT_ACCEPTED, []
        if not self.armed:
            return M.MAV_RESULT_DENIED, []
        out = self._disarm("flight termination")
        self.nav = self.user_nav = NavState.TERMINATION
        return M.MAV_RESULT_ACCEPTED, out

    def _cmd_set_message_interval(self, p: list[float], now: float, truth: Truth) -> Result:
        msg_id, interval = int(_finite(p[0], -1.0)), _finite(p[1], 0.0)
        ok = self._streams.set_message_interval(self.index, msg_id, interval)
        return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED), []

    def _cmd_get_message_interval(self, p: list[float], now: float, truth: Truth) -> Result:
        msg_id = int(_finite(p[0], -1.0))
        interval = self._streams.message_interval_us(self.index, msg_id)
        if interval is None:
            return M.MAV_RESULT_DENIED, []
        return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(msg_id, interval)]

    def _cmd_request_message(self, p: list[float], now: float, truth: Truth) -> Result:
        msg_id = int(_finite(p[0], -1.0))
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_ACCEPTED, [autopilot_version(self.system_id)]
        if self._streams.message_interval_us(self.index, msg_id) is None:
            return M.MAV_RESULT_UNSUPPORTED, []
        msg = self._streams.build_message(self.index, msg_id, now)
        if msg is None:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, []
        return M.MAV_RESULT_ACCEPTED, [msg]

    def _cmd_request_capabilities(self, p: list[float], now: float, truth: Truth) -> Result:
        if _finite(p[0], 0.0) < 0.5:
            return M.MAV_RESULT_ACCEPTED, []
        return M.MAV_RESULT_ACCEPTED, [autopilot_version(self.system_id)]

    def _cmd_get_home(self, p: list[float], now: float, truth: Truth) -> Result:
        return M.MAV_RESULT_ACCEPTED, [home_position(self)]

    # ----------------------------------------------------------------- modes

    def _request_mode(self, want: NavState, now: float, truth: Truth) -> Result:
        def refuse(reason: str) -> Result:
            text = f"{want.name} denied: {reason}"
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [_statustext(M.MAV_SEVERITY_CRITICAL, text)]

        if want in (NavState.MANUAL, NavState.STAB, NavState.ACRO):
            return refuse("no manual control")
        if want == NavState.AUTO_MISSION:
            return refuse("no mission")
        if want == NavState.TERMINATION:
            return M.MAV_RESULT_DENIED, []
        if want == NavState.OFFBOARD and not self.offboard_signal(now):
            return refuse("no offboard signal")
        if self.armed and want != NavState.AUTO_LAND and not self.position_valid(now):
            return refuse("no position estimate")
        if want == self.nav and self.failsafe == Failsafe.NONE:
            return M.MAV_RESULT_ACCEPTED, []
        self._enter(want, truth)
        return M.MAV_RESULT_ACCEPTED, []

    def _enter(self, nav: NavState, truth: Truth, takeoff_z: float | None = None) -> None:
        """The user (a command) selects ``nav``: any failsafe ends."""
        self.user_nav = self.nav = nav
        self.failsafe = Failsafe.NONE
        self._remember(nav, truth, takeoff_z)

    def _remember(self, nav: NavState, truth: Truth, takeoff_z: float | None = None) -> None:
        """Capture where a mode starts from (hold point, takeoff height, landing spot)."""
        pos = truth.position
        self._hold = pos.copy()
        self._hold_yaw = truth.yaw
        if nav == NavState.AUTO_TAKEOFF:
            default_z = self.home[2] + self.params["MIS_TAKEOFF_ALT"]
            self._takeoff_z = takeoff_z if takeoff_z is not None else default_z
        elif nav == NavState.AUTO_LAND:
            self._land_xy = pos[:2].copy()
        elif nav == NavState.AUTO_RTL:
            self._rtl_phase = "climb"
            self._rtl_z = max(pos[2], self.home[2] + self.params["RTL_RETURN_ALT"])
        self._dirty = True

    def _arm(self, now: float, truth: Truth) -> None:
        self.armed = True
        self._armed_at = now
        self._took_off = False
        self._landed_since = None
        self.home = truth.position.copy()  # PX4 sets home on arming (COM_HOME_EN)
        self._remember(self.nav, truth)

    def _disarm(self, reason: str) -> Out:
        self.armed = False
        self._took_off = False
        self._landed_since = None
        if self.failsafe != Failsafe.NONE:
            self.user_nav = self.nav
            self.failsafe = Failsafe.NONE
        self._dirty = True
        return [_statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")]

    # ----------------------------------------------------------------- periodic logic

    def _auto_disarm(self, now: float, truth: Truth) -> Out:
        if not truth.on_ground:
            self._took_off = True
            self._landed_since = None
            return []
        if self._took_off:
            if self._landed_since is None:
                self._landed_since = now
            delay = self.params["COM_DISARM_LAND"]
            if delay > 0 and now - self._landed_since >= delay:
                return self._disarm("auto disarm: landed")
            return []
        delay = self.params["COM_DISARM_PRFLT"]
        if delay > 0 and now - self._armed_at >= delay:
            return self._disarm("auto disarm: no takeoff")
        return []

    def _failsafes(self, now: float, truth: Truth) -> Out:
        if not self.position_valid(now):
            if self.nav != NavState.AUTO_LAND and not truth.on_ground:
                self._failsafe_to(NavState.AUTO_LAND, truth)
                return [_statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe: no position, descending")]
            return []
        if self.user_nav != NavState.OFFBOARD:
            return []
        signal = self.offboard_signal(now)
        if self.failsafe == Failsafe.NONE and not signal:
            self.failsafe = Failsafe.HOLD
            self._failsafe_since = now
            self.nav = NavState.AUTO_LOITER
            self._remember(self.nav, truth)
            out = [_statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard, hold")]
            if self.params["COM_FAIL_ACT_T"] <= 0:
                out += self._offboard_loss_action(truth)
            return out
        if self.failsafe == Failsafe.HOLD:
            if signal:
                self.failsafe = Failsafe.NONE
                self.nav = NavState.OFFBOARD
                self._dirty = True
                return [_statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared: offboard back")]
            if now - self._failsafe_since >= self.params["COM_FAIL_ACT_T"]:
                return self._offboard_loss_action(truth)
        return []

    def _offboard_loss_action(self, truth: Truth) -> Out:
        action = int(self.params["COM_OBL_RC_ACT"])
        if action in (6, 7):
            out = self._disarm("offboard loss failsafe")
            if action == 6:
                self.nav = self.user_nav = NavState.TERMINATION
            return out
        nav = {3: NavState.AUTO_RTL, 5: NavState.AUTO_LOITER}.get(action, NavState.AUTO_LAND)
        self._failsafe_to(nav, truth)
        return [_statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe: no offboard, {nav.name}")]

    def _failsafe_to(self, nav: NavState, truth: Truth) -> None:
        self.failsafe = Failsafe.ACTION
        self.nav = nav
        self._remember(nav, truth)

    def _navigate(self, truth: Truth) -> None:
        pos = truth.position
        if self.nav == NavState.AUTO_TAKEOFF and pos[2] >= self._takeoff_z - TAKEOFF_ACCEPT_M:
            # PX4's navigator loiters at the takeoff point once it is reached (or where it is,
            # if it was already higher).
            self._hold = np.array([self._hold[0], self._hold[1], max(self._takeoff_z, pos[2])])
            self.nav = NavState.AUTO_LOITER
            if self.failsafe == Failsafe.NONE:
                self.user_nav = NavState.AUTO_LOITER
            self._dirty = True
        elif self.nav == NavState.AUTO_RTL:
            if self._rtl_phase == "climb" and pos[2] >= self._rtl_z - RTL_ACCEPT_M:
                self._rtl_phase = "return"
                self._dirty = True
            elif self._rtl_phase == "return" and _dist_xy(pos, self.home) < RTL_ACCEPT_M:
                self._rtl_phase = "land"
                self._dirty = True

    def _battery_warnings(self, remaining: float) -> Out:
        p = self.params
        level = sum(remaining < p[k] for k in ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR"))
        level += remaining <= 0.0
        if level <= self._battery_level:
            self._battery_level = level
            return []
        self._battery_level = level
        self._dirty = True
        text = ("Low battery", "Critical battery", "Emergency battery", "Battery empty")[level - 1]
        severity = M.MAV_SEVERITY_WARNING if level == 1 else M.MAV_SEVERITY_CRITICAL
        return [_statustext(severity, text)]

    # ----------------------------------------------------------------- control targets

    def _apply_targets(self, truth: Truth) -> None:
        if not self._dirty:
            return
        self._dirty = False
        p = self.params
        limits = {
            "max_xy": p["MPC_XY_VEL_MAX"],
            "max_up": p["MPC_Z_VEL_MAX_UP"],
            "max_down": p["MPC_Z_VEL_MAX_DN"],
            "max_yaw_rate": math.radians(p["MPC_YAWRAUTO_MAX"]),
            "gain_xy": p["MPC_XY_P"],
            "gain_z": p["MPC_Z_P"],
        }
        row = self._targets
        i = self.index
        if not self.armed or self.nav == NavState.TERMINATION or self._remaining <= 0.0:
            row.set_row(i, powered=False, **limits)
            return
        nav, sp = self.nav, self.setpoint
        if nav == NavState.OFFBOARD and sp is not None:
            accel_axes = np.isfinite(sp.accel) & ~np.isfinite(sp.velocity)
            velocity = np.where(accel_axes, truth.velocity, sp.velocity)
            yaw = sp.yaw if math.isfinite(sp.yaw) or math.isfinite(sp.yaw_rate) else truth.yaw
            row.set_row(i, position=sp.position, velocity=velocity, accel=sp.accel, yaw=yaw,
                        yaw_rate=_finite(sp.yaw_rate, 0.0), powered=True, **limits)
            return
        limits["max_xy"] = min(limits["max_xy"], p["MPC_XY_CRUISE"])
        land_v = np.array([0.0, 0.0, -p["MPC_LAND_SPEED"]])
        if nav == NavState.AUTO_TAKEOFF:
            limits["max_up"] = min(limits["max_up"], p["MPC_TKO_SPEED"])
            target = np.array([self._hold[0], self._hold[1], self._takeoff_z])
            row.set_row(i, position=target, yaw=self._hold_yaw, powered=True, **limits)
        elif nav == NavState.AUTO_LAND or (nav == NavState.AUTO_RTL and self._rtl_phase == "land"):
            xy = self._land_xy if nav == NavState.AUTO_LAND else self.home[:2]
            limits["max_down"] = p["MPC_LAND_SPEED"]
            row.set_row(i, position=np.array([xy[0], xy[1], math.nan]), velocity=land_v,
                        yaw=self._hold_yaw, powered=True, **limits)
        elif nav == NavState.AUTO_RTL:
            xy = self._hold[:2] if self._rtl_phase == "climb" else self.home[:2]
            target = np.array([xy[0], xy[1], self._rtl_z])
            row.set_row(i, position=target, yaw=self._hold_yaw, powered=True, **limits)
        else:  # AUTO_LOITER, POSCTL, ALTCTL, OFFBOARD before any set point
            row.set_row(i, position=self._hold, yaw=self._hold_yaw, powered=True, **limits)
