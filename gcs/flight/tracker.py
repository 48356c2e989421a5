"""Mission progress and figures, shared by the fast-time simulator and the live service.

:class:`MissionTracker` knows the goal sequence (with live goal changes), decides arrival, and
accumulates the run's safety figures; :meth:`summary` is the ``--summary`` record. Pure: the caller
passes time and positions.

Mission goals and live goals are kept apart: ``goals_reached`` counts the mission file's goals
only. A live goal replaces the goal being flown at once; a mission goal it replaces is skipped
(``goals_skipped``) and never flown, and the mission is then not ``completed`` whatever the swarm
reached (:attr:`outcome` says ``live goals``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.formation.metrics import min_separation
from gcs.mission.status import LiveGoal, LiveGoalOutcome, MissionSummary, SafetyViolation

if TYPE_CHECKING:
    from gcs.flight.requests import LiveGoalLog

__all__ = ["MissionTracker"]


@dataclass
class MissionTracker:
    goals: list[np.ndarray]  # the mission's, in flight order
    tolerance: float  # m, barycenter (xy) to goal
    vehicles: int
    goal_index: int = 0  # the next mission goal (those before it were reached or skipped)
    goals_reached: int = 0  # mission goals only
    goals_skipped: int = 0  # mission goals a live goal replaced
    min_separation: float = float("inf")
    min_obstacle_distance: float = float("inf")
    min_wall_distance: float = float("inf")
    final_formation_error: float = float("nan")
    reallocations: int = 0
    distance_flown: float = 0.0
    vehicles_lost: list[str] = field(default_factory=list)
    start_time: float | None = None
    end_time: float | None = None
    completed: bool = False
    failure: str | None = None
    interrupted: bool = False
    # The take-off was commanded: a failure before it is a refusal (nothing flew).
    took_off: bool = False
    # Vehicles that did not end landed and disarmed, with how each ended ("c: lost in the air,
    # armed ..."): the run is then not "completed" whatever it reached.
    stranded: tuple[str, ...] = ()
    # Vehicles that left the formation by themselves, with why ("uav3: landing by itself (mode
    # LAND)": their autopilot or link landed or disarmed them): the run is then not "completed"
    # whatever the others reached.
    departed: list[str] = field(default_factory=list)
    first_violation: SafetyViolation | None = None
    live_goals: LiveGoalLog | None = None  # every live goal received (OperatorRequests.attach)
    live: LiveGoal | None = None  # the live goal flown now
    last_arrival: str = ""  # what check_arrival last found reached, for messages
    _last: dict[str, np.ndarray] = field(default_factory=dict)  # each vehicle's last position
    _last_ids: tuple[str, ...] = ()
    _last_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def goals_total(self) -> int:
        return len(self.goals)

    @property
    def current_goal(self) -> np.ndarray | None:
        if self.live is not None:
            return np.asarray(self.live.position, dtype=float)
        return self.goals[self.goal_index] if self.goal_index < len(self.goals) else None

    @property
    def current_label(self) -> str:
        """The goal flown now, for messages: ``goal 2/3`` or ``live goal 1 [..] from ..``."""
        if self.live is not None:
            return self.live.label()
        return f"goal {min(self.goal_index + 1, self.goals_total)}/{self.goals_total}"

    @property
    def goal_source(self) -> str:
        """Who asked for the goal flown now: "" for the mission's, else the live sender."""
        return "" if self.live is None else (self.live.sender or "live")

    @property
    def done(self) -> bool:
        return self.live is None and self.goal_index >= len(self.goals)

    def barycenter(self) -> np.ndarray | None:
        """The last observed positions' mean, (3,) m, or None before any."""
        return None if len(self._last_q) == 0 else self._last_q.mean(axis=0)

    def fly_live_goal(self, goal: LiveGoal, t: float | None = None) -> None:
        """Fly live goal ``goal`` from now (run time ``t``, s): it replaces the goal flown now
        (a mission goal so replaced is skipped), or follows the mission's last."""
        if self.live is not None:
            replaced = f"live goal {self.live.number}"
            self._note(self.live, outcome=LiveGoalOutcome.REPLACED)
        elif self.goal_index < len(self.goals):
            replaced = f"mission goal {self.goal_index + 1}"
            self.goal_index += 1
            self.goals_skipped += 1
        else:
            replaced = ""
        self.live = goal
        self._note(goal, outcome=LiveGoalOutcome.FLYING, replaced=replaced,
                   flown_from_s=self._run_time(t))

    def _note(self, goal: LiveGoal, **changes: Any) -> None:
        if self.live_goals is not None and goal.number > 0:
            updated = self.live_goals.update(goal.number, **changes)
            if self.live is not None and self.live.number == goal.number:
                self.live = updated

    def _run_time(self, t: float | None) -> float | None:
        if t is not None:
            return round(t, 3)
        if self.start_time is None or self.end_time is None:
            return None
        return round(self.end_time - self.start_time, 3)

    def observe(
        self,
        t: float,
        ids: Sequence[str],
        positions: np.ndarray,
        obstacle_distance: np.ndarray | None = None,
        wall_distance: np.ndarray | None = None,
        reallocated: bool = False,
        formation_error: float | None = None,
        separation: float | None = None,
    ) -> float:
        """Record one snapshot (true positions in simulation); returns its min separation.

        ``separation`` (m), when given, is the caller's own minimum over a finer time grid.
        """
        if self.start_time is None:
            self.start_time = t
        self.end_time = t
        q = np.asarray(positions, dtype=float)
        sep = min_separation(q) if separation is None else separation
        self.min_separation = min(self.min_separation, sep)
        if obstacle_distance is not None and len(obstacle_distance):
            self.min_obstacle_distance = min(self.min_obstacle_distance,
                                             float(np.min(obstacle_distance)))
        if wall_distance is not None and len(wall_distance):
            self.min_wall_distance = min(self.min_wall_distance, float(np.min(wall_distance)))
        if reallocated:
            self.reallocations += 1
        if formation_error is not None:
            self.final_formation_error = formation_error
        ids = tuple(ids)
        if ids == self._last_ids:  # the usual step: the same vehicles as the last one
            self.distance_flown += float(np.linalg.norm(q - self._last_q, axis=1).sum())
        else:
            last = dict(zip(self._last_ids, self._last_q, strict=True))
            self._last.update(last)
            for vid, p in zip(ids, q, strict=True):
                prev = self._last.get(vid)
                if prev is not None:
                    self.distance_flown += float(np.linalg.norm(p - prev))
                self._last[vid] = p
        self._last_ids, self._last_q = ids, q
        return sep

    def record_breach(self, violation: SafetyViolation | None) -> None:
        """Keep the run's first breach of a safety distance (None: this step kept them all)."""
        if violation is not None and self.first_violation is None:
            self.first_violation = violation

    def check_arrival(self, positions: np.ndarray) -> bool:
        """Advance to the next goal if the barycenter is within tolerance of the current one
        (xy); :attr:`last_arrival` then names the goal reached."""
        goal = self.current_goal
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        # Only vehicles with a position count (one rejoining has none yet): a NaN barycenter
        # compared as "not farther than the tolerance" and reported a goal 54 m away reached.
        p = p[np.isfinite(p).all(axis=1)]
        if goal is None or len(p) == 0:
            return False
        b = p.mean(axis=0)
        if not float(np.linalg.norm((b - goal)[:2])) <= self.tolerance:
            return False
        if self.live is not None:
            live, self.live = self.live, None
            self.last_arrival = f"{live.label()} reached"
            self._note(live, outcome=LiveGoalOutcome.REACHED, reached_s=self._run_time(None))
            return True
        self.goal_index += 1
        self.goals_reached += 1
        self.last_arrival = f"{self.goals_reached}/{self.goals_total}"
        return True

    @property
    def outcome(self) -> str:
        """How the run ended, in one phrase (:data:`gcs.mission.status.OUTCOMES`)."""
        if self.interrupted:
            return "interrupted"
        if self.failure is not None:
            return "failed" if self.took_off else "refused"
        if self.stranded:
            return "not all landed"
        if self.departed:
            return "vehicles left"
        if self.completed:
            return "completed"
        if self.done:
            return "live goals"
        return "landed before the last goal"

    def outcome_message(self) -> str:
        """The final status line of a run that landed normally."""
        if self.stranded:
            return "not landed and disarmed: " + "; ".join(self.stranded)
        if self.departed:
            return "left the formation by themselves: " + "; ".join(self.departed)
        if self.completed:
            return "mission complete"
        if self.done and self.goals_skipped:
            return (f"landed after the live goals: {self.goals_reached}/{self.goals_total} "
                    f"mission goals reached, {self.goals_skipped} replaced by live goals")
        return "landed before the last goal"

    def summary(self, **extra: Any) -> MissionSummary:
        """The run's :class:`~gcs.mission.status.MissionSummary`; ``extra`` sets its live or
        fast-time fields."""
        def fin(x: float) -> float | None:
            return round(float(x), 4) if np.isfinite(x) else None

        duration = 0.0
        if self.start_time is not None and self.end_time is not None:
            duration = self.end_time - self.start_time
        return MissionSummary(
            vehicles=self.vehicles,
            goals_total=self.goals_total,
            goals_reached=self.goals_reached,
            completed=self.completed,
            duration_s=round(duration, 3),
            min_separation_m=fin(self.min_separation),
            min_obstacle_distance_m=fin(self.min_obstacle_distance),
            min_wall_distance_m=fin(self.min_wall_distance),
            final_formation_error_m=fin(self.final_formation_error),
            reallocations=self.reallocations,
            distance_flown_m=round(self.distance_flown, 3),
            # Each vehicle once, in the order first lost (one that rejoined and was lost
            # again is one vehicle: a 1000-vehicle summary listed 2811 losses).
            vehicles_lost=tuple(dict.fromkeys(self.vehicles_lost)),
            failure=self.failure,
            safe=self.first_violation is None,
            first_violation=self.first_violation,
            outcome=self.outcome,
            mission_goals_skipped=self.goals_skipped,
            live_goals=() if self.live_goals is None else self.live_goals.final(),
            interrupted=self.interrupted,
            **extra,
        )
