"""What one control step sees: telemetry in, positions out, and how the run is observed.

Two small protocols let one control step serve both the live service and the fast-time
simulator without knowing which it runs in:

- a :class:`TelemetryFeed` hands over the telemetry that arrived since the last step (live: the
  newest snapshot of each handle; in fast time: every sample the simulated link delivered);
- an :class:`Observer` says which positions the phase decisions (at altitude, goal reached) are
  taken on and records the run's figures in the :class:`~gcs.flight.tracker.MissionTracker`.
  Live, that is the estimate (:class:`BeliefObserver`): nothing else is known. A simulator
  observes its true positions instead, at every dynamics step.

Positions are (N, 3) m, world ENU; times are s on the supervisor's clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from gcs.formation.metrics import min_separation, obstacle_distance, wall_distance

if TYPE_CHECKING:
    from gcs.estimation import SwarmPrediction
    from gcs.flight.tracker import MissionTracker
    from gcs.flight.verdict import SafetyJudge
    from gcs.formation.obstacles import Obstacle, Room
    from gcs.formation.planner import PlanStep
    from links.base import VehicleHandle, VehicleTelemetry

__all__ = ["BeliefObserver", "Estimator", "HandleFeed", "Observation", "Observer",
           "TelemetryFeed"]


class Estimator(Protocol):
    """What the control step needs of an estimator (:class:`gcs.estimation.SwarmEstimator`)."""

    def ingest(self, telemetry: VehicleTelemetry) -> None: ...

    def predict(self, ids: Sequence[str], t_s: float) -> SwarmPrediction:
        """Every vehicle of ``ids`` at ``t_s`` (s); rows without a live track NaN, not valid."""
        ...

    def ended(self, now_s: float) -> list[str]:
        """Vehicles whose track ended (silent too long): the supervisor treats them as lost."""
        ...

    def forget(self, vehicle_id: str) -> None: ...


class TelemetryFeed(Protocol):
    def drain(self, now: float) -> Iterable[VehicleTelemetry]:
        """Telemetry that arrived up to ``now`` and was not handed over before."""
        ...


class HandleFeed:
    """The newest snapshot of each handle, once per new sample (telemetry is latest-value)."""

    def __init__(self, handles: Mapping[str, VehicleHandle]) -> None:
        self._handles = handles
        self._seen: dict[str, tuple[float, float]] = {}
        self._drained_at: float | None = None
        self._received: dict[str, float] = {}  # each one's newest sample at the last drain

    def drain(self, now: float) -> list[VehicleTelemetry]:
        self._drained_at = now
        out = []
        seen, received = self._seen, self._received
        for vid, h in self._handles.items():
            tel = h.telemetry()
            if tel is None:
                received.pop(vid, None)
                continue
            received[vid] = tel.received_s
            if tel.position is None:
                continue
            key = (tel.stamp_s, tel.received_s)
            if seen.get(vid) != key:
                seen[vid] = key
                out.append(tel)
        return out

    def ages(self, ids: Sequence[str]) -> list[float | None]:
        """Each vehicle's telemetry age at the last :meth:`drain`, s (its ``now`` minus the
        newest sample's ``received_s`` then, the same clock in the service and in fast time);
        None for a vehicle never heard."""
        now = self._drained_at
        if now is None:
            return [None] * len(ids)
        got = self._received.get
        return [None if (r := got(vid)) is None else max(0.0, now - r) for vid in ids]


@dataclass(frozen=True)
class Observation:
    """One step as the step log records it: whose positions, and the figures at that instant.

    ``obstacle_distance_m`` and :attr:`separation_m` are at the step's instant; the tracker also
    keeps the minimum over finer time where the observer has it.
    """

    ids: tuple[str, ...]
    positions: np.ndarray  # (N, 3) m, world ENU
    obstacle_distance_m: float
    known_separation_m: float | None = None

    @property
    def separation_m(self) -> float:
        """Smallest distance between two of the vehicles, m (computed when first asked)."""
        if self.known_separation_m is None:
            object.__setattr__(self, "known_separation_m", min_separation(self.positions))
        assert self.known_separation_m is not None
        return self.known_separation_m


class Observer(Protocol):
    def positions(self, ids: Sequence[str], believed: np.ndarray) -> np.ndarray:
        """Positions of ``ids`` ((N, 3) m) that the phase decisions are taken on; ``believed``
        are the estimator's positions of the same vehicles (NaN rows where it has none)."""
        ...

    def record(self, t: float, tracker: MissionTracker, ids: Sequence[str],
               believed: np.ndarray, plan: PlanStep | None) -> Observation:
        """Record one control step at run time ``t`` in ``tracker``."""
        ...


class BeliefObserver:
    """The live service's view: the run is judged on what the estimator believes."""

    def __init__(self, obstacles: tuple[Obstacle, ...], room: Room | None,
                 judge: SafetyJudge | None = None) -> None:
        self._obstacles = obstacles
        self._room = room
        self._judge = judge

    def positions(self, ids: Sequence[str], believed: np.ndarray) -> np.ndarray:
        return believed

    def record(self, t: float, tracker: MissionTracker, ids: Sequence[str],
               believed: np.ndarray, plan: PlanStep | None) -> Observation:
        known = ~np.isnan(believed).any(axis=1)
        if known.all():
            q, kept = believed.copy(), tuple(ids)  # a copy, as the indexing below makes
        else:
            q = believed[known]
            kept = tuple(v for v, k in zip(ids, known, strict=True) if k)
        if plan is not None and len(plan.obstacle_distance) == len(q):
            d_o, d_w = plan.obstacle_distance, plan.wall_distance
        else:
            d_o, d_w = obstacle_distance(q, self._obstacles), wall_distance(q, self._room)
        sep = tracker.observe(t, kept, q, d_o, d_w,
                              plan.reallocated if plan is not None else False,
                              plan.formation_error if plan is not None else None)
        d_o_min = float(d_o.min()) if len(d_o) else float("inf")
        if self._judge is not None:
            tracker.record_breach(self._judge.breach(
                t, kept, q[None], sep, d_o_min, float(d_w.min()) if len(d_w) else float("inf")))
        return Observation(kept, q, d_o_min, sep)
