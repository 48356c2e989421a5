"""Landing: everyone still flying is flown down under the safety filter, handed to the
autopilots to land, and disarmed if they do not disarm themselves; lost vehicles are told to
land too, without waiting on them (a mixin of :class:`gcs.flight.supervisor.Supervisor`).

The autopilots land the last ``LAND_HANDOVER_M`` straight down, so a vehicle whose spot (its
horizontal position) is over a lost vehicle, or over another one's spot, first moves aside under
the filter, at its height, to a clear spot (:mod:`gcs.flight.aside`), then comes down there.

Heights are world z, m; speeds m/s; times on the supervisor's clock, s.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

import numpy as np

from gcs.flight.aside import LandingSpots, SpotRules
from gcs.flight.losses import LOST_RADIUS_M
from gcs.formation.controller import saturate
from gcs.mission.status import Phase
from links.base import LandedState

if TYPE_CHECKING:
    from gcs.flight.supervisor import Supervisor  # (supervisor.py imports this module)

__all__ = ["LandingMixin", "MissionAborted"]

log = logging.getLogger(__name__)

LOST_LAND_TIMEOUT_S = 5.0  # how long a lost vehicle's land command may take before we give up
LAND_SPEED = 0.3  # m/s: the filtered descent before the autopilots land
LAND_HANDOVER_M = 0.25  # m above the floor: where the autopilots take the landing over
VERTICAL_GAIN = 2.0  # 1/s: vertical speed per metre from the target height (climb and descent)
ASIDE_SPEED = 0.3  # m/s: the horizontal move to a clear spot
ASIDE_GAIN = 2.0  # 1/s: horizontal speed per metre from the clear spot
ASIDE_TOLERANCE_M = 0.05  # m: a vehicle this close to its clear spot comes down


class MissionAborted(Exception):
    """The mission cannot go on; the message says why (names the vehicles concerned)."""


class LandingMixin:
    """The landing phase, for :class:`~gcs.flight.supervisor.Supervisor`."""

    async def land_all(self: Supervisor) -> None:
        self._landing = True  # from here on a vehicle comes down because we say so
        self.requests.close("the mission's goals are over: the swarm is landing")
        # Lost vehicles may still hear us (a one-way loss, a frozen link process that resumes):
        # tell them to land too, without waiting on them (bounded: they may never answer).
        lost = [v for v in self.handles if v in self._airborne and v in self.lost]
        self._airborne.difference_update(lost)
        reach = asyncio.ensure_future(self._all(
            "land (lost vehicle)", lost, lambda h: _bounded(h.land(), LOST_LAND_TIMEOUT_S))
        ) if lost else None
        try:
            await self._land_reachable()
        finally:
            if reach is not None:
                await reach

    async def _land_reachable(self: Supervisor) -> None:
        ids = [v for v in self.handles if v in self._airborne and v not in self.lost]
        if not ids:
            return
        self._publish(phase=Phase.LAND, message="landing")
        floor = float(self.mission.arena.lo[2])
        if self._velocity_control and self.control.safety_filter is not None:
            await self._filtered_descent(floor)
        await self._all("land", ids, lambda h: h.land())

        def landed(v: str) -> bool:
            tel = self._telemetry(v)
            if tel is None or not self.handles[v].connected():
                return True  # nothing more we can do for a silent vehicle
            if not tel.armed or tel.landed == LandedState.ON_GROUND:
                return True
            # Without a landed state (some autopilots), the floor decides.
            return tel.landed == LandedState.UNKNOWN and tel.position is not None and (
                tel.position[2] <= floor + 0.05)

        try:
            await self._descend(ids, landed)
        finally:
            self._airborne.difference_update(ids)

        # Autopilots disarm by themselves after landing (PX4 COM_DISARM_LAND); give them a
        # moment, then ask the ones still armed.
        def disarmed(v: str) -> bool:
            tel = self._telemetry(v)
            return tel is None or not tel.armed or not self.handles[v].connected()

        with contextlib.suppress(MissionAborted):
            await self._wait("disarm", 3.0, ids, disarmed)
        armed = [v for v in ids if not disarmed(v)]
        if armed:
            await self._all("disarm", armed, lambda h: h.disarm())
            await self._wait("disarm", 5.0, armed, disarmed)

    async def _filtered_descent(self: Supervisor, floor: float) -> None:
        """Fly the vehicles down under the safety filter to ``LAND_HANDOVER_M`` above the
        floor; the autopilots then land them the last bit. Gives up after half the landing
        timeout (they land from where they are)."""
        self._velocity_control = False
        deadline = self.clock.now() + 0.5 * self.mission.timeouts.land_s
        with contextlib.suppress(MissionAborted):  # everyone lost: nothing left to fly down
            await self._filtered_landing(floor, deadline)

    async def _filtered_landing(self: Supervisor, floor: float, deadline: float) -> bool:
        """Control steps of the filtered descent until every active vehicle is within the
        take-off tolerance of the handover height, and each one moved aside is on its clear
        spot; False if ``deadline`` (s, clock) came first. Without a vehicle to move aside,
        the same set points as :meth:`Supervisor._filtered_vertical` (straight down)."""
        target = floor + LAND_HANDOVER_M
        tol = self.rules.takeoff_tolerance_m
        safety = self.mission.safety
        arena = self.mission.arena
        spots = LandingSpots(SpotRules.of(safety, LOST_RADIUS_M), arena.lo, arena.hi, floor,
                             self.planner.config.obstacles)
        async for now in self._ticks():
            belief = self._sense(now)
            p = self.control.decision_positions(belief)
            lost = self._lost_obstacles()
            q = belief.positions  # what the set points steer: the spots are judged on it too
            chosen = len(spots.targets)
            aside = spots.update(belief.ids, q, np.array([o.center[:2] for o in lost]))
            off = np.zeros(len(p), dtype=bool)
            if aside is not None:
                moving = np.isfinite(aside[:, 0])
                off[moving] = np.hypot(*(aside[moving] - q[moving, :2]).T) > ASIDE_TOLERANCE_M
                if len(spots.targets) != chosen:
                    log.info("landing: moving aside to clear spots: %s", ", ".join(
                        f"{v} to ({x:.2f}, {y:.2f})" for v, (x, y) in spots.targets.items()))
            if not off.any() and np.all(np.abs(p[:, 2] - target) < tol):
                return True
            if now > deadline:
                self._left_over(belief.ids, off)
                return False
            nominal = np.zeros((len(belief.ids), 3))
            nominal[:, 2] = np.clip(VERTICAL_GAIN * (target - q[:, 2]),
                                    -LAND_SPEED, LAND_SPEED)
            if aside is not None:
                # Over its clear spot (kept there) it comes down; short of it, it holds its
                # height on the way: the autopilot's last bit is straight down from there.
                nominal[moving, :2] = saturate(ASIDE_GAIN * (aside[moving] - q[moving, :2]),
                                               ASIDE_SPEED)
                nominal[off, 2] = 0.0
            commands, report = self.control.hold(now, belief, nominal, lost, floor=False)
            for vid, u in zip(belief.ids, commands, strict=True):
                self.handles[vid].set_velocity(u)
            self.control.sent(self.clock.now() - now)
            self.control.observe(self._t(), Phase.LAND.value, None, belief, commands, None, report)
            self._safety_events(report)
            self._publish(force=False)
        return False  # pragma: no cover - the ticks never end

    def _left_over(self: Supervisor, ids: list[str], off: np.ndarray) -> None:
        """The landing's time is up with vehicles short of their clear spots: they are landed
        where they are (told in the log; their autopilots take over)."""
        if off.any():
            who = [v for v, o in zip(ids, off, strict=True) if o]
            log.warning("landing: %s not on a clear spot in time, landed where they are",
                        ", ".join(who))

    async def _descend(self: Supervisor, ids: list[str], landed: Callable[[str], bool]) -> None:
        """Control steps while the autopilots land ``ids``, until every one has landed."""
        deadline = self.clock.now() + self.mission.timeouts.land_s
        async for now in self._ticks():
            with contextlib.suppress(MissionAborted):  # everyone lost: nothing left to observe
                belief = self._sense(now)
                self.control.observe(self._t(), Phase.LAND.value, None, belief, None, None)
                self._safety_events(None)
            missing = [v for v in ids if not landed(v)]
            if not missing:
                return
            if now > deadline:
                raise MissionAborted(f"land: timed out after {self.mission.timeouts.land_s:g} s"
                                     f" waiting for {', '.join(missing)}")
            self._publish(force=False)


async def _bounded(coro: Awaitable[None], timeout_s: float) -> None:
    try:
        await asyncio.wait_for(coro, timeout_s)
    except TimeoutError:
        raise TimeoutError(f"no answer within {timeout_s:g} s") from None
