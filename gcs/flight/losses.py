"""Vehicle loss, once a control step: silent vehicles, ended tracks, vehicles that left by
themselves, and lost vehicles heard again (a mixin of :class:`gcs.flight.supervisor.Supervisor`).

A vehicle that is not ``connected()`` (silent for the link's timeout) or whose estimator track
ended leaves the formation at once, and the planner reallocates the others to an N-1 formation
on the same step. Its failsafe makes it hold and land where it is, so until it is heard again
the spot where it was last seen is an obstacle to the others (a small sphere). If it is heard
again it is told to hold and land, or rejoins when the mission says ``timeouts.rejoin: true``.

A vehicle that leaves by itself (:mod:`gcs.flight.departures`: its autopilot's failsafe or its
link's watchdog lands or disarms it while it flies on our set points) leaves the same way, with
the reason in its ``vehicle_lost`` event. It stays out for the rest of the mission, whatever it
does next: it is never taken back nor commanded again (its autopilot has taken it over; an
operator may fly it by hand), and stays an obstacle where it is last heard of. The run is then
not ``completed`` (``outcome: vehicles left``).

Positions are world ENU, m; times s on the supervisor's clock.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable
from typing import TYPE_CHECKING

import numpy as np

from gcs.formation.obstacles import Sphere
from gcs.mission.status import MissionEvent
from links.base import CommandError, VehicleHandle

if TYPE_CHECKING:
    from gcs.flight.supervisor import Supervisor  # (supervisor.py imports this module)

__all__ = ["LOST_INFLUENCE_M", "LOST_RADIUS_M", "LossMixin"]

LOST_RADIUS_M = 0.15  # a lost vehicle, as an obstacle: about a Crazyflie's size plus margin
LOST_INFLUENCE_M = 0.6  # its d_0
BACK_FRESH_S = 0.5  # s: a lost vehicle is back once its telemetry is this fresh again


class LossMixin:
    """Loss, departures and return, for :class:`~gcs.flight.supervisor.Supervisor`."""

    def _check_losses(self: Supervisor, now: float) -> None:
        gone = self._links.sweep(self.clock.now()).union(self.estimator.ended(now))
        left = [vid for vid in self.active if vid in gone] if gone else []
        self.active[:] = [vid for vid in self.active if vid not in gone] if left else self.active
        for vid in left:
            self.lost.add(vid)
            self.tracker.vehicles_lost.append(vid)
            self._event(MissionEvent.VEHICLE_LOST, "left the formation", vid)
        if self._velocity_control and not self._landing:
            self._check_departures(now)
        lost = self.lost.difference(self.departed) if self.departed else self.lost
        for vid in sorted(lost):
            h = self.handles[vid]
            tel = h.telemetry()
            if h.connected() and tel is not None and now - tel.received_s < BACK_FRESH_S:
                self.lost.discard(vid)
                self.estimator.forget(vid)  # its old track ended; the next sample starts anew
                if self.mission.timeouts.rejoin:
                    self.active.append(vid)
                    self._departures.forget(vid)
                    self._event(MissionEvent.VEHICLE_BACK, "rejoins the formation", vid)
                    self._background(self._guard(h.start_velocity_control(), vid))
                else:
                    self._event(MissionEvent.VEHICLE_BACK, "told to hold and land", vid)
                    self._background(self._hold_and_land(h))

    def _check_departures(self: Supervisor, now: float) -> None:
        """Take out of the formation the vehicles that left by themselves (landing, on the
        ground or disarmed for the debounce time, while flying on our set points)."""
        if not self.active:
            return
        armed, landed = self._flight_states.flight_states(self.active)
        gone = self._departures.judge(now, self.active, armed, landed)
        if not gone:
            return
        out = {d.vehicle_id for d in gone}
        self.active[:] = [vid for vid in self.active if vid not in out]
        for d in gone:
            tel = self.handles[d.vehicle_id].telemetry()
            why = d.describe(tel.mode if tel is not None else None)
            self.departed[d.vehicle_id] = why
            self.lost.add(d.vehicle_id)
            self._airborne.discard(d.vehicle_id)  # its autopilot has it: never commanded again
            self.tracker.vehicles_lost.append(d.vehicle_id)
            self.tracker.departed.append(f"{d.vehicle_id}: {why}")
            self._event(MissionEvent.VEHICLE_LOST, f"left the formation: {why}", d.vehicle_id)

    def _lost_obstacles(self: Supervisor) -> tuple[Sphere, ...]:
        """Where each lost vehicle was last seen, as a sphere the others keep away from."""
        out = []
        for vid in sorted(self.lost):
            tel = self.handles[vid].telemetry()
            if tel is not None and tel.position is not None and np.all(np.isfinite(tel.position)):
                out.append(Sphere(tuple(float(x) for x in tel.position), LOST_RADIUS_M,
                                  influence=LOST_INFLUENCE_M))
        return tuple(out)

    def _background(self: Supervisor, coro: Awaitable[None]) -> None:
        """Run ``coro`` (a vehicle's commands) beside the control loop, at most
        ``max_concurrent_commands`` of them at once."""
        task = asyncio.ensure_future(self._gated(coro))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _gated(self: Supervisor, coro: Awaitable[None]) -> None:
        try:
            async with self._command_gate:
                await coro
        finally:
            close = getattr(coro, "close", None)
            if close is not None:  # cancelled while it waited: it never started
                close()

    async def _guard(self: Supervisor, coro: Awaitable[None], vid: str) -> None:
        try:
            await coro
        except CommandError as exc:
            self._event(MissionEvent.COMMAND_FAILED, str(exc), vid)

    async def _hold_and_land(self: Supervisor, h: VehicleHandle) -> None:
        with contextlib.suppress(CommandError):
            await h.hold()
        with contextlib.suppress(CommandError):
            await h.land()
