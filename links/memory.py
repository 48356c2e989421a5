"""A test double of :class:`links.base.Link`: vehicles that exist only as Python objects.

For code that runs on top of the vehicle interface and not on a protocol: the bus (its tests,
its bench, the demo link process behind ``gcs watch``), or anything else that needs vehicles
without sockets. A :class:`MemoryVehicle` sends whatever :meth:`MemoryVehicle.report` is given
through the link's state callbacks, records the set points and commands it receives, and can be
told to refuse a command (with the answer a vehicle would give) or to never answer it;
:meth:`MemoryLink.emit_event` plays the link's events. Time comes from the ``monotonic``
callable given to the link (e.g. :meth:`links.clock.ManualClock.now`). Nothing here flies: an
accepted command changes the newest snapshot at once and re-emits it (``arm`` -> armed,
``takeoff`` -> in the air, ``land`` -> mode LAND).
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Callable, Iterable

import numpy as np

from links.base import (
    CommandError,
    LandedState,
    Link,
    LinkCounters,
    LinkEvent,
    VehicleHandle,
    VehicleTelemetry,
)

__all__ = ["MemoryLink", "MemoryVehicle"]


class MemoryVehicle(VehicleHandle):
    """One in-memory vehicle, built by :class:`MemoryLink`.

    What it received: ``last_velocity`` (the newest set point, m/s world ENU, or None),
    ``setpoints`` (how many), ``commands`` (``(name, argument)`` in order; the argument is the
    take-off altitude in m, else None). What it does: ``refuse[command] = answer`` makes that
    command raise :class:`CommandError` with ``answer``; a command in ``hang`` never returns;
    ``slow[command] = s`` makes it take effect and return ``s`` seconds late (an autopilot
    answering late, or a resend that arrives late);
    ``is_connected`` is what :meth:`connected` says; ``on_setpoint`` is called with each set
    point.
    """

    def __init__(self, vehicle_id: str, link: MemoryLink) -> None:
        self.vehicle_id = vehicle_id
        self._link = link
        self._latest: VehicleTelemetry | None = None
        self.is_connected = True
        self.last_velocity: np.ndarray | None = None
        self.setpoints = 0
        self.commands: list[tuple[str, float | None]] = []
        self.refuse: dict[str, str] = {}
        self.hang: set[str] = set()
        self.slow: dict[str, float] = {}
        self.on_setpoint: Callable[[np.ndarray], None] | None = None

    def report(
        self,
        position: Iterable[float] | None = None,
        velocity: Iterable[float] | None = None,
        *,
        stamp_s: float | None = None,
        **fields: object,
    ) -> VehicleTelemetry:
        """Emit a new snapshot through the link and return it.

        ``position`` m and ``velocity`` m/s, world ENU; ``stamp_s`` (s, default: the link's
        clock) and any other :class:`VehicleTelemetry` field by keyword (``mode="OFFBOARD"``,
        ``battery_v=12.1``, ...); ``received_s`` is the link's clock.
        """
        now = self._link.monotonic()
        t = VehicleTelemetry(
            vehicle_id=self.vehicle_id,
            stamp_s=now if stamp_s is None else stamp_s,
            received_s=now,
            position=None if position is None else np.asarray(list(position), dtype=float),
            velocity=None if velocity is None else np.asarray(list(velocity), dtype=float),
            **fields,  # type: ignore[arg-type]
        )
        self._latest = t
        self._link._emit_state(t)
        return t

    def telemetry(self) -> VehicleTelemetry | None:
        return self._latest

    def connected(self) -> bool:
        return self.is_connected

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        self.last_velocity = np.array(velocity_enu, dtype=float)
        self.setpoints += 1
        if self.on_setpoint is not None:
            self.on_setpoint(self.last_velocity)

    async def _command(self, name: str, arg: float | None = None) -> None:
        self.commands.append((name, arg))
        if name in self.hang:
            await asyncio.Event().wait()
        if name in self.slow:
            await asyncio.sleep(self.slow[name])
        if name in self.refuse:
            raise CommandError(self.vehicle_id, name, self.refuse[name])

    async def arm(self) -> None:
        await self._command("arm")
        self._set(armed=True)

    async def disarm(self) -> None:
        await self._command("disarm")
        self._set(armed=False)

    async def takeoff(self, altitude_m: float) -> None:
        await self._command("takeoff", altitude_m)
        self._set(landed=LandedState.IN_AIR)

    async def start_velocity_control(self) -> None:
        await self._command("start_velocity_control")
        self._set(mode="OFFBOARD")

    async def hold(self) -> None:
        await self._command("hold")
        self._set(mode="HOLD")

    async def land(self) -> None:
        await self._command("land")
        self._set(mode="LAND")

    async def emergency_stop(self) -> None:
        await self._command("emergency_stop")
        self._set(armed=False)

    def _set(self, **changes: object) -> None:
        """Re-emit the newest snapshot with ``changes`` (a command's effect), stamped now."""
        t = self._latest
        if t is None:
            return
        now = self._link.monotonic()
        changes.update(stamp_s=now, received_s=now)
        self._latest = dataclasses.replace(t, **changes)  # type: ignore[arg-type]
        self._link._emit_state(self._latest)


class MemoryLink(Link):
    """A link whose vehicles are :class:`MemoryVehicle` objects, by mission id.

    ``monotonic`` is its clock, s (``stamp_s`` and ``received_s`` of every snapshot).
    ``start`` and ``close`` only set ``started``; nothing is opened.
    """

    def __init__(
        self,
        vehicle_ids: Iterable[str],
        uri: str = "memory://",
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.uri = uri
        self.monotonic = monotonic
        self._vehicles = {vid: MemoryVehicle(vid, self) for vid in vehicle_ids}
        self._counters = LinkCounters()
        self.started = False

    async def start(self) -> None:
        self.started = True

    async def close(self) -> None:
        self.started = False

    def vehicles(self) -> dict[str, VehicleHandle]:
        return dict(self._vehicles)

    def vehicle(self, vehicle_id: str) -> MemoryVehicle:
        return self._vehicles[vehicle_id]

    def counters(self) -> LinkCounters:
        return self._counters

    def emit_event(self, vehicle_id: str, event: LinkEvent, detail: str = "") -> None:
        """Report a link event (what a real link does when a vehicle goes silent or returns)."""
        if event is LinkEvent.VEHICLE_LOST and vehicle_id in self._vehicles:
            self._vehicles[vehicle_id].is_connected = False
        if event is LinkEvent.VEHICLE_BACK and vehicle_id in self._vehicles:
            self._vehicles[vehicle_id].is_connected = True
        self._emit_event(vehicle_id, event, detail)
