"""One world frame for every MAVLink vehicle of a process: where each vehicle's local NED origin
lies in the world (the mission's ENU frame, metres).

Real autopilots report LOCAL_POSITION_NED relative to their own EKF origin, and no two vehicles
share one. A :class:`WorldFrame` places each vehicle's origin in the world by the first rule
that applies, in this order:

1. **fixed**: the vehicle's origin is given (a mission's ``vehicles[k].origin``, or the link's
   ``origins`` option): world ENU metres, used as is, nothing needs to be reported (indoor
   setups where every vehicle shares a motion-capture frame);
2. **datum**: the world frame's geodetic datum is given (a mission's ``arena.datum``: the
   latitude, longitude and altitude of world (0, 0, 0)): the vehicle's reported origin
   (GPS_GLOBAL_ORIGIN, else derived from HOME_POSITION) converted to ENU relative to the datum
   (exact WGS84, :func:`links.mavlink.coordinates.enu_of`);
3. **anchor**: one vehicle (the mission's first MAVLink vehicle) is taken to stand at a given
   world point when it first reports a position (its mission ``start``): its origin is that point
   minus its first local position; every other vehicle's origin is the anchor's plus the ENU of
   the vehicle's reported origin relative to the anchor's reported origin. With no anchor named
   (the Python API without a mission), the first vehicle to report an origin is the anchor and
   its local origin is world (0, 0, 0).

Until a vehicle is placed, :meth:`WorldFrame.placement` is None and :meth:`WorldFrame.problem`
says why (for the connect diagnosis); the link publishes its position as None meanwhile, so
nothing is ever planned from a guessed (0, 0, 0). Once placed, a vehicle's origin is fixed for
the life of the object: a later report that moves it by more than ``tolerance_m`` (default
0.05 m) is returned as a warning text by :meth:`WorldFrame.report_origin` and never applied
(re-placing a flying vehicle would make it jump in the planner's view).

Pure state, no clock, no I/O. Not thread-safe: every link of a process runs on one event loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from links.mavlink.coordinates import Geodetic, enu_of

__all__ = ["ORIGIN_TOLERANCE_M", "Anchor", "Placement", "WorldFrame"]

ORIGIN_TOLERANCE_M = 0.05  # a re-reported origin that moved more than this is a warning
ORIGIN_SOURCES = "GPS_GLOBAL_ORIGIN or HOME_POSITION"


def _vec3(value: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected 3 numbers (x, y, z in m), got {value!r}") from None
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: expected finite numbers, got {list(v)}")
    return v


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


@dataclass(frozen=True)
class Anchor:
    """The vehicle the anchor rule places first.

    Attributes:
        vehicle_id: the anchor vehicle.
        start_enu: (3,) m, world ENU point where the anchor stands at its first local position.
    """

    vehicle_id: str
    start_enu: tuple[float, float, float]

    def __post_init__(self) -> None:
        start = _vec3(self.start_enu, f"anchor {self.vehicle_id} start")
        object.__setattr__(self, "start_enu", tuple(float(x) for x in start))


@dataclass(frozen=True, eq=False)
class Placement:
    """Where one vehicle's local NED origin lies in the world.

    Attributes:
        origin_enu: (3,) m, world ENU position of the vehicle's local NED origin.
        how: which rule placed it, for the operator (empty for the local-is-world default).
    """

    origin_enu: np.ndarray
    how: str


class WorldFrame:
    """The placement of every vehicle's local origin in the world (see the module's rules).

    Args:
        datum: geodetic position of world ENU (0, 0, 0) (rule 2), or None.
        fixed: vehicle id -> (3,) world ENU origin, m (rule 1).
        anchor: the anchor vehicle and its world start (rule 3); None: the first vehicle to
            report an origin is the anchor, its origin at world (0, 0, 0).
        tolerance_m: a re-reported origin that moved more than this (m) is a warning.
    """

    def __init__(
        self,
        *,
        datum: Geodetic | None = None,
        fixed: Mapping[str, Sequence[float] | np.ndarray] | None = None,
        anchor: Anchor | None = None,
        tolerance_m: float = ORIGIN_TOLERANCE_M,
    ) -> None:
        if datum is not None and not isinstance(datum, Geodetic):
            raise ValueError(f"datum: expected a Geodetic, got {datum!r}")
        if anchor is not None and not isinstance(anchor, Anchor):
            raise ValueError(f"anchor: expected an Anchor, got {anchor!r}")
        if not (
            isinstance(tolerance_m, (int, float)) and math.isfinite(tolerance_m) and tolerance_m > 0
        ):
            raise ValueError(f"tolerance_m: expected a positive number, got {tolerance_m!r}")
        self.datum = datum
        self.anchor = anchor
        self.tolerance_m = float(tolerance_m)
        self._local_is_world = False
        self._fixed: dict[str, np.ndarray] = {}
        self._placed: dict[str, Placement] = {}
        self._reported: dict[str, Geodetic] = {}  # newest report, until it is locked
        self._locked: dict[str, Geodetic] = {}  # the report a placement was computed from
        self._warned: dict[str, Geodetic] = {}  # the last origin a warning was given for
        self._first_local: dict[str, np.ndarray] = {}  # ENU of the first local position, m
        self._implicit_anchor: str | None = None
        for vehicle_id, origin in (fixed or {}).items():
            self.add_fixed(vehicle_id, origin)

    @classmethod
    def local_is_world(
        cls, fixed: Mapping[str, Sequence[float] | np.ndarray] | None = None
    ) -> WorldFrame:
        """The frame of a link given no world frame: each vehicle's origin is ``fixed[id]`` or
        world (0, 0, 0), placed at once (the behaviour before world frames existed; right for
        one vehicle, or vehicles that truly share an origin, wrong for several GPS vehicles)."""
        frame = cls(fixed=fixed)
        frame._local_is_world = True
        return frame

    # ---- configuration ---------------------------------------------------------------------

    def add_fixed(self, vehicle_id: str, origin: Sequence[float] | np.ndarray) -> None:
        """Fix ``vehicle_id``'s origin at ``origin`` (world ENU, m). ValueError if it is
        already placed elsewhere."""
        o = _vec3(origin, f"vehicle {vehicle_id} origin")
        placed = self._placed.get(vehicle_id)
        if placed is not None and float(np.linalg.norm(placed.origin_enu - o)) > 1e-9:
            raise ValueError(
                f"vehicle {vehicle_id}: origin {_fmt(o)} given, but it is placed "
                f"at {_fmt(placed.origin_enu)} already ({placed.how})"
            )
        self._fixed[vehicle_id] = o

    def rule(self) -> str:
        """The rule that places vehicles without a fixed origin, in one line."""
        if self._local_is_world:
            return "each vehicle's local origin is world (0, 0, 0) (no world frame given)"
        if self.datum is not None:
            return f"reported origins relative to the datum {self.datum}"
        if self.anchor is not None:
            a = self.anchor
            return (
                f"anchor {a.vehicle_id} stands at {_fmt(np.asarray(a.start_enu))} at its "
                f"first position; the others from their origins relative to its origin"
            )
        return (
            "the first vehicle to report an origin has its origin at world (0, 0, 0); "
            "the others from their origins relative to its origin"
        )

    # ---- reports ---------------------------------------------------------------------------

    def anchor_id(self) -> str | None:
        """The anchor vehicle (named, or the first to report an origin), None before."""
        if self.datum is not None or self._local_is_world:
            return None
        if self.anchor is not None:
            return self.anchor.vehicle_id
        return self._implicit_anchor

    def report_origin(self, vehicle_id: str, origin: Geodetic) -> str | None:
        """The vehicle reports its local origin's geodetic position. Returns a warning text
        when an origin already in use moved by more than the tolerance (not applied), else
        None."""
        if not isinstance(origin, Geodetic):
            raise ValueError(f"vehicle {vehicle_id}: expected a Geodetic origin, got {origin!r}")
        if (
            self.anchor is None
            and self.datum is None
            and self._implicit_anchor is None
            and not self._local_is_world
        ):
            self._implicit_anchor = vehicle_id
        if vehicle_id == self.anchor_id() and vehicle_id not in self._locked:
            # The anchor's origin is the reference of every other vehicle: use the first one.
            self._locked[vehicle_id] = origin
        used = self._locked.get(vehicle_id)
        if used is None:
            self._reported[vehicle_id] = origin
            return None
        if origin == used:  # the origin in use, streamed again
            return None
        moved = float(np.linalg.norm(enu_of(origin.lat_deg, origin.lon_deg, origin.alt_m, used)))
        if moved <= self.tolerance_m:
            return None
        last = self._warned.get(vehicle_id)
        if (
            last is not None
            and float(np.linalg.norm(enu_of(origin.lat_deg, origin.lon_deg, origin.alt_m, last)))
            <= self.tolerance_m
        ):
            return None  # the same moved origin again: warned already
        self._warned[vehicle_id] = origin
        return (
            f"reported origin {origin} is {moved:.2f} m from the one in use {used} "
            f"(more than {self.tolerance_m:g} m); not applied: the world frame stays fixed"
        )

    def report_local_position(
        self, vehicle_id: str, local_enu: Sequence[float] | np.ndarray
    ) -> None:
        """The vehicle's local position, ENU m relative to its own origin; only the first one
        is kept (the anchor is taken to stand at its start at that moment)."""
        if vehicle_id not in self._first_local:
            self._first_local[vehicle_id] = _vec3(local_enu, f"vehicle {vehicle_id} position")

    # ---- answers ---------------------------------------------------------------------------

    def placement(self, vehicle_id: str) -> Placement | None:
        """Where ``vehicle_id``'s local origin lies (fixed once known), or None: not yet."""
        placed = self._placed.get(vehicle_id)
        if placed is None:
            placed = self._place(vehicle_id)
            if placed is not None:
                self._placed[vehicle_id] = placed
        return placed

    def origin_enu(self, vehicle_id: str) -> np.ndarray | None:
        """(3,) m, the world ENU position of ``vehicle_id``'s local origin, or None."""
        placed = self.placement(vehicle_id)
        return None if placed is None else placed.origin_enu.copy()

    def problem(self, vehicle_id: str) -> str | None:
        """Why ``vehicle_id`` is not placed yet (one short phrase), None once it is."""
        if self.placement(vehicle_id) is not None:
            return None
        own = f"waiting for its origin ({ORIGIN_SOURCES})"
        if self.datum is not None:
            return own
        anchor = self.anchor_id()
        if anchor is None:
            return own
        if vehicle_id == anchor:
            return "waiting for its first local position (it is the anchor, placed at its start)"
        if vehicle_id not in self._reported:
            return own
        if anchor not in self._locked:
            return f"waiting for the anchor {anchor}'s origin ({ORIGIN_SOURCES})"
        return f"waiting for the anchor {anchor}'s first local position"

    def _place(self, vid: str) -> Placement | None:
        fixed = self._fixed.get(vid)
        if fixed is not None:  # (said only of a real world frame: the default stays quiet)
            how = "" if self._local_is_world else "origin fixed by the mission"
            return Placement(fixed.copy(), how)
        if self._local_is_world:
            return Placement(np.zeros(3), "")
        if self.datum is not None:
            geo = self._reported.get(vid)
            if geo is None:
                return None
            self._lock(vid, geo)
            return Placement(
                self._enu(geo, self.datum), f"its origin {geo} relative to the datum {self.datum}"
            )
        anchor = self.anchor_id()
        if anchor is None:
            return None
        if vid == anchor:
            return self._place_anchor(vid)
        geo, ref = self._reported.get(vid), self._locked.get(anchor)
        if geo is None or ref is None:
            return None
        base = self.placement(anchor)
        if base is None:
            return None
        self._lock(vid, geo)
        return Placement(
            base.origin_enu + self._enu(geo, ref),
            f"its origin {geo} relative to the anchor {anchor}'s {ref}",
        )

    def _place_anchor(self, vid: str) -> Placement | None:
        if self.anchor is None:  # implicit: the first to report, origin at world zero
            return Placement(
                np.zeros(3), "first vehicle to report an origin: its origin is world (0, 0, 0)"
            )
        first = self._first_local.get(vid)
        if first is None:
            return None
        start = np.asarray(self.anchor.start_enu, dtype=float)
        return Placement(
            start - first,
            f"anchor: at its start {_fmt(start)} when it first "
            f"reported local position {_fmt(first)}",
        )

    def _lock(self, vid: str, geo: Geodetic) -> None:
        self._locked[vid] = geo
        self._reported.pop(vid, None)

    @staticmethod
    def _enu(geo: Geodetic, ref: Geodetic) -> np.ndarray:
        return np.asarray(enu_of(geo.lat_deg, geo.lon_deg, geo.alt_m, ref), dtype=float)
