"""One MAVLink vehicle as the service sees it: telemetry in the planning frame, commands, and the
velocity set-point stream.

A thin handle: the state (telemetry, routing, set points, commands in flight) lives in the link's
sans-IO core (:mod:`links.mavlink.core`); this class asks it for snapshots at the clock's time,
hands it set points, and turns the autopilot strategies' intentions (:mod:`.autopilots`) into
commands that the link (:mod:`links.mavlink.link`) runs. Why the set-point stream is bounded:
:mod:`links.mavlink.setpoints`. Everything runs on the event loop's thread.

A command returns when the vehicle accepted it, or when its telemetry shows the command's
effect (the ack was lost, or the vehicle was in that state already), and raises after a bounded
number of resends at growing intervals (:mod:`links.mavlink.commands`); every command the
handle sends may be sent twice without harm.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

import numpy as np

from links.base import CommandError, VehicleHandle, VehicleTelemetry
from links.mavlink.autopilots import AutopilotStrategy, UnsupportedOperation
from links.mavlink.commands import CommandStats
from links.mavlink.messages import mavlink
from links.mavlink.state import VehicleState

if TYPE_CHECKING:
    from links.mavlink.link import MavlinkLink  # (link.py imports this module)

__all__ = ["MavlinkVehicle"]

MSG = mavlink
HOME_POLL_S = 0.05


class MavlinkVehicle(VehicleHandle):
    """A vehicle behind a MAVLink link, matched by system id.

    Args:
        link: the link that serves it (its core holds the vehicle's state).
        vehicle_id: the mission's id.
    """

    def __init__(self, link: MavlinkLink, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self._link = link
        self._core = link.core
        self._clock = link.clock
        self._state: VehicleState = link.core.vehicle(vehicle_id)
        self.system_id = self._state.system_id

    # ---- telemetry -------------------------------------------------------------------------

    def telemetry(self) -> VehicleTelemetry | None:
        return self._state.snapshot(self._clock.now())

    def connected(self) -> bool:
        return self._state.connected(self._clock.now())

    @property
    def strategy(self) -> AutopilotStrategy | None:
        """The autopilot's strategy (from its HEARTBEAT), None before one arrived."""
        return self._state.telemetry.strategy

    @property
    def home_amsl_m(self) -> float | None:
        """Home altitude above mean sea level, m, once the vehicle reported it."""
        return self._state.telemetry.home_amsl_m

    @property
    def setpoints_sent(self) -> int:
        return self._state.setpoints.sent

    @property
    def command_stats(self) -> CommandStats:
        """Attempts and answers of this vehicle's commands so far (resends, acks, confirmations
        by telemetry, refusals counted as "already", timeouts)."""
        return self._state.commands.stats

    async def wait_home_amsl(self, timeout_s: float) -> float | None:
        """The home altitude (AMSL, m), waiting up to ``timeout_s`` for it; None if it never
        came."""
        clock = self._clock
        deadline = clock.now() + timeout_s
        while self.home_amsl_m is None and clock.now() < deadline:
            await clock.sleep_until(min(deadline, clock.now() + HOME_POLL_S))
        return self.home_amsl_m

    # ---- commands --------------------------------------------------------------------------

    async def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG ``command`` with up to 7 params; raises CommandError/CommandTimeout."""
        padded = (tuple(float(p) for p in params) + (0.0,) * 7)[:7]
        await self._link.run_command(self.vehicle_id, command, padded)  # type: ignore[arg-type]

    async def _strategy_call(
        self, what: str, call: Callable[[AutopilotStrategy], Awaitable[None]]
    ) -> None:
        strategy = self.strategy
        if strategy is None:
            raise CommandError(self.vehicle_id, what, "autopilot unknown (no HEARTBEAT yet)")
        try:
            await call(strategy)
        except UnsupportedOperation as e:
            raise CommandError(self.vehicle_id, what, str(e)) from None

    async def arm(self) -> None:
        await self.command(MSG.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def disarm(self) -> None:
        self.stop_setpoints()
        await self.command(MSG.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def takeoff(self, altitude_m: float) -> None:
        """Accepted take-off to ``altitude_m`` m above the take-off point (returns on the
        autopilot's acceptance, or once telemetry shows the take-off under way: the landed
        state, PX4's TAKEOFF mode or a 0.1 m climb; not on reaching the altitude: watch
        telemetry for that)."""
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
        self._core.set_velocity(self.vehicle_id, velocity_enu, self._clock.now())
        self._link.flush()

    def stop_setpoints(self) -> None:
        self._core.stop_setpoints(self.vehicle_id)

    def streaming(self) -> bool:
        """Whether set points are currently being (re-)sent."""
        return self._state.setpoints.setpoint is not None

    async def with_zero_velocity_stream(
        self, lead_s: float, action: Callable[[], Awaitable[None]]
    ) -> None:
        """Stream zero velocity for ``lead_s`` s, then run ``action`` while streaming on; the
        keep-alive window starts when ``action`` ends."""
        clock = self._clock
        self._core.begin_zero_stream(self.vehicle_id, clock.now())
        self._link.flush()
        try:
            await clock.sleep_until(clock.now() + lead_s)
            await action()
        finally:
            self._core.end_zero_stream(self.vehicle_id, clock.now())
