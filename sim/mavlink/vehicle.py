"""One simulated PX4 multicopter's commander and navigator: state, periodic logic, targets.

:class:`Px4Vehicle` holds what PX4's commander and navigator decide (armed, flight mode,
failsafes, home, the active set point) and writes its row of
:class:`~sim.mavlink.control.ControlTargets`; it never touches sockets or clocks. ``update``
runs the periodic logic (auto disarm, offboard-loss failsafe, takeoff completion, RTL phases)
and returns any messages that produces (STATUSTEXT). Messages from the ground are answered by
:func:`sim.mavlink.commands.handle_message`, which changes the vehicle through its small API
(``enter``, ``arm``, ``disarm``, ``request_mode``, ``mark_dirty``) and then
:meth:`Px4Vehicle.apply_targets`. Times are seconds on the caller's clock; positions world ENU
(``ekf_origin`` is where, in the world, this vehicle's local NED frame starts: what its
LOCAL_POSITION_NED, HOME_POSITION x/y/z and local set points are measured from).

Where this simulator departs from PX4 (documented, deliberate):
- MAV_CMD_NAV_TAKEOFF is refused while disarmed (PX4 accepts it and switches mode).
- There is no RC: MANUAL/STABILIZED/ACRO are refused; POSCTL/ALTCTL behave as position hold
  with centred sticks; the offboard-loss actions that need RC (COM_OBL_RC_ACT 0, 1, 2) land,
  as PX4's failsafe falls back when manual control is missing.
- Missions, fences and rally points are stored (:class:`~sim.mavlink.mission_protocol.
  MissionStore`), never flown (AUTO_MISSION is refused).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .control import ControlTargets, num
from .coordinates import GeoOrigin
from .mission_protocol import MissionStore
from .params import ParamTable
from .px4 import NavState, base_mode_for, custom_mode_for
from .replies import Out, Result, statustext
from .setpoints import Setpoint

__all__ = ["Failsafe", "Px4Vehicle", "StreamControl", "Truth", "TruthRows"]

M = mavlink
TAKEOFF_ACCEPT_M = 0.1
RTL_ACCEPT_M = 0.3


class StreamControl(Protocol):
    """What a vehicle may ask of whoever schedules its telemetry."""

    def set_message_interval(self, index: int, msg_id: int, interval_us: float) -> bool: ...

    def message_interval_us(self, index: int, msg_id: int) -> int | None: ...

    def build_message(self, index: int, msg_id: int, now: float) -> M.MAVLink_message | None: ...


@dataclass(frozen=True)
class Truth:
    """The plant's state of one vehicle: position (3,) m ENU, velocity (3,) m/s ENU, yaw (rad,
    ENU), touching the floor, battery state of charge 0..1, battery terminal voltage (V)."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    on_ground: bool
    remaining: float
    voltage: float = math.nan


class Failsafe(enum.Enum):
    NONE = "none"
    HOLD = "hold"  # COM_FAIL_ACT_T delay: hold, the condition may still clear
    ACTION = "action"  # the configured action runs until the user changes mode or disarms


# The states the periodic logic compares against on every tick, as plain globals: looking an
# enum member up on its class costs several times an identity test (members are unique, so
# ``is`` is what ``==`` does for them).
_OFFBOARD = NavState.OFFBOARD
_AUTO_LAND = NavState.AUTO_LAND
_AUTO_TAKEOFF = NavState.AUTO_TAKEOFF
_AUTO_RTL = NavState.AUTO_RTL
_TERMINATION = NavState.TERMINATION
_FS_NONE = Failsafe.NONE
_FS_HOLD = Failsafe.HOLD
# A control row with no position, velocity, acceleration or heading (set_row's defaults).
_NO_TARGET = (math.nan,) * 3 + (0.0,) * 3 + (math.nan,) * 4 + (0.0,)


class TruthRows(Protocol):
    """Every vehicle's truth for one plant state (:class:`sim.mavlink.core._TruthRows`)."""

    remaining: list[float]
    on_ground: list[bool]

    def truth(self, i: int) -> Truth: ...


@dataclass
class VehicleCounters:
    """Inputs this vehicle dropped (not for it, malformed, unsupported)."""

    setpoints: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    unknown_params: int = 0
    not_for_me: int = 0
    extra: dict[str, int] = field(default_factory=dict)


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
        ekf_origin: np.ndarray | None = None,
    ) -> None:
        self.index = index
        self.system_id = system_id
        self.component_id = M.MAV_COMP_ID_AUTOPILOT1
        self.params = params
        self.origin = origin
        self.home = np.array(home, dtype=float).reshape(3)
        # World ENU of the local frame's origin; PX4's EKF origin is its first GPS fix: the start.
        self.ekf_origin = (
            self.home.copy() if ekf_origin is None else np.array(ekf_origin, float).reshape(3)
        )
        self.counters = VehicleCounters()
        self.missions = MissionStore()  # mission protocol state (commands.py answers it)
        # MAV_CMD_DO_CHANGE_SPEED / DO_REPOSITION speed, m/s, in auto modes; None: MPC_XY_CRUISE
        self.cruise_speed: float | None = None
        self.armed = False
        # Without RC, PX4 SITL shows Hold after boot; we start there.
        self.nav = NavState.AUTO_LOITER
        self.user_nav = NavState.AUTO_LOITER
        self.failsafe = Failsafe.NONE
        self.setpoint: Setpoint | None = None
        self._targets = targets
        self.streams = streams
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
        # (params, its version, the speed limits and gains read from it): apply_targets' cache
        self._limits: tuple[ParamTable, int, dict[str, float], tuple[float, ...]] | None = None
        # (params, its version, BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR, COM_OF_LOSS_T):
        # what update_row compares against on every tick
        self._thresholds: tuple[ParamTable, int, float, float, float, float] | None = None

    # ----------------------------------------------------------------- state others read

    def position_valid(self, now: float) -> bool:
        """True once the (simulated) estimator has a position, unless a test took it away."""
        return now >= self._position_ready_at and not self._position_lost

    def origin_set(self, now: float) -> bool:
        """Home and EKF origin are known from boot here (a simplification: PX4 sets them at its
        first GPS fix)."""
        del now
        return True

    def mark_dirty(self) -> None:
        """Something the control targets depend on changed: rewrite them at the next chance."""
        self._dirty = True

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

    def prearm_healthy(self, now: float, remaining: float, voltage: float) -> bool:
        """SYS_STATUS's pre-arm bit: arming would pass now."""
        del voltage
        return self.can_arm(now, remaining)[0]

    def battery_healthy(self, remaining: float) -> bool:
        """SYS_STATUS's battery bit: above BAT_CRIT_THR."""
        return remaining >= self.params["BAT_CRIT_THR"]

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
            type=M.MAV_TYPE_QUADROTOR,
            autopilot=M.MAV_AUTOPILOT_PX4,
            base_mode=base_mode_for(self.nav, self.armed),
            custom_mode=custom_mode_for(self.nav),
            system_status=self.system_status(),
            mavlink_version=3,
        )

    # ----------------------------------------------------------------- periodic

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
        self.apply_targets(truth)
        return out

    def update_row(self, now: float, rows: TruthRows, i: int) -> Out:
        """``update(now, rows.truth(i))``, the same in every effect, but without building the
        truth or walking the logic on a tick where nothing can happen: the battery level is
        unchanged, the targets are up to date and, if armed, the vehicle flies (off the ground,
        with a position) in a mode with nothing to complete (not taking off, not returning)
        and, if offboard was chosen, no failsafe and a set point within COM_OF_LOSS_T. Any
        other tick runs :meth:`update` itself."""
        remaining = rows.remaining[i]
        p = self.params
        th = self._thresholds
        if th is None or th[0] is not p or th[1] != p.version:
            th = self._thresholds = (p, p.version, p["BAT_LOW_THR"], p["BAT_CRIT_THR"],
                                     p["BAT_EMERGEN_THR"], p["COM_OF_LOSS_T"])
        level = ((remaining < th[2]) + (remaining < th[3]) + (remaining < th[4])
                 + (remaining <= 0.0))
        if level != self._battery_level or self._dirty:
            return self.update(now, rows.truth(i))
        if self.armed:
            if (rows.on_ground[i] or self._position_lost or now < self._position_ready_at
                    or self.nav is _AUTO_TAKEOFF or self.nav is _AUTO_RTL):
                return self.update(now, rows.truth(i))
            if self.user_nav is _OFFBOARD:
                sp = self.setpoint
                if (self.failsafe is not _FS_NONE or sp is None
                        or not now - sp.received_s <= th[5]):  # offboard_signal's test
                    return self.update(now, rows.truth(i))
            # What _auto_disarm does in the air; _failsafes and _navigate have nothing to do.
            self._took_off = True
            self._landed_since = None
        self._remaining = remaining
        return []

    # ----------------------------------------------------------------- modes

    def request_mode(self, want: NavState, now: float, truth: Truth) -> Result:
        def refuse(reason: str) -> Result:
            text = f"{want.name} denied: {reason}"
            return M.MAV_RESULT_TEMPORARILY_REJECTED, [statustext(M.MAV_SEVERITY_CRITICAL, text)]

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
        self.enter(want, truth)
        return M.MAV_RESULT_ACCEPTED, []

    def enter(self, nav: NavState, truth: Truth, takeoff_z: float | None = None) -> None:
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

    def hold_at(self, target: np.ndarray, yaw: float | None = None) -> None:
        """Hold (in the current mode) at ``target`` (3,) m world ENU, facing ``yaw`` (rad
        ENU; None keeps the heading): MAV_CMD_DO_REPOSITION's goal in AUTO_LOITER."""
        self._hold = np.array(target, dtype=float).reshape(3)
        if yaw is not None:
            self._hold_yaw = yaw
        self._dirty = True

    def hold_point(self) -> np.ndarray:
        """Where Hold (and the other position-holding modes) keeps the vehicle, m world ENU."""
        return self._hold.copy()

    def arm(self, now: float, truth: Truth) -> None:
        self.armed = True
        self._armed_at = now
        self._took_off = False
        self._landed_since = None
        self.home = truth.position.copy()  # PX4 sets home on arming (COM_HOME_EN)
        self._remember(self.nav, truth)

    def disarm(self, reason: str) -> Out:
        self.armed = False
        self._took_off = False
        self._landed_since = None
        if self.failsafe != Failsafe.NONE:
            self.user_nav = self.nav
            self.failsafe = Failsafe.NONE
        self._dirty = True
        return [statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")]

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
                return self.disarm("auto disarm: landed")
            return []
        delay = self.params["COM_DISARM_PRFLT"]
        if delay > 0 and now - self._armed_at >= delay:
            return self.disarm("auto disarm: no takeoff")
        return []

    def _failsafes(self, now: float, truth: Truth) -> Out:
        if not self.position_valid(now):
            if self.nav is not _AUTO_LAND and not truth.on_ground:
                self._failsafe_to(NavState.AUTO_LAND, truth)
                return [statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe: no position, descending")]
            return []
        if self.user_nav is not _OFFBOARD:
            return []
        signal = self.offboard_signal(now)
        if self.failsafe is _FS_NONE and not signal:
            self.failsafe = Failsafe.HOLD
            self._failsafe_since = now
            self.nav = NavState.AUTO_LOITER
            self._remember(self.nav, truth)
            out = [statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard, hold")]
            if self.params["COM_FAIL_ACT_T"] <= 0:
                out += self._offboard_loss_action(truth)
            return out
        if self.failsafe is _FS_HOLD:
            if signal:
                self.failsafe = Failsafe.NONE
                self.nav = NavState.OFFBOARD
                self._dirty = True
                return [statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared: offboard back")]
            if now - self._failsafe_since >= self.params["COM_FAIL_ACT_T"]:
                return self._offboard_loss_action(truth)
        return []

    def _offboard_loss_action(self, truth: Truth) -> Out:
        action = int(self.params["COM_OBL_RC_ACT"])
        if action in (6, 7):
            out = self.disarm("offboard loss failsafe")
            if action == 6:
                self.nav = self.user_nav = NavState.TERMINATION
            return out
        nav = {3: NavState.AUTO_RTL, 5: NavState.AUTO_LOITER}.get(action, NavState.AUTO_LAND)
        self._failsafe_to(nav, truth)
        return [statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe: no offboard, {nav.name}")]

    def _failsafe_to(self, nav: NavState, truth: Truth) -> None:
        self.failsafe = Failsafe.ACTION
        self.nav = nav
        self._remember(nav, truth)

    def _navigate(self, truth: Truth) -> None:
        pos = truth.position
        if self.nav is _AUTO_TAKEOFF and pos[2] >= self._takeoff_z - TAKEOFF_ACCEPT_M:
            # PX4's navigator loiters at the takeoff point once it is reached (or where it is,
            # if it was already higher).
            self._hold = np.array([self._hold[0], self._hold[1], max(self._takeoff_z, pos[2])])
            self.nav = NavState.AUTO_LOITER
            if self.failsafe == Failsafe.NONE:
                self.user_nav = NavState.AUTO_LOITER
            self._dirty = True
        elif self.nav is _AUTO_RTL:
            if self._rtl_phase == "climb" and pos[2] >= self._rtl_z - RTL_ACCEPT_M:
                self._rtl_phase = "return"
                self._dirty = True
            elif self._rtl_phase == "return" and _dist_xy(pos, self.home) < RTL_ACCEPT_M:
                self._rtl_phase = "land"
                self._dirty = True

    def _battery_warnings(self, remaining: float) -> Out:
        p = self.params
        level = ((remaining < p["BAT_LOW_THR"]) + (remaining < p["BAT_CRIT_THR"])
                 + (remaining < p["BAT_EMERGEN_THR"]) + (remaining <= 0.0))
        if level <= self._battery_level:
            self._battery_level = level
            return []
        self._battery_level = level
        self._dirty = True
        text = ("Low battery", "Critical battery", "Emergency battery", "Battery empty")[level - 1]
        severity = M.MAV_SEVERITY_WARNING if level == 1 else M.MAV_SEVERITY_CRITICAL
        return [statustext(severity, text)]

    # ----------------------------------------------------------------- control targets

    def apply_targets(self, truth: Truth) -> None:
        """Rewrite this vehicle's row of the control targets if anything they depend on changed
        (mode, set point, parameters, arming, battery) since the last time."""
        if not self._dirty:
            return
        self._dirty = False
        p = self.params
        cached = self._limits
        if cached is None or cached[0] is not p or cached[1] != p.version:
            named = {
                "max_xy": p["MPC_XY_VEL_MAX"],
                "max_up": p["MPC_Z_VEL_MAX_UP"],
                "max_down": p["MPC_Z_VEL_MAX_DN"],
                "max_yaw_rate": math.radians(p["MPC_YAWRAUTO_MAX"]),
                "gain_xy": p["MPC_XY_P"],
                "gain_z": p["MPC_Z_P"],
            }
            cached = self._limits = (p, p.version, named, tuple(named.values()))
        row = self._targets
        i = self.index
        fast = row.fast
        unpowered = not self.armed or self.nav is _TERMINATION or self._remaining <= 0.0
        nav, sp = self.nav, self.setpoint
        if fast:  # the two frequent cases below as one row of plain floats
            if unpowered:
                row.write_row(i, (*_NO_TARGET, *cached[3]), False)
                return
            world = sp.__dict__.get("_world") if sp is not None else None
            if nav is _OFFBOARD and world is not None and not sp.has_accel:
                # the set point's own velocity (NaN -> 0, as set_row's nan_to_num)
                yaw = sp.yaw if math.isfinite(sp.yaw) or math.isfinite(sp.yaw_rate) else truth.yaw
                row.write_row(i, (world[0], world[1], world[2], num(world[3]), num(world[4]),
                                  num(world[5]), world[6], world[7], world[8], yaw,
                                  _finite(sp.yaw_rate, 0.0), *cached[3]), True)
                return
        limits = dict(cached[2])
        if unpowered:
            row.set_row(i, powered=False, **limits)
            return
        if nav is _OFFBOARD and sp is not None:
            if sp.has_accel:
                accel_axes = np.isfinite(sp.accel) & ~np.isfinite(sp.velocity)
                velocity = np.where(accel_axes, truth.velocity, sp.velocity)
            else:  # no axis follows an acceleration: the set point's own velocity
                velocity = sp.velocity
            yaw = sp.yaw if math.isfinite(sp.yaw) or math.isfinite(sp.yaw_rate) else truth.yaw
            row.set_row(i, position=sp.position, velocity=velocity, accel=sp.accel, yaw=yaw,
                        yaw_rate=_finite(sp.yaw_rate, 0.0), powered=True, **limits)
            return
        cruise = p["MPC_XY_CRUISE"] if self.cruise_speed is None else self.cruise_speed
        limits["max_xy"] = min(limits["max_xy"], cruise)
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
