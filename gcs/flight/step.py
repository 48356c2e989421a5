"""One control step, the same in every phase and in both ``gcs start`` and ``gcs simulate``.

telemetry -> estimate -> plan -> filter -> observe -> log (Algorithm 1 at the mission's rate):

1. :meth:`ControlStep.ingest` and :meth:`ControlStep.predict`: the telemetry that arrived since
   the last step goes into the estimator, which then predicts every vehicle to the step's time
   (the caller decides in between which vehicles are lost).
2. :meth:`ControlStep.plan`: the planner (Eqs. (1), (3), (5)-(7)) turns the believed positions
   into one velocity set point per vehicle; a vehicle without an estimate holds (zero velocity).
   Above ``offloop_above`` vehicles Eq. (3) is solved in a worker thread and adopted when it
   lands (the assignment releases the GIL), so the loop keeps its rate. The safety filter
   (:class:`~gcs.formation.safety.SafetyFilter`, when the mission's ``safety.filter`` is on)
   then makes the smallest change to those set points that keeps every safety distance;
   :meth:`ControlStep.hold` sends other set points (the climb, the descent) through it too.
3. :meth:`ControlStep.observe`: the observer records the step's figures in the tracker, and the
   step goes to the step log.

Nothing here knows about phases, vehicles' commands or time beyond the ``now`` it is given.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.flight.sensing import Estimator, Observation, Observer, TelemetryFeed
from gcs.formation.planner import Planner, PlanStep

if TYPE_CHECKING:
    from gcs.flight.steplog import StepLogWriter
    from gcs.flight.tracker import MissionTracker
    from gcs.formation.obstacles import Obstacle
    from gcs.formation.safety import FilterReport, SafetyFilter

__all__ = ["Belief", "ControlStep"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Belief:
    """The estimator's view of the vehicles at one step.

    ``positions`` (N, 3) m and ``velocities`` (N, 3) m/s, world ENU, NaN rows where ``valid``
    is False (no live track yet).
    """

    ids: tuple[str, ...]
    positions: np.ndarray
    valid: np.ndarray  # (N,) bool
    velocities: np.ndarray | None = None

    @property
    def known_ids(self) -> list[str]:
        return [v for v, ok in zip(self.ids, self.valid, strict=True) if ok]


class ControlStep:
    def __init__(
        self,
        planner: Planner,
        estimator: Estimator,
        feed: TelemetryFeed,
        observer: Observer,
        tracker: MissionTracker,
        *,
        log_writer: StepLogWriter | None = None,
        offloop_above: int | None = None,
        resync_after_s: float = math.inf,
        safety_filter: SafetyFilter | None = None,
    ) -> None:
        self.planner = planner
        self.estimator = estimator
        self.feed = feed
        self.observer = observer
        self.tracker = tracker
        self.log_writer = log_writer
        self.offloop_above = offloop_above
        self.resync_after_s = resync_after_s
        self.safety_filter = safety_filter
        self._last_ingest: float | None = None
        self._alloc_job: asyncio.Future[Any] | None = None

    def ingest(self, now: float) -> None:
        """Give the estimator everything that arrived up to ``now`` (s).

        Telemetry is latest-value: while the caller was away longer than ``resync_after_s``
        (waiting for the vehicles to answer a command), the samples in between are gone, and a
        track would take the gap for the vehicle's own silence and end. So after such a gap the
        tracks of the vehicles heard again start afresh from their newest sample; a vehicle that
        really fell silent is lost through its link's ``connected()``.
        """
        samples = list(self.feed.drain(now))
        if self._last_ingest is not None and now - self._last_ingest > self.resync_after_s:
            for vid in {tel.vehicle_id for tel in samples}:
                self.estimator.forget(vid)
        self._last_ingest = now
        ingest_all = getattr(self.estimator, "ingest_all", None)  # one call for the step
        if ingest_all is not None:
            ingest_all(samples)
            return
        for tel in samples:
            self.estimator.ingest(tel)

    def predict(self, now: float, ids: Sequence[str]) -> Belief:
        """The estimator's view of ``ids`` at ``now`` (s)."""
        pred = self.estimator.predict(list(ids), now)
        valid = np.asarray(pred.valid, dtype=bool)
        q = np.array(pred.positions, dtype=float)
        v = np.array(pred.velocities, dtype=float).reshape(-1, 3)
        if not valid.all():
            q[~valid] = np.nan
            v[~valid] = np.nan
        return Belief(tuple(ids), q, valid, v)

    def decision_positions(self, belief: Belief) -> np.ndarray:
        """The positions phase decisions are taken on (see :class:`Observer`)."""
        return self.observer.positions(belief.ids, belief.positions)

    def plan(self, now: float, belief: Belief, goal: np.ndarray,
             extra_obstacles: Sequence[Obstacle] = ()) -> tuple[np.ndarray, PlanStep | None]:
        """Velocity set points for every vehicle of ``belief`` ((N, 3) m/s, ENU; zero for the
        ones without an estimate): Algorithm 1, then the safety filter when it is on. Also the
        planner's step for the known ones (None if none)."""
        everyone = len(belief.ids) > 0 and bool(belief.valid.all())
        known = list(belief.ids) if everyone else belief.known_ids
        if not known:
            return np.zeros((len(belief.ids), 3)), None
        q = belief.positions if everyone else belief.positions[belief.valid]
        step = self._plan(q, goal, known, extra_obstacles)
        if self.safety_filter is not None:
            v = self._velocities(belief, everyone)
            res = self.safety_filter.filter(now, known, q, v, step.velocity, extra_obstacles,
                                            ages=self._ages(known))
            step = dataclasses.replace(step, velocity=res.velocity, nominal=step.velocity,
                                       safety=res.report)
        if everyone:
            return step.velocity, step
        commands = np.zeros((len(belief.ids), 3))
        commands[belief.valid] = step.velocity
        return commands, step

    def hold(self, now: float, belief: Belief, nominal: np.ndarray,
             extra_obstacles: Sequence[Obstacle] = (), floor: bool = True
             ) -> tuple[np.ndarray, FilterReport | None]:
        """Set points for ``belief``'s vehicles from ``nominal`` ((N, 3) m/s) outside the
        formation (the climb after take-off, the descent before landing): filtered when the
        filter is on; zero without an estimate."""
        commands = np.where(belief.valid[:, None], nominal, 0.0)
        if self.safety_filter is None or not belief.valid.any():
            return commands, None
        ok = belief.valid
        res = self.safety_filter.filter(now, [v for v, k in zip(belief.ids, ok, strict=True)
                                              if k],
                                        belief.positions[ok], self._velocities(belief, False),
                                        commands[ok], extra_obstacles, floor=floor,
                                        ages=self._ages([v for v, k in zip(belief.ids, ok,
                                                                           strict=True) if k]))
        commands[ok] = res.velocity
        return commands, res.report

    def sent(self, delay_s: float) -> None:
        """The step's set points went out ``delay_s`` (s) after the step's time: the safety
        filter allows for it as part of their latency (the planner's own share, measured)."""
        if self.safety_filter is not None:
            self.safety_filter.timing.sent(delay_s)

    def _ages(self, ids: Sequence[str]) -> np.ndarray | None:
        """Each vehicle's telemetry age now, (N,) s (NaN: never heard), when the feed knows
        them (the safety filter allows for the error of predicting that far)."""
        ages = getattr(self.feed, "ages", None)
        if ages is None:
            return None
        return np.array([math.nan if a is None else a for a in ages(ids)], dtype=float)

    @staticmethod
    def _velocities(belief: Belief, everyone: bool) -> np.ndarray:
        v = belief.velocities
        if v is None:
            v = np.zeros_like(belief.positions)
        return v if everyone else v[belief.valid]

    def _plan(self, q: np.ndarray, goal: np.ndarray, ids: list[str],
              extra_obstacles: Sequence[Obstacle]) -> PlanStep:
        if self.offloop_above is None or len(ids) <= self.offloop_above:
            return self.planner.step(q, goal, ids, extra_obstacles)
        job = self._alloc_job
        if job is not None and job.done():
            self._alloc_job = None
            try:
                self.planner.adopt(*job.result())
            except Exception as exc:  # a solver failure must not stop the flight
                log.warning("allocation failed: %s", exc)
        if self._alloc_job is None:
            self._alloc_job = asyncio.get_running_loop().run_in_executor(
                None, self.planner.allocate, q.copy(), np.array(goal, dtype=float), tuple(ids))
        return self.planner.step(q, goal, ids, extra_obstacles, allocate=False)

    def observe(self, t: float, phase: str, goal: np.ndarray | None, belief: Belief,
                commands: np.ndarray | None, plan: PlanStep | None,
                safety: FilterReport | None = None) -> Observation:
        """Record the step at run time ``t`` (s) and write it to the step log.

        ``commands`` are the set points sent to ``belief.ids`` (None while the autopilots fly
        on their own: take-off and landing); ``safety`` what the filter did, when it was not
        part of a planner step.
        """
        obs = self.observer.record(t, self.tracker, belief.ids, belief.positions, plan)
        if self.log_writer is not None:
            if commands is None:
                u = np.full((len(obs.ids), 3), math.nan)
            elif obs.ids == belief.ids:
                u = commands
            else:
                row = {v: k for k, v in enumerate(belief.ids)}
                u = np.array([commands[row[v]] if v in row else (math.nan,) * 3
                              for v in obs.ids], dtype=float).reshape(-1, 3)
            report = safety if safety is not None else (
                plan.safety if plan is not None else None)
            full = plan is not None and len(plan.assign) == len(obs.ids)
            ages = getattr(self.feed, "ages", None)  # live feeds know each sample's age
            ferr = plan.formation_error if plan is not None else math.nan
            self.log_writer.step(t, phase, self.tracker.goal_index if goal is not None else None,
                                 goal, obs.ids, obs.positions, u,
                                 plan.assign if full and plan is not None else None,
                                 ferr, obs.separation_m, obs.obstacle_distance_m,
                                 safety=None if report is None else report.as_dict(),
                                 telemetry_age=None if ages is None else ages(obs.ids))
        return obs

    def cancel(self) -> None:
        """Stop waiting for an allocation solved off the loop."""
        if self._alloc_job is not None:
            self._alloc_job.cancel()
            self._alloc_job = None

