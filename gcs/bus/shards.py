"""The planner's view of its link processes (shards): which vehicles each serves, how fresh
their telemetry is, and whether one falls behind (pure state; :class:`gcs.bus.remote.BusFleet`
does the I/O).

A shard is one link bridge, named by its state batches (``P/batch/<link>/state``,
:mod:`gcs.bus.batch`). For each, :class:`ShardTable` keeps the vehicles its batches carried,
when its newest batch arrived and the largest gap between two batches lately. A shard is
**behind** when its newest batch is older than ``behind_after_s``, or when the newest sample of
one of its vehicles is (the planner would otherwise fly them on stale data): the fleet then
reports it once per episode (a ``shard_behind`` event on ``P/events``) and in
:meth:`ShardTable.figures`.

Times are the planner's monotonic clock, s.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ShardBehind", "ShardTable"]


@dataclass
class _Shard:
    vehicles: set[str] = field(default_factory=set)
    last_batch_s: float = -math.inf
    batches: int = 0
    gap_max_s: float = 0.0  # largest gap between two batches since the last figures
    behind: bool = False


@dataclass(frozen=True)
class ShardBehind:
    """A report due: ``link``'s telemetry is ``age_s`` old; ``vehicles`` the stale ones."""

    link: str
    age_s: float
    vehicles: tuple[str, ...]

    def detail(self) -> str:
        ids = ", ".join(self.vehicles[:20]) + (" ..." if len(self.vehicles) > 20 else "")
        return (f"link {self.link}: telemetry {self.age_s:.2f} s old, "
                f"{len(self.vehicles)} vehicle(s) stale: {ids}")[:1024]


class ShardTable:
    """Per-shard figures. Thread-safe: batches arrive on zenoh's threads.

    Args:
        behind_after_s: age of a shard's newest telemetry beyond which it is behind, s
            (about three control periods).
    """

    def __init__(self, behind_after_s: float = 0.3) -> None:
        if not (math.isfinite(behind_after_s) and behind_after_s > 0):
            raise ValueError(f"behind_after_s must be a positive number, got {behind_after_s}")
        self.behind_after_s = behind_after_s
        self._shards: dict[str, _Shard] = {}
        self._lock = threading.Lock()

    def heard(self, link: str, vehicle_ids: Iterable[str], now_s: float) -> None:
        """A batch of ``link`` carrying ``vehicle_ids`` (believed states) arrived at ``now_s``."""
        with self._lock:
            sh = self._shards.setdefault(link, _Shard())
            if sh.batches:
                sh.gap_max_s = max(sh.gap_max_s, now_s - sh.last_batch_s)
            sh.last_batch_s = now_s
            sh.batches += 1
            sh.vehicles.update(vehicle_ids)

    def move(self, vehicle_id: str, link: str) -> None:
        """``vehicle_id`` is served by ``link`` now (a restarted or replacement bridge)."""
        with self._lock:
            for name, sh in self._shards.items():
                if name != link:
                    sh.vehicles.discard(vehicle_id)

    def forget(self, link: str) -> None:
        """``link``'s bridge went away (its liveliness token)."""
        with self._lock:
            self._shards.pop(link, None)

    def links(self) -> list[str]:
        with self._lock:
            return list(self._shards)

    def figures(self, now_s: float, age_of: Callable[[str], float | None]
                ) -> dict[str, dict[str, Any]]:
        """Per link: ``vehicles`` (count), ``heard`` (a batch within ``behind_after_s``),
        ``age_max_s`` / ``age_min_s`` (oldest / newest telemetry of its vehicles, s, None
        before any), ``batch_age_s`` (its newest batch), ``gap_max_s`` (largest gap between
        two batches since the last call), ``batches`` and ``behind``. ``age_of(vehicle_id)``
        is the vehicle's telemetry age, s (None: never heard)."""
        out: dict[str, dict[str, Any]] = {}
        with self._lock:
            items = [(k, sh, sorted(sh.vehicles)) for k, sh in self._shards.items()]
        for link, sh, ids in items:
            ages = [a for a in map(age_of, ids) if a is not None]
            batch_age = now_s - sh.last_batch_s
            out[link] = {
                "vehicles": len(ids),
                "ids": ids,
                "heard": batch_age <= self.behind_after_s,
                "age_max_s": max(ages) if ages else None,
                "age_min_s": min(ages) if ages else None,
                "batch_age_s": batch_age if math.isfinite(batch_age) else None,
                "gap_max_s": sh.gap_max_s,
                "batches": sh.batches,
                "behind": sh.behind,
            }
            with self._lock:
                sh.gap_max_s = 0.0
        return out

    def check(self, now_s: float, age_of: Callable[[str], float | None],
              down: Mapping[str, bool] | None = None) -> list[ShardBehind]:
        """Shards that fell behind since the last call (one report per episode). A vehicle the
        link itself reports lost (``down[vehicle_id]``) is the link's own news, not the
        shard's: it does not make the shard behind."""
        due = []
        with self._lock:
            items = [(k, sh, sorted(sh.vehicles)) for k, sh in self._shards.items()]
        for link, sh, ids in items:
            stale = []
            worst = now_s - sh.last_batch_s
            for vid in ids:
                if down is not None and down.get(vid, False):
                    continue
                a = age_of(vid)
                if a is not None and a > self.behind_after_s:
                    stale.append(vid)
                    worst = max(worst, a)
            behind = bool(stale) or worst > self.behind_after_s
            with self._lock:
                was, sh.behind = sh.behind, behind
            if behind and not was:
                due.append(ShardBehind(link, worst, tuple(stale or ids)))
        return due
