"""What the supervisor tells the operator (a mixin of :class:`gcs.flight.supervisor.Supervisor`):
mission events (to the log, the step log and the bus), the live status at its period, and the
safety filter's fallback, timing and first-breach events, each said once per spell rather than
once per step. Distances m; times s on the supervisor's clock."""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.flight.roster import allocation_of, slots_of
from gcs.mission.status import MissionEvent

if TYPE_CHECKING:
    from gcs.flight.sensing import Observation
    from gcs.flight.step import Belief
    from gcs.flight.supervisor import Supervisor  # (supervisor.py imports this module)
    from gcs.formation.planner import PlanStep
    from gcs.formation.safety import FilterReport

__all__ = ["ReportingMixin"]

log = logging.getLogger(__name__)

TIMING_NOTE_S = 5.0  # s: at most one "timing:" event this often
NAMED_FALLBACK = 3  # vehicles named in one safety_fallback event (the rest counted)


class ReportingMixin:
    """Events and status, for :class:`~gcs.flight.supervisor.Supervisor`."""

    def _event(self: Supervisor, event: MissionEvent, detail: str,
               vehicle_id: str | None = None) -> None:
        text = f"{vehicle_id}: {detail}" if vehicle_id else detail
        log.info("%s: %s", event.value, text)
        if self._log:
            self._log.event(self._t(), event.value, text)
        if self._on_event:
            self._on_event(event, vehicle_id, detail)

    def _status_due(self: Supervisor) -> bool:
        return (self._last_status is None
                or self.clock.now() - self._last_status >= self.rules.status_period_s)

    def _publish(self: Supervisor, force: bool = True, **changes: Any) -> None:
        now = self.clock.now()
        if not (force or self._status_due()):
            return  # every caller passes all it knows, so the next one is complete
        self.status = dataclasses.replace(
            self.status, **changes,
            connected=self._links.connected(now), active=tuple(self.active),
            lost=tuple(sorted(self.lost)))
        self._last_status = now
        if self._on_status:
            self._on_status(self.status)

    def _safety_events(self: Supervisor, report: FilterReport | None) -> None:
        """Tell the operator when vehicles start flying on the filter's fallback (one event per
        step, naming the first few: a thousand vehicles' spell is not a thousand lines), and
        of the first breach of a safety distance (at most once each, so a bad spell is one
        line)."""
        if report is not None:
            now = set(report.infeasible)
            entered = sorted(now - self._fallback)
            if entered:
                one = entered[0] if len(entered) == 1 else None
                if one is not None:  # the event's vehicle id names it
                    who = ""
                elif len(entered) <= NAMED_FALLBACK:
                    who = f"{', '.join(entered[:-1])} and {entered[-1]}: "
                else:
                    who = (f"{', '.join(entered[:NAMED_FALLBACK])} and "
                           f"{len(entered) - NAMED_FALLBACK} more: ")
                self._event(MissionEvent.SAFETY_FALLBACK, f"{who}safety constraints cannot all "
                            "be met: flying out of them", one)
            self._fallback = now
            # The measured timing is beyond what the filter covers (slowed): one line per
            # spell of TIMING_NOTE_S, not one per step.
            t = self.clock.now()
            if report.timing and t - self._timing_told >= TIMING_NOTE_S:
                self._timing_told = t
                self._event(MissionEvent.SAFETY_FALLBACK, f"timing: {report.timing}")
        breach = self.tracker.first_violation
        if breach is not None and not self._breach_told:
            self._breach_told = True
            self._event(MissionEvent.SAFETY_BREACH, breach.describe())

    def _publish_step(self: Supervisor, goal: np.ndarray, belief: Belief, obs: Observation,
                      plan: PlanStep | None) -> None:
        # On the step that reached a goal, goal_index already names the next one: show its
        # position with it (the last goal's stays shown once there is none).
        upcoming = self.tracker.current_goal
        shown = goal if upcoming is None else upcoming
        known = belief.ids if bool(belief.valid.all()) else belief.known_ids
        self._publish(
            force=False, goal_index=self.tracker.goal_index,
            goal_source=self.tracker.goal_source,
            goal=tuple(float(x) for x in shown),
            formation_error_m=None if plan is None else plan.formation_error,
            min_separation_m=_finite(obs.separation_m),
            lowest_separation_m=_finite(self.tracker.min_separation),
            obstacle_distance_m=None if plan is None else _least(plan.obstacle_distance),
            lowest_obstacle_distance_m=_finite(self.tracker.min_obstacle_distance),
            wall_distance_m=None if plan is None else _least(plan.wall_distance),
            lowest_wall_distance_m=_finite(self.tracker.min_wall_distance),
            allocation={} if plan is None else allocation_of(known, plan.assign),
            slots={} if plan is None else slots_of(known, plan.slots))


def _finite(x: float | None) -> float | None:
    return x if x is not None and np.isfinite(x) else None


def _least(x: np.ndarray) -> float | None:
    """The smallest finite entry of ``x`` (m), or None (no vehicle, or no obstacle)."""
    finite = np.asarray(x, dtype=float)
    finite = finite[np.isfinite(finite)]
    return float(finite.min()) if len(finite) else None
