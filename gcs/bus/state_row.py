"""One row of a decoded state batch read as a :class:`~gcs.bus.schema.VehicleState`, without
building one: what the bus's readers that keep the newest state per vehicle (``gcs watch``,
the web view) hold.

A thousand vehicles' batches are ten thousand rows a second; a ``VehicleState`` per row cost
the web view about 5 % of a core on zenoh's thread, most of it for states replaced before
anyone looked at them. A :class:`StateRow` is two references; each field is read from the
batch's columns (already checked, :func:`gcs.bus.batch_columns.decode_state_columns`) when
asked for. Units and frames are :class:`VehicleState`'s (m, m/s world ENU, V, s).
"""

from __future__ import annotations

from gcs.bus.batch_columns import (
    F_ARMED,
    F_BATTERY_REM,
    F_BATTERY_V,
    F_CONNECTED,
    F_POSITION,
    F_VELOCITY,
    StateColumns,
)
from gcs.bus.schema import VehicleState
from links.base import LandedState

__all__ = ["StateRow", "StateView"]


class StateRow:
    """Row ``i`` of ``columns``, with :class:`VehicleState`'s field names (read-only)."""

    __slots__ = ("_c", "_i")

    def __init__(self, columns: StateColumns, i: int) -> None:
        self._c = columns
        self._i = i

    @property
    def vehicle_id(self) -> str:
        return self._c.ids[self._i]

    @property
    def source(self) -> str:
        return self._c.source

    @property
    def seq(self) -> int:
        return self._c.seq[self._i]

    @property
    def stamp_s(self) -> float:
        return self._c.stamp_s[self._i]

    @property
    def sent_s(self) -> float:
        return self._c.sent_s

    @property
    def position(self) -> tuple[float, float, float] | None:
        c, i = self._c, self._i
        return tuple(c.position[i].tolist()) if c.flags[i] & F_POSITION else None

    @property
    def velocity(self) -> tuple[float, float, float] | None:
        c, i = self._c, self._i
        return tuple(c.velocity[i].tolist()) if c.flags[i] & F_VELOCITY else None

    @property
    def battery_v(self) -> float | None:
        c, i = self._c, self._i
        return c.battery_v[i] if c.flags[i] & F_BATTERY_V else None

    @property
    def battery_remaining(self) -> float | None:
        c, i = self._c, self._i
        return c.battery_remaining[i] if c.flags[i] & F_BATTERY_REM else None

    @property
    def armed(self) -> bool:
        return bool(self._c.flags[self._i] & F_ARMED)

    @property
    def connected(self) -> bool:
        return bool(self._c.flags[self._i] & F_CONNECTED)

    @property
    def mode(self) -> str:
        return self._c.modes[self._i]

    @property
    def landed(self) -> LandedState:
        return self._c.landed[self._i]

    @property
    def link_quality(self) -> float:
        return self._c.link_quality[self._i]

    @property
    def autopilot(self) -> str:
        return self._c.autopilots[self._i]


StateView = VehicleState | StateRow  # what a reader of the newest states holds per vehicle
