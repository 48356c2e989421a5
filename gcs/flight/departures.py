"""Vehicles that leave the formation by themselves: their autopilot (a battery, offboard-loss or
geofence failsafe) or their link's watchdog landed or disarmed them while the supervisor was
flying them on set points.

Pure: :class:`DepartureWatch` is given, once a control step, the active vehicles' armed bits
and landed states (as last reported) and the supervisor's time, and says which of them have
left. A vehicle has left when its telemetry has shown, continuously for at least the debounce
time, that it is landing, on the ground, or disarmed. Only positive evidence counts, as a change
from what the same vehicle reported before:

- ``armed False`` counts only once the vehicle was seen armed (a link that never reports arming
  says False throughout, as MAVLink before the first HEARTBEAT or a telemetry source without the
  bit);
- ``LANDING`` or ``ON_GROUND`` count only once the vehicle was seen ``IN_AIR`` or
  ``TAKING_OFF`` (``UNKNOWN`` is no evidence either way: an autopilot without
  EXTENDED_SYS_STATE).

The supervisor judges only while its vehicles follow its set points and it is not landing them
itself (:class:`gcs.flight.losses.LossMixin`).

Arrays are over the vehicles given, in their order; landed states are the int8 codes of
:data:`LANDED_CODES`. Times are s on the supervisor's clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from links.base import LandedState, VehicleHandle

__all__ = ["LANDED_CODES", "Departure", "DepartureWatch", "FlightStateSource", "HandleStates"]

# LandedState -> int8 code, for whole-array work.
UNKNOWN, ON_GROUND, TAKING_OFF, IN_AIR, LANDING = 0, 1, 2, 3, 4
LANDED_CODES: dict[LandedState, int] = {
    LandedState.UNKNOWN: UNKNOWN, LandedState.ON_GROUND: ON_GROUND,
    LandedState.TAKING_OFF: TAKING_OFF, LandedState.IN_AIR: IN_AIR,
    LandedState.LANDING: LANDING,
}


class FlightStateSource(Protocol):
    def flight_states(self, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """The vehicles' newest reported armed bits ((N,) bool) and landed states ((N,) int8,
        :data:`LANDED_CODES`); a vehicle never heard: False and ``UNKNOWN``."""
        ...


class HandleStates:
    """:class:`FlightStateSource` over the handles' ``telemetry()`` (one call per vehicle: a
    bus handle's is an attribute read). The fast-time world has its own, on whole arrays."""

    def __init__(self, handles: Mapping[str, VehicleHandle]) -> None:
        self._handles = handles

    def flight_states(self, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        handles = self._handles
        tels = [handles[v].telemetry() for v in ids]
        n = len(tels)
        armed = np.fromiter((t is not None and t.armed for t in tels), dtype=bool, count=n)
        # Identity tests, not a dict: an enum's hash is a Python call per vehicle.
        g, a, lg, to = (LandedState.ON_GROUND, LandedState.IN_AIR, LandedState.LANDING,
                        LandedState.TAKING_OFF)
        landed = np.fromiter(
            (UNKNOWN if t is None else
             IN_AIR if (s := t.landed) is a else ON_GROUND if s is g else
             LANDING if s is lg else TAKING_OFF if s is to else UNKNOWN for t in tels),
            dtype=np.int8, count=n)
        return armed, landed


@dataclass(frozen=True)
class Departure:
    """One vehicle that left by itself.

    Attributes:
        vehicle_id: the mission's id.
        kind: ``"landing"``, ``"landed"`` (its landed state said so) or ``"disarmed"``.
        since_s: when the evidence began, s (supervisor's clock).
    """

    vehicle_id: str
    kind: str
    since_s: float

    def describe(self, mode: str | None = None) -> str:
        """Why, for the operator: ``landing by itself (mode LAND)``, ``disarmed by itself``."""
        text = f"{self.kind} by itself"
        if mode and mode != "UNKNOWN" and self.kind != "disarmed":
            text += f" (mode {mode})"
        return text


class DepartureWatch:
    """Debounced departures of the vehicles of ``roster`` (every vehicle of the mission).

    Args:
        roster: every vehicle id that may be judged.
        debounce_s: the evidence must hold this long, s, at every step judged in between.
    """

    def __init__(self, roster: Sequence[str], debounce_s: float = 1.0) -> None:
        self.debounce_s = float(debounce_s)
        self._index = {v: k for k, v in enumerate(roster)}
        n = len(self._index)
        self._seen_armed = np.zeros(n, dtype=bool)
        self._seen_flying = np.zeros(n, dtype=bool)
        self._since = np.full(n, math.nan)  # when each one's evidence began; NaN: none now
        self._rows_key: tuple[str, ...] | None = None
        self._rows = np.zeros(0, dtype=np.intp)

    def _rows_of(self, ids: Sequence[str]) -> np.ndarray:
        key = tuple(ids)  # the active list rarely changes: its rows are kept
        if key != self._rows_key:
            self._rows = np.fromiter((self._index[v] for v in key), dtype=np.intp,
                                     count=len(key))
            self._rows_key = key
        return self._rows

    def judge(self, now: float, ids: Sequence[str], armed: np.ndarray,
              landed: np.ndarray) -> list[Departure]:
        """The vehicles of ``ids`` that have left by ``now`` (s), given their armed bits
        ((N,) bool) and landed codes ((N,) int8) now. Each is reported once per spell of
        evidence; the caller takes it out of ``ids``."""
        if not len(ids):
            return []
        rows = self._rows_of(ids)
        armed = np.asarray(armed, dtype=bool)
        landed = np.asarray(landed)
        seen_armed = self._seen_armed[rows] | armed
        seen_flying = self._seen_flying[rows] | (landed == IN_AIR) | (landed == TAKING_OFF)
        self._seen_armed[rows] = seen_armed
        self._seen_flying[rows] = seen_flying
        down = seen_flying & ((landed == LANDING) | (landed == ON_GROUND))
        disarmed = seen_armed & ~armed
        evidence = down | disarmed
        since = self._since[rows]
        if not evidence.any():
            if not np.isnan(since).all():
                self._since[rows] = math.nan
            return []
        since = np.where(evidence, np.where(np.isnan(since), now, since), math.nan)
        self._since[rows] = since
        gone = np.flatnonzero(evidence & (now - since >= self.debounce_s - 1e-9))
        out = []
        for k in gone.tolist():
            kind = ("landing" if landed[k] == LANDING else "landed") if down[k] else "disarmed"
            out.append(Departure(ids[k], kind, float(since[k])))
            self._since[rows[k]] = math.nan
        return out

    def forget(self, vehicle_id: str) -> None:
        """Start ``vehicle_id`` afresh (it rejoins after a loss: what it said before counts
        no more)."""
        k = self._index.get(vehicle_id)
        if k is not None:
            self._seen_armed[k] = self._seen_flying[k] = False
            self._since[k] = math.nan
