"""Who is connected, swept once a control step, and the status's per-vehicle fields, cheaply.

At a thousand vehicles every Python call per vehicle and step counts (10 Hz: 10 000 a second),
so the supervisor asks each handle ``connected()`` once a step (:class:`Connectivity`), and the
status's tuples and dicts are built with whole-array work or reused while nothing changed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from links.base import VehicleHandle

__all__ = ["Connectivity", "allocation_of", "slots_of"]


class Connectivity:
    """The handles' ``connected()``, swept at most once per control step.

    :meth:`sweep` asks every handle (the loss check of each step); :meth:`connected` serves the
    status the sweep's answer while it is at most ``max_age_s`` old (the supervisor: half a
    control period, so the status of the same step), else sweeps again. The connected tuple
    is rebuilt only when the set of silent vehicles changed.
    """

    def __init__(self, handles: Mapping[str, VehicleHandle], max_age_s: float) -> None:
        self._handles = handles
        self._max_age_s = max_age_s
        self._at: float | None = None
        self._down: frozenset[str] = frozenset()
        self._connected: tuple[str, ...] | None = None

    def sweep(self, now: float) -> frozenset[str]:
        """Ids of the handles not ``connected()`` at ``now`` (s, the supervisor's clock)."""
        down = frozenset(v for v, h in self._handles.items() if not h.connected())
        if down != self._down or self._connected is None:
            self._down = down
            self._connected = tuple(v for v in self._handles if v not in down)
        self._at = now
        return down

    def connected(self, now: float) -> tuple[str, ...]:
        """Ids of the connected handles, in the handles' order, as of at most one sweep ago."""
        if self._at is None or self._connected is None or now - self._at > self._max_age_s:
            self.sweep(now)
        assert self._connected is not None
        return self._connected


def allocation_of(ids: Sequence[str], assign: np.ndarray) -> dict[str, int]:
    """Vehicle id -> formation slot index."""
    return dict(zip(ids, np.asarray(assign, dtype=int).tolist(), strict=True))


def slots_of(ids: Sequence[str], slots: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """Vehicle id -> its slot's position ((3,) m, world ENU, to the millimetre)."""
    rows = np.round(np.asarray(slots, dtype=float).reshape(-1, 3), 3).tolist()
    return dict(zip(ids, map(tuple, rows), strict=True))
