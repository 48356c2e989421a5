"""One vehicle reached through the bus: the :class:`links.base.VehicleHandle` that
:class:`gcs.bus.remote.BusFleet` hands out (the fleet's module docstring says what each call
does)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import zenoh

from gcs.bus.batch import setpoint_of
from gcs.bus.batch_columns import F_CONNECTED, MAX_SPEED_MS, StateColumns
from gcs.bus.schema import CommandName, VehicleState, encode
from links.base import CommandError, VehicleHandle, VehicleTelemetry

if TYPE_CHECKING:
    from gcs.bus.remote import BusFleet

__all__ = ["BusVehicleHandle"]


class BusVehicleHandle(VehicleHandle):
    """One vehicle reached through the bus. Built by :class:`BusFleet`."""

    def __init__(self, fleet: BusFleet, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self._fleet = fleet
        # Written by zenoh threads and the loop, read anywhere: single reference assignments.
        # The newest state is kept as its batch row and built only when asked for (`state`).
        self._state_obj: VehicleState | None = None
        self._row: tuple[StateColumns, int] | None = None
        self._has_state = False
        self._seq: int | None = None  # of the newest state
        self._stamp_s: float | None = None
        self._link_connected = True  # the newest state's `connected`
        self._telemetry: VehicleTelemetry | None = None
        self._alive_tokens = 0
        self._setpoint_seq = 0
        self._setpoint_pub: zenoh.Publisher | None = None
        self._json_source: str | None = None  # bridge named by the newest state on its own key
        self.link: str | None = None  # the bridge whose batches carry it, None: per-vehicle

    def telemetry(self) -> VehicleTelemetry | None:
        return self._telemetry

    @property
    def state(self) -> VehicleState | None:
        """The newest state message as received (with ``seq``, ``sent_s``, ``connected``)."""
        return self._state

    @property
    def _state(self) -> VehicleState | None:
        s, row = self._state_obj, self._row
        if s is None and row is not None:
            s = self._state_obj = row[0].state(row[1])
        return s

    @_state.setter
    def _state(self, s: VehicleState | None) -> None:
        self._state_obj, self._row, self._has_state = s, None, s is not None
        self._seq, self._stamp_s = getattr(s, "seq", None), getattr(s, "stamp_s", None)
        self._link_connected = bool(getattr(s, "connected", True))

    def _set_row(self, c: StateColumns, i: int, t: VehicleTelemetry) -> None:
        """Row ``i`` of a state batch is the newest state, ``t`` its telemetry."""
        self._state_obj, self._row, self._has_state = None, (c, i), True
        self._seq, self._stamp_s = c.seq[i], c.stamp_s[i]
        self._link_connected = bool(c.flags[i] & F_CONNECTED)
        self._telemetry = t

    def telemetry_age(self, now_s: float | None = None) -> float | None:
        """Age of the newest telemetry, s (fleet monotonic clock), None before any."""
        t = self._telemetry
        if t is None:
            return None
        return (self._fleet.monotonic() if now_s is None else now_s) - t.received_s

    @property
    def alive(self) -> bool:
        """A bridge serving this vehicle holds its liveliness token."""
        return self._alive_tokens > 0

    @property
    def states_dropped(self) -> dict[str, int]:
        """States of this vehicle not believed so far, by reason (:mod:`gcs.bus.trust`)."""
        return self._fleet.streams.dropped(self.vehicle_id)

    def diagnosis(self) -> str:
        """What the planner side sees missing ("" when nothing is). The link's own view (bytes
        received, addresses) stays with its bridge; this says how far the vehicle got."""
        t = self._telemetry
        if not self.alive:
            return "no link bridge serves it on the bus (is its link process up?)"
        if t is None:
            return "its link bridge is up but has published no state (the link has not heard it)"
        missing = []
        if not self.connected():
            missing.append("its state is stale or its link reports it lost")
        if t.position is None:
            missing.append("no position yet (no LOCAL_POSITION_NED, or not placed in the world)")
        if t.autopilot == "unknown":
            missing.append("autopilot unknown (no HEARTBEAT, or not recognised)")
        return "; ".join(missing)

    def connected(self) -> bool:
        t = self._telemetry
        if not self.alive or t is None or not self._has_state:
            return False
        fleet = self._fleet
        now = fleet.monotonic()
        if now - t.received_s > fleet.loss_timeout_s:
            return False
        # The link's own "lost", once believed (gcs.bus.trust): not a claim raced into the stream.
        return not fleet.streams.claims_down(self.vehicle_id, now)

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        """Send one set point, (3,) m/s world ENU: buffered for this step's batch of the
        vehicle's bridge, or published alone. Invalid values are counted and dropped."""
        fleet = self._fleet
        pub = self._setpoint_pub
        if pub is None:
            fleet.counters.count_drop("not_started")
            return
        try:
            a = velocity_enu
            if type(a) is not np.ndarray or a.shape != (3,):
                a = np.asarray(a, dtype=float).reshape(3)
            x, y, z = a.tolist()
            x, y, z = float(x), float(y), float(z)
            b = MAX_SPEED_MS
            if not (-b <= x <= b and -b <= y <= b and -b <= z <= b):  # False for NaN too
                raise ValueError(f"velocity {velocity_enu!r} is non-finite or beyond {b:g}")
        except Exception as e:  # NaN, wrong shape, absurd speed
            fleet.counters.count_drop("invalid_setpoint")
            fleet.log.warning(
                f"setpoint:{self.vehicle_id}",
                "set point for %s dropped: %s",
                self.vehicle_id,
                str(e)[:200],
            )
            return
        seq = self._setpoint_seq
        self._setpoint_seq = seq + 1
        link, state_seq, stamp = self.link, self._seq, self._stamp_s
        if link is not None and not fleet._closed and fleet._outbox.add(
                link, self.vehicle_id, (seq, x, y, z, fleet.wall(), state_seq, stamp)):
            return
        try:
            sp = setpoint_of(self.vehicle_id, seq, (x, y, z), fleet.wall(), state_seq, stamp)
        except Exception:  # the values were checked above
            fleet.counters.count_drop("invalid_setpoint")
            return
        try:
            pub.put(encode(sp))
            fleet.counters.count_published()
        except Exception as e:
            fleet.counters.count_publish_error()
            fleet.log.warning("setpoint-put", "set point publish failed: %s", e)

    async def arm(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.ARM)

    async def disarm(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.DISARM)

    async def takeoff(self, altitude_m: float) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.TAKEOFF, altitude_m=altitude_m)

    async def start_velocity_control(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.START_VELOCITY_CONTROL)

    async def hold(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.HOLD)

    async def land(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.LAND)

    async def emergency_stop(self) -> None:
        await self._fleet.command(self.vehicle_id, CommandName.EMERGENCY_STOP)

    async def explain(self) -> str:
        """This side's :meth:`diagnosis`, and the link's own (what it heard where), asked of the
        vehicle's bridge (bounded by the fleet's command timeout; a bridge that cannot answer
        leaves this side's view)."""
        mine = self.diagnosis()
        if not self.alive:
            return mine
        try:
            answer = await self._fleet.command(self.vehicle_id, CommandName.DIAGNOSE)
        except CommandError as e:
            return f"{mine} (its bridge did not say more: {e.result})" if mine else ""
        # The link's own view names what it heard where, which says more than this side's.
        return answer.detail.strip() or mine
