"""What the web page shows, held as plain JSON-ready values.

A source (:mod:`gcs.web.bus_source`, :mod:`gcs.web.replay`) writes into a :class:`ViewModel`
(mission geometry, vehicle rows, the status, events, path points, safety metrics); the server
sends :meth:`ViewModel.snapshot` to a page that connects and :meth:`ViewModel.take_update` to
every page at ~10 Hz. Everything held is bounded: paths keep ``max_path_points`` per vehicle
(points closer than ``path_step_m`` to the last one are skipped), the metric history keeps
``max_history`` samples, the event list ``max_events``.

Wire form (JSON, m world ENU, s):

- snapshot: ``{"type": "snapshot", "mode": "live"|"replay", "read_only": bool,
  "mission": MissionInfo | null, "paths": {id: [[x, y, z], ...]}, "history": [[t, sep, obs,
  wall], ...], ...update fields}``
- update: ``{"type": "update", "t": s, "vehicles": [row, ...], "status": SwarmStatus | null,
  "events": [event, ...] (the newest ``max_events``), "append": {"paths": {id: [[x,y,z],
  ...]}, "history": [[t, sep, obs, wall], ...]}, "replay": {...} | null}``, and
  ``"mission"`` when the geometry arrived or changed since the last update
- vehicle row: ``{"id", "position", "velocity", "mode", "armed", "battery_v",
  "battery_remaining", "link_quality", "age_s", "ok", "landed"}``
- event: ``{"n": serial, "t": s, "kind": str, "vehicle": id | null, "detail": str}``
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["PathRing", "ViewModel", "round_vectors", "wall_distance"]

Vec = Sequence[float]


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _r(v: Vec | None, nd: int = 3) -> list[float] | None:
    if v is None:
        return None
    # An array's own tolist() (a numpy scalar's round() is ten times a float's).
    to_list = getattr(v, "tolist", None)
    out = [round(x, nd) for x in (to_list() if to_list is not None else map(float, v))]
    return out if all(map(math.isfinite, out)) else None


def round_vectors(vectors: Sequence[Vec | None], nd: int = 3) -> list[list[float] | None]:
    """:func:`_r` of many 3-vectors at once (a swarm's positions: one numpy call, not a
    Python round per number); None and non-finite vectors give None."""
    if not vectors:
        return []
    a = np.full((len(vectors), 3), np.nan)
    given = [k for k, v in enumerate(vectors) if v is not None]
    if given:
        a[given] = [vectors[k] for k in given]
    ok = np.isfinite(a).all(axis=1).tolist()
    return [row if good else None for row, good in zip(np.round(a, nd).tolist(), ok,
                                                          strict=True)]


class PathRing:
    """A vehicle's newest ``size`` path points (m, world ENU) in one array, oldest first when
    read. An array, not a list per point: a thousand vehicles' paths are 1.5 million points,
    and as Python objects every full collection of the garbage collector walked them all."""

    __slots__ = ("_a", "_n", "_next", "last")

    def __init__(self, size: int) -> None:
        self._a = np.empty((max(1, size), 3))
        self._n = 0
        self._next = 0
        self.last: tuple[float, ...] | None = None  # the newest point

    def __len__(self) -> int:
        return self._n

    def append(self, p: tuple[float, ...]) -> None:
        self._a[self._next] = p
        self._next = (self._next + 1) % len(self._a)
        self._n = min(self._n + 1, len(self._a))
        self.last = p

    def tolist(self) -> list[list[float]]:
        """Every point, oldest first."""
        if self._n < len(self._a):
            return self._a[: self._n].tolist()
        return np.concatenate((self._a[self._next :], self._a[: self._next])).tolist()


def wall_distance(points: Iterable[Vec], lo: Vec, hi: Vec, floor: bool = False) -> float | None:
    """The smallest distance (m) from any of ``points`` to the room's sides and ceiling (and
    its floor with ``floor``), or None for no point. A point outside counts negative."""
    best: float | None = None
    for p in points:
        d = min(p[0] - lo[0], hi[0] - p[0], p[1] - lo[1], hi[1] - p[1], hi[2] - p[2])
        if floor:
            d = min(d, p[2] - lo[2])
        best = d if best is None else min(best, d)
    return best


class ViewModel:
    """The page's data. Written and read on the server's loop only."""

    def __init__(
        self,
        mode: str = "live",
        *,
        read_only: bool = False,
        max_path_points: int = 1500,
        path_step_m: float = 0.03,
        max_history: int = 1200,
        max_events: int = 50,
    ) -> None:
        self.mode = mode
        self.read_only = read_only
        self.max_path_points = max_path_points
        self.path_step_m = path_step_m
        self.max_history = max_history
        self.mission: dict[str, Any] | None = None
        self.vehicles: dict[str, dict[str, Any]] = {}
        self.status: dict[str, Any] | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=max_events)
        self.paths: dict[str, PathRing] = {}
        self.history: deque[list[float | None]] = deque(maxlen=max_history)
        self.replay: dict[str, Any] | None = None
        self.t = 0.0
        self._new_paths: dict[str, list[tuple[float, ...]]] = {}
        self._new_history: list[list[float | None]] = []
        self._event_serial = 0
        self._mission_changed = False

    # ---- writes (sources) ---------------------------------------------------------------------
    def set_mission(self, info: Mapping[str, Any] | None) -> None:
        """The mission's geometry, a :class:`gcs.bus.mission_info.MissionInfo` as a dict."""
        self.mission = dict(info) if info is not None else None
        self._mission_changed = True

    def set_vehicle(self, row: Mapping[str, Any], rounded: bool = False) -> None:
        """One vehicle's row (see the module docstring); ``row["id"]`` names it. ``rounded``:
        its position and velocity are already lists rounded to mm (:func:`round_vectors`),
        and the row (a dict of the caller's own) is held as it is."""
        if rounded and isinstance(row, dict):
            self.vehicles[str(row["id"])] = row
            return
        row = dict(row)
        if not rounded:
            row["position"] = _r(row.get("position"))
            row["velocity"] = _r(row.get("velocity"))
        self.vehicles[str(row["id"])] = row

    def refresh_vehicle(self, vid: str, ok: bool, age_s: float) -> None:
        """Only the link state and the age of ``vid``'s row (its state is unchanged)."""
        row = self.vehicles.get(vid)
        if row is not None:
            row["ok"], row["age_s"] = ok, age_s

    def set_status(self, status: Mapping[str, Any] | None) -> None:
        """The swarm's status (a :class:`gcs.bus.schema.SwarmStatus` as a dict); a changed
        phase or goal becomes an event of the page's own (``phase`` / ``goal``)."""
        old = self.status
        self.status = dict(status) if status is not None else None
        if self.status is None:
            return
        if old is None or old.get("phase") != self.status.get("phase"):
            self.add_event("phase", None, str(self.status.get("phase")))
        goal = self.status.get("goal")
        if goal is not None and (old is None or old.get("goal") != goal):
            src = self.status.get("goal_source") or "mission"
            idx, total = self.status.get("goal_index"), self.status.get("goals_total")
            which = f"goal {idx + 1}/{total}" if idx is not None and total else "goal"
            self.add_event("goal", None, f"{which} [{', '.join(f'{v:.2f}' for v in goal)}] "
                                         f"from {src}")

    def add_event(self, kind: str, vehicle: str | None, detail: str, t: float | None = None
                  ) -> None:
        self._event_serial += 1
        self.events.append({"n": self._event_serial, "t": round(self.t if t is None else t, 2),
                            "kind": kind, "vehicle": vehicle, "detail": detail[:300]})

    def add_path_point(self, vid: str, position: Vec | None, rounded: bool = False) -> None:
        """Extend ``vid``'s path with ``position`` (m) unless it is within ``path_step_m`` of
        the last point; ``rounded``: it is a list rounded to mm already."""
        r = position if rounded else _r(position)
        if r is None:
            return
        p = tuple(r)
        path = self.paths.get(vid)
        if path is None:
            path = self.paths[vid] = PathRing(self.max_path_points)
        if path.last is not None and math.dist(path.last, p) < self.path_step_m:
            return
        path.append(p)
        self._new_paths.setdefault(vid, []).append(p)

    def add_metrics(self, t: float, separation: float | None, obstacle: float | None,
                    wall: float | None) -> None:
        """One sample of the strip charts: t (s) and the three distances now (m)."""
        row = [round(t, 2)] + [None if (v := _finite(x)) is None else round(v, 3)
                               for x in (separation, obstacle, wall)]
        self.history.append(row)
        self._new_history.append(row)

    def clear_tracks(self) -> None:
        """Forget paths, metrics and events (a replay that seeks rebuilds them)."""
        self.paths.clear()
        self.history.clear()
        self.events.clear()
        self._new_paths.clear()
        self._new_history.clear()

    # ---- reads (server) -----------------------------------------------------------------------
    def _common(self) -> dict[str, Any]:
        return {
            "t": round(self.t, 2),
            "vehicles": [self.vehicles[k] for k in sorted(self.vehicles)],
            "status": self.status,
            "events": list(self.events),
            "replay": self.replay,
        }

    def snapshot(self) -> dict[str, Any]:
        """Everything, for a page that just connected."""
        return {
            "type": "snapshot",
            "mode": self.mode,
            "read_only": self.read_only,
            "mission": self.mission,
            "paths": {k: v.tolist() for k, v in self.paths.items()},
            "history": list(self.history),
            **self._common(),
        }

    def take_update(self) -> dict[str, Any]:
        """The state now plus path points and metric samples added since the last call."""
        out = {"type": "update", **self._common(),
               "append": {"paths": self._new_paths, "history": self._new_history}}
        if self._mission_changed:  # the geometry came after the page connected
            out["mission"] = self.mission
            self._mission_changed = False
        self._new_paths = {}
        self._new_history = []
        return out
