"""What an operator asks of a mission in flight: live goals, landing everyone.

Requests arrive from outside the control loop (the bus, the command line, a test) and are
taken by the supervisor at its next control step. The object exists before the supervisor and
the bus, so each is built with it and neither needs the other.

A live goal is checked when it arrives, by the rule every goal of the mission file met at load
(:func:`gcs.mission.feasibility.live_goal_refusal`: arena, margins to floor, ceiling, walls and
obstacles, the formation against the walls), and recorded, accepted or refused, in the run's
:class:`LiveGoalLog`; the tracker notes there what became of it, and the summary lists it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.mission.feasibility import live_goal_refusal
from gcs.mission.status import LiveGoal, LiveGoalOutcome

if TYPE_CHECKING:
    from gcs.flight.tracker import MissionTracker
    from gcs.mission import Mission

__all__ = ["MAX_LIVE_GOALS", "GoalRefused", "LiveGoalLog", "OperatorRequests"]

# Live goals one run records; past this, goals are refused (a flood cannot grow the service).
MAX_LIVE_GOALS = 1000

Outcome = LiveGoalOutcome


class GoalRefused(ValueError):
    """A live goal that may not be flown; ``str()`` is the reason, one line."""


class LiveGoalLog:
    """Every live goal of one run, in the order received (``number`` from 1)."""

    def __init__(self) -> None:
        self._goals: list[LiveGoal] = []

    def __len__(self) -> int:
        return len(self._goals)

    def add(self, **fields: Any) -> LiveGoal:
        goal = LiveGoal(number=len(self._goals) + 1, **fields)
        self._goals.append(goal)
        return goal

    def get(self, number: int) -> LiveGoal:
        return self._goals[number - 1]

    def update(self, number: int, **changes: Any) -> LiveGoal:
        goal = dataclasses.replace(self._goals[number - 1], **changes)
        self._goals[number - 1] = goal
        return goal

    def final(self) -> tuple[LiveGoal, ...]:
        """The goals as a summary reports them: one still waiting was never flown, one still
        being flown was not reached (the run is over when a summary is made)."""
        ends = {Outcome.PENDING: Outcome.NOT_FLOWN, Outcome.FLYING: Outcome.NOT_REACHED}
        return tuple(
            dataclasses.replace(g, outcome=ends[g.outcome]) if g.outcome in ends else g
            for g in self._goals
        )


class OperatorRequests:
    """Live goals and the land request of one run.

    Args:
        mission: the goals are checked against its arena, obstacles and ``safety`` margins.
        wall: UNIX clock, s (``received_s`` of a goal that does not say when it arrived).
    """

    def __init__(self, mission: Mission, *, wall: Callable[[], float] = time.time) -> None:
        self._mission = mission
        self._wall = wall
        self.log = LiveGoalLog()
        self._pending: LiveGoal | None = None
        self._closed: str | None = None
        self._where: Callable[[], np.ndarray | None] | None = None
        self.land = asyncio.Event()

    def attach(self, tracker: MissionTracker) -> None:
        """Record the live goals in ``tracker``'s summary, and check them from where its swarm
        is (the formation's heading at a goal, Eq. (1), is from there)."""
        tracker.live_goals = self.log
        self._where = tracker.barycenter

    def request_goal(
        self, goal: object, sender: str = "", received_s: float | None = None
    ) -> LiveGoal:
        """A live goal ((3,) m, world ENU) from ``sender``, flown from the next control step
        (it replaces an accepted one not taken yet). Returns its record; raises
        :class:`GoalRefused` (a ValueError, with the reason) for a goal that may not be flown,
        which is recorded too when it is a point at all."""
        received = self._wall() if received_s is None else float(received_s)
        sender = str(sender)[:64]
        try:
            g = np.asarray(goal, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise GoalRefused(
                f"goal must be three numbers [x, y, z] in metres, got {goal!r}"
            ) from None
        if not np.all(np.isfinite(g)):
            raise GoalRefused(f"goal must be three finite numbers, got {g.tolist()}")
        if len(self.log) >= MAX_LIVE_GOALS:
            raise GoalRefused(f"too many live goals in this run (at most {MAX_LIVE_GOALS})")
        position = (float(g[0]), float(g[1]), float(g[2]))
        reason = self._closed
        if reason is None:
            where = self._where() if self._where is not None else None
            reason = live_goal_refusal(self._mission, g, where)
        if reason is not None:
            self.log.add(
                position=position,
                sender=sender,
                received_s=received,
                accepted=False,
                reason=reason,
                outcome=Outcome.REFUSED,
            )
            raise GoalRefused(reason)
        if self._pending is not None:
            self.log.update(self._pending.number, outcome=Outcome.REPLACED)
        self._pending = self.log.add(
            position=position, sender=sender, received_s=received, accepted=True
        )
        return self._pending

    def take_goal(self) -> LiveGoal | None:
        """The newest accepted goal not taken yet, if any (the tracker flies it)."""
        g, self._pending = self._pending, None
        return g

    def close(self, reason: str) -> None:
        """No goal is flown from now on (the goals are over): later ones are refused with
        ``reason``, and one accepted but not taken yet was never flown."""
        if self._closed is None:
            self._closed = reason
        if self._pending is not None:
            self.log.update(self._pending.number, outcome=Outcome.NOT_FLOWN)
            self._pending = None

    def request_land(self) -> None:
        self.land.set()
