"""What an operator asks of a mission in flight: a live goal, landing everyone.

Requests arrive from outside the control loop (the bus, the command line, a test) and are
taken by the supervisor at its next control step. The object exists before the supervisor and
the bus, so each is built with it and neither needs the other.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gcs.mission import ArenaSpec

__all__ = ["OperatorRequests"]


class OperatorRequests:
    def __init__(self, arena: ArenaSpec) -> None:
        self._arena = arena
        self._goal: np.ndarray | None = None
        self.land = asyncio.Event()

    def request_goal(self, goal: object) -> None:
        """A live goal ((3,) m, world ENU), flown from the next control step; raises
        ValueError (with the reason) for a goal that cannot be flown."""
        try:
            g = np.asarray(goal, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise ValueError(f"goal must be three numbers [x, y, z] in metres, got {goal!r}")\
                from None
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be three finite numbers, got {goal!r}")
        if not self._arena.contains(g):
            raise ValueError(f"goal {g.tolist()} is outside the arena")
        self._goal = g

    def request_land(self) -> None:
        self.land.set()

    def take_goal(self) -> np.ndarray | None:
        """The newest goal asked for since the last call, if any."""
        g, self._goal = self._goal, None
        return g
