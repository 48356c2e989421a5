"""How a simulated PX4 vehicle answers MAVLink: message handlers and command handlers.

:func:`handle_message` is the entry point: it drops what is not addressed to the vehicle, runs
the handler for the message type, and lets the vehicle rewrite its control targets. Each handler
takes the vehicle, the decoded message (or a command's seven parameters), the time (s) and the
plant's truth, changes the vehicle through its small API (``enter``, ``arm``, ``disarm``,
``request_mode``, ``mark_dirty``) and returns what to send back. Commands end with a COMMAND_ACK
carrying an honest MAV_RESULT; refusals say why in a STATUSTEXT, as PX4's do.

Dependencies run one way: this module uses :class:`~sim.mavlink.vehicle.Px4Vehicle` and
:mod:`.telemetry`; neither of them imports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from .coordinates import yaw_from_heading
from .mission_protocol import MISSION_MESSAGES
from .params import decode_wire_value
from .protocol_version import PROTOCOL_VERSION_ID, protocol_version
from .px4 import NavState, nav_state_from_custom
from .replies import Out, Result, statustext
from .setpoints import parse_local_ned
from .shared_handlers import (
    ack,
    finite,
    on_param_request_list,
    on_param_request_read,
    on_ping,
    on_timesync,
    param_name,
)
from .telemetry import autopilot_version, home_position
from .vehicle import Px4Vehicle, Truth

__all__ = ["COMMANDS", "MESSAGES", "ack", "handle_message", "run_command"]

M = mavlink
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips checks
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
# COMMAND_INT frames whose z is above home, not AMSL (the terrain frames: the floor is flat).
RELATIVE_FRAMES = frozenset({3, 6, 10, 11})
# Commands whose param7 is an altitude: COMMAND_INT's relative frames are made AMSL for them.
ALTITUDE_COMMANDS = frozenset(
    {M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_SET_HOME}
)
# PX4 takes these addressed to any of its components (mavlink_receiver's evaluate_target_ok).
ANY_COMPONENT_COMMANDS = frozenset(
    {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION}
)
INT32_UNSET = 2**31 - 1  # COMMAND_INT x/y "no value" (MAVLink)
MAX_ALTITUDE_M = 100_000.0  # beyond this an altitude is nonsense (and overflows int32 mm)
TAKEOFF_QUIET_M = 0.1  # PX4 does not complain about a takeoff altitude this close to its own
MAV_RESULT_CANCELLED = 6  # MAVLink's value; pymavlink 2.4.x lacks the name


def handle_message(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    """Vehicle ``v``'s replies to one message from the ground arriving at ``now`` (s), possibly
    none; messages for another system or component are counted and dropped."""
    handler = MESSAGES.get(msg.get_type())
    if handler is None:
        return []
    target_system = getattr(msg, "target_system", 0)
    target_component = getattr(msg, "target_component", 0)
    if target_system not in (0, v.system_id) or (
        target_component not in (0, v.component_id)
        and getattr(msg, "command", None) not in ANY_COMPONENT_COMMANDS
    ):
        v.counters.not_for_me += 1
        return []
    out = handler(v, msg, now, truth)
    v.apply_targets(truth)
    return out








def run_command(
    v: Px4Vehicle,
    command: int,
    params: list[float],
    msg: M.MAVLink_message,
    now: float,
    truth: Truth,
) -> Out:
    """Run one command (COMMAND_LONG, COMMAND_INT or SET_MODE) and acknowledge it."""
    v.counters.commands += 1
    handler = COMMANDS.get(command)
    if handler is None:
        return [ack(command, M.MAV_RESULT_UNSUPPORTED, msg)]
    result, out = handler(v, params, now, truth)
    return [*out, ack(command, result, msg)]


def on_command_long(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    params = [float(getattr(msg, f"param{k}")) for k in range(1, 8)]
    return run_command(v, int(msg.command), params, msg, now, truth)


def on_command_int(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    frame, command = int(msg.frame), int(msg.command)
    scale = 1e-7 if frame in GLOBAL_FRAMES else 1.0
    x = math.nan if msg.x == INT32_UNSET else msg.x * scale
    y = math.nan if msg.y == INT32_UNSET else msg.y * scale
    z = float(msg.z)
    if frame in RELATIVE_FRAMES and command in ALTITUDE_COMMANDS:
        z += v.origin.alt_m + float(v.home[2])  # above home -> AMSL, as the frame says
    params = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, z]
    return run_command(v, command, params, msg, now, truth)


def on_set_mode(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    custom = int(msg.custom_mode)
    params = [
        float(msg.base_mode),
        float((custom >> 16) & 0xFF),
        float((custom >> 24) & 0xFF),
        0.0,
        0.0,
        0.0,
        0.0,
    ]
    # PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE and acknowledges that command.
    return run_command(v, M.MAV_CMD_DO_SET_MODE, params, msg, now, truth)


def on_setpoint(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    sp = parse_local_ned(msg, truth.yaw, now, v.ekf_origin)  # local frame: the EKF origin
    if sp is None or not sp.moves:
        v.counters.setpoints_rejected += 1
        return []
    v.counters.setpoints += 1
    v.setpoint = sp
    if v.nav == NavState.OFFBOARD:
        v.mark_dirty()
    return []






def on_param_set(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    name = param_name(msg.param_id)
    spec = v.params.spec(name)
    if spec is None:
        v.counters.unknown_params += 1
        return [statustext(M.MAV_SEVERITY_INFO, f"[pm] unknown param: {name}")]
    if int(msg.param_type) != spec.type:
        # PX4 sets nothing and sends no PARAM_VALUE unless the wire type is the parameter's
        # own (INT32 values bytewise, REAL32 floats): a C-cast int is refused, as on PX4.
        v.counters.unknown_params += 1
        return [statustext(M.MAV_SEVERITY_INFO, f"[pm] param types mismatch param: {name}")]
    value = decode_wire_value(float(msg.param_value), int(msg.param_type), spec.type)
    if value is not None:
        v.params.set(name, value)
        v.mark_dirty()
    # The answer carries the value now in force: the new one (clamped to the parameter's
    # range), or the old one if the value could not be taken (not finite).
    return [v.params.param_value_message(name)]


def on_mission(v: Px4Vehicle, msg: M.MAVLink_message, now: float, truth: Truth) -> Out:
    return v.missions.handle(msg, now)






def cmd_arm_disarm(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    action = round(p[0]) if math.isfinite(p[0]) else -1
    forced = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
    if action == 1:
        if v.armed:
            return M.MAV_RESULT_ACCEPTED, []
        ok, reason = (True, "") if forced else v.can_arm(now, truth.remaining)
        if not ok:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            ]
        v.arm(now, truth)
        armed = statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        return M.MAV_RESULT_ACCEPTED, [armed]
    if action == 0:
        if not v.armed:
            return M.MAV_RESULT_ACCEPTED, []
        if not forced and not truth.on_ground:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [
                statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            ]
        return M.MAV_RESULT_ACCEPTED, v.disarm("external command")
    return M.MAV_RESULT_DENIED, []


def cmd_takeoff(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    if not v.armed:
        return M.MAV_RESULT_TEMPORARILY_REJECTED, [
            statustext(M.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
        ]
    if not v.position_valid(now):
        return M.MAV_RESULT_TEMPORARILY_REJECTED, [
            statustext(M.MAV_SEVERITY_CRITICAL, "Takeoff denied: no position estimate")
        ]
    alt = finite(p[6])
    if abs(alt) > MAX_ALTITUDE_M:
        return M.MAV_RESULT_DENIED, []
    # param7 is AMSL. As PX4 v1.14's navigator (takeoff.cpp, set_takeoff_position): never
    # below home + MIS_TAKEOFF_ALT, the minimum take-off altitude. Not given: the minimum, and
    # an info text; given lower (MAVProxy's `takeoff 2`, ArduPilot-style scripts, or any
    # height under 2.5 m): raised to it, and a critical text unless within 0.1 m. (PX4 adds
    # MIS_TAKEOFF_ALT to its current altitude, the same on the ground; from v1.15 it flies a
    # given param7 as it is: sim/mavlink/README.md.)
    min_alt = v.params["MIS_TAKEOFF_ALT"]
    min_z = float(v.home[2]) + min_alt
    text = f"Using minimum takeoff altitude: {min_alt:.2f} m"
    out: Out = []
    if not math.isfinite(alt):
        target = min_z
        out.append(statustext(M.MAV_SEVERITY_INFO, text))
    else:
        target = alt - v.origin.alt_m
        if target < min_z:
            if target < min_z - TAKEOFF_QUIET_M:
                out.append(statustext(M.MAV_SEVERITY_CRITICAL, text))
            target = min_z
    if target < float(truth.position[2]) - TAKEOFF_QUIET_M:
        out.append(statustext(M.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude"))
    v.cruise_speed = None  # PX4's takeoff resets the cruising speed to MPC_XY_CRUISE
    v.enter(NavState.AUTO_TAKEOFF, truth, takeoff_z=target)
    return M.MAV_RESULT_ACCEPTED, out


def cmd_land(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    v.enter(NavState.AUTO_LAND, truth)
    landing = statustext(M.MAV_SEVERITY_INFO, "Landing at current position")
    return M.MAV_RESULT_ACCEPTED, [landing]


def cmd_rtl(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    return v.request_mode(NavState.AUTO_RTL, now, truth)


def cmd_set_mode(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    base = int(finite(p[0], 0.0))
    if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return M.MAV_RESULT_DENIED, []  # base-mode-only requests map to RC/mission modes
    want = nav_state_from_custom(int(finite(p[1], 0.0)), int(finite(p[2], 0.0)))
    if want is None:
        return M.MAV_RESULT_DENIED, []
    if want == NavState.AUTO_MISSION and v.missions.count() > 0:
        return M.MAV_RESULT_TEMPORARILY_REJECTED, [
            statustext(
                M.MAV_SEVERITY_CRITICAL, "AUTO_MISSION denied: missions are stored, not flown"
            )
        ]
    return v.request_mode(want, now, truth)


def cmd_set_home(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    if finite(p[0], 0.0) > 0.5:
        v.home = truth.position.copy()
    elif (
        all(math.isfinite(v) for v in p[4:7])
        and abs(p[4]) <= 90
        and abs(p[5]) <= 180
        and abs(p[6]) <= MAX_ALTITUDE_M
    ):
        v.home = v.origin.to_enu(p[4], p[5], p[6])
    else:
        return M.MAV_RESULT_DENIED, []
    return M.MAV_RESULT_ACCEPTED, [home_position(v)]


def cmd_terminate(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    if finite(p[0], 0.0) <= 0.5:
        return M.MAV_RESULT_ACCEPTED, []
    if not v.armed:
        return M.MAV_RESULT_DENIED, []
    out = v.disarm("flight termination")
    v.nav = v.user_nav = NavState.TERMINATION
    return M.MAV_RESULT_ACCEPTED, out


def cmd_set_message_interval(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    msg_id, interval = int(finite(p[0], -1.0)), finite(p[1], 0.0)
    ok = v.streams.set_message_interval(v.index, msg_id, interval)
    return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED), []


def cmd_get_message_interval(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    msg_id = int(finite(p[0], -1.0))
    interval = v.streams.message_interval_us(v.index, msg_id)
    if interval is None:
        return M.MAV_RESULT_DENIED, []
    return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(msg_id, interval)]


def cmd_request_message(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    msg_id = int(finite(p[0], -1.0))
    if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return M.MAV_RESULT_ACCEPTED, [autopilot_version(v.system_id)]
    if msg_id == PROTOCOL_VERSION_ID:
        return M.MAV_RESULT_ACCEPTED, [protocol_version()]
    if v.streams.message_interval_us(v.index, msg_id) is None:
        return M.MAV_RESULT_UNSUPPORTED, []
    msg = v.streams.build_message(v.index, msg_id, now)
    if msg is None:
        return M.MAV_RESULT_TEMPORARILY_REJECTED, []
    return M.MAV_RESULT_ACCEPTED, [msg]


def cmd_request_capabilities(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    if finite(p[0], 0.0) < 0.5:
        return M.MAV_RESULT_ACCEPTED, []
    return M.MAV_RESULT_ACCEPTED, [autopilot_version(v.system_id)]


def cmd_get_home(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    return M.MAV_RESULT_ACCEPTED, [home_position(v)]


def cmd_protocol_version(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    return M.MAV_RESULT_ACCEPTED, [protocol_version()]


def cmd_reposition(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    """MAV_CMD_DO_REPOSITION (MAVSDK's goto_location): fly to lat/lon/alt (deg, m AMSL; NaN
    keeps that part of the current hold point) in Hold at param1 m/s (<= 0: the cruise speed),
    facing param4 (rad, NED heading, as PX4 reads it; NaN: keep). Bit 0 of param2 switches to
    Hold first; without it the goal applies only if already in Hold. Disarmed: the mode changes
    but the goal is dropped (PX4's navigator ignores a reposition while disarmed)."""
    lat, lon, alt = finite(p[4]), finite(p[5]), finite(p[6])
    if (
        abs(lat) > 90
        or abs(lon) > 180
        or abs(alt) > MAX_ALTITUDE_M
        or math.isfinite(lat) != math.isfinite(lon)
    ):
        return M.MAV_RESULT_DENIED, []
    was_holding = v.nav == NavState.AUTO_LOITER and v.armed
    out: Out = []
    if int(finite(p[1], 0.0)) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
        result, out = v.request_mode(NavState.AUTO_LOITER, now, truth)
        if result != M.MAV_RESULT_ACCEPTED:
            return result, out
    if not v.armed or v.nav != NavState.AUTO_LOITER:
        return M.MAV_RESULT_ACCEPTED, out
    here = v.hold_point() if was_holding else truth.position
    goal = here.copy()
    if math.isfinite(lat):
        goal[:2] = v.origin.to_enu(lat, lon, v.origin.alt_m)[:2]
    if math.isfinite(alt):
        goal[2] = alt - v.origin.alt_m
    heading = finite(p[3])
    v.hold_at(goal, float(yaw_from_heading(heading)) if math.isfinite(heading) else None)
    speed = finite(p[0])
    if math.isfinite(speed) and speed > 0:
        v.cruise_speed = speed
    elif not was_holding:
        v.cruise_speed = None  # entering Hold resets the cruising speed (PX4's navigator)
    return M.MAV_RESULT_ACCEPTED, out


def cmd_change_speed(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    """MAV_CMD_DO_CHANGE_SPEED (MAVSDK's set_current_speed): param2 m/s becomes the
    horizontal speed in auto modes (capped by MPC_XY_VEL_MAX); <= 0 or NaN restores
    MPC_XY_CRUISE. Like PX4 (v1.14), the speed type in param1 is not told apart."""
    speed = finite(p[1])
    v.cruise_speed = speed if math.isfinite(speed) and speed > 0 else None
    v.mark_dirty()
    return M.MAV_RESULT_ACCEPTED, []


def cmd_land_start(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    # PX4 answers CANCELLED when the mission has no landing to start (it never flies one here).
    return MAV_RESULT_CANCELLED, []


def cmd_set_mission_current(v: Px4Vehicle, p: list[float], now: float, truth: Truth) -> Result:
    ok, out = v.missions.set_current(int(finite(p[0], -1.0)))
    return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED), out


MESSAGES: dict[str, Callable[[Px4Vehicle, M.MAVLink_message, float, Truth], Out]] = {
    "COMMAND_LONG": on_command_long,
    "COMMAND_INT": on_command_int,
    "SET_MODE": on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": on_setpoint,
    "PARAM_REQUEST_LIST": on_param_request_list,
    "PARAM_REQUEST_READ": on_param_request_read,
    "PARAM_SET": on_param_set,
    "PING": on_ping,
    "TIMESYNC": on_timesync,
    **dict.fromkeys(MISSION_MESSAGES, on_mission),
}

COMMANDS: dict[int, Callable[[Px4Vehicle, list[float], float, Truth], Result]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: cmd_arm_disarm,
    M.MAV_CMD_NAV_TAKEOFF: cmd_takeoff,
    M.MAV_CMD_NAV_LAND: cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: cmd_rtl,
    M.MAV_CMD_DO_SET_MODE: cmd_set_mode,
    M.MAV_CMD_DO_SET_HOME: cmd_set_home,
    M.MAV_CMD_DO_FLIGHTTERMINATION: cmd_terminate,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: cmd_request_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: cmd_get_home,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: cmd_protocol_version,
    M.MAV_CMD_DO_REPOSITION: cmd_reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: cmd_change_speed,
    M.MAV_CMD_DO_LAND_START: cmd_land_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: cmd_set_mission_current,
}
