"""Fast-time simulation of a whole mission: ``gcs simulate``.

A simulated clock, the planner at the mission's control rate, the Eq. (8) vehicle model at
``dynamics_hz`` (200 Hz or more), no network. The same :class:`~gcs.formation.planner.Planner`,
:class:`~gcs.estimation.swarm.SwarmEstimator` and :class:`~gcs.flight.tracker.MissionTracker` as the live
service. Phases: take-off (vertical climb to the formation altitude), the goals in order, landing.

What the planner sees is what a link would deliver: the true state sampled at the telemetry rate,
passed through the mission's ``telemetry_faults`` (noise, dropouts, latency, outliers,
duplicates) and then through the estimator (or raw, with ``estimator.enabled: false``). With no
faults configured (the default) the telemetry is the truth and the planner is handed it
directly, which is what the chain would deliver minus the filter's cost. Safety figures are
taken on the *true* positions at every dynamics step, so nothing between control steps is missed.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs.app.faults import FaultInjector
from gcs.estimation.swarm import SwarmEstimator
from gcs.flight.steplog import StepLogWriter, mission_header
from gcs.flight.tracker import MissionTracker
from gcs.formation.controller import saturate
from gcs.formation.metrics import min_separation_series, obstacle_distance, wall_distance
from gcs.formation.planner import Planner
from gcs.mission.model import Mission
from sim.vehicle_model import VehicleModel

__all__ = ["SimOptions", "SimResult", "simulate"]

ProgressFn = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class SimOptions:
    dynamics_hz: float = 200.0
    log_path: Path | None = None
    freeze_allocation: bool = False
    # Vehicle removals, by simulated time (s) -> vehicle id: the vehicle stops being planned for
    # (it is lost), is taken out of the world, and the others reallocate to N-1.
    removals: Mapping[float, str] = field(default_factory=dict)
    # Live goal changes, by simulated time (s) -> goal (x, y, z).
    goal_changes: Mapping[float, tuple[float, float, float]] = field(default_factory=dict)
    max_time_s: float | None = None
    takeoff_speed: float = 0.4  # m/s
    land_speed: float = 0.3  # m/s
    progress: ProgressFn | None = None


@dataclass
class SimResult:
    summary: dict[str, Any]
    positions: np.ndarray  # final true positions of the remaining vehicles
    ids: list[str]


class _Perception:
    """Truth -> telemetry faults -> estimator: what the planner is handed, as in the service."""

    def __init__(self, mission: Mission):
        link = mission.telemetry_link()
        self.ideal = link.faults.clean
        self.period = 1.0 / link.rate_hz
        self.next_sample = 0.0
        self.injector = FaultInjector(link.faults, np.random.default_rng(link.seed))
        # Stamps are on the simulated clock, which is also the planner's: a "local" clock.
        self.estimator = SwarmEstimator(replace(mission.estimator_settings(),
                                                stamp_clock="local"))
        self.inbox: list[tuple[float, int, Any]] = []  # (deliver_at, seq, telemetry): a heap
        self.seq = 0

    def sample(self, t0: float, dt: float, trace: np.ndarray, ids: list[str]) -> None:
        """Telemetry samples of the dynamics steps after ``t0`` (trace: (S, 2, N, 3))."""
        if self.ideal:
            return
        for k in range(len(trace)):
            t_k = t0 + (k + 1) * dt
            if t_k + 1e-9 < self.next_sample:
                continue
            self.next_sample += self.period
            for d in self.injector.apply(t_k, trace[k, 0], trace[k, 1]):
                heapq.heappush(self.inbox, (d.deliver_at_s, self.seq,
                                            d.telemetry(ids[d.vehicle])))
                self.seq += 1

    def positions(self, t: float, ids: list[str], truth: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Positions the planner sees at ``t`` for ``ids``, and which of them are known."""
        if self.ideal:
            return truth, np.ones(len(ids), dtype=bool)
        while self.inbox and self.inbox[0][0] <= t:
            self.estimator.ingest(heapq.heappop(self.inbox)[2])
        pred = self.estimator.predict(ids, t)
        return pred.positions[pred.valid], pred.valid


def simulate(mission: Mission, options: SimOptions | None = None) -> SimResult:
    opts = options or SimOptions()
    cfg = mission.planner_config()
    if opts.freeze_allocation:
        cfg = replace(cfg, freeze_allocation=True)
    planner = Planner(cfg)
    rate = mission.control.rate_hz
    substeps = max(1, math.ceil(opts.dynamics_hz / rate))
    dt = 1.0 / (rate * substeps)
    model = VehicleModel(dt, floor_z=float(mission.arena.lo[2]))
    ids = [v.id for v in mission.vehicle_list()]
    state = model.initial(mission.start_positions())
    goals = mission.flight_goals()
    tracker = MissionTracker(goals=list(goals), tolerance=mission.goals.tolerance,
                             vehicles=len(ids))
    floor = float(mission.arena.lo[2])
    altitude = floor + mission.formation.altitude
    obstacles, room = cfg.obstacles, cfg.room
    writer = StepLogWriter(opts.log_path, mission_header(mission)) if opts.log_path else None
    perception = _Perception(mission)
    removals = sorted(opts.removals.items())
    goal_changes = sorted(opts.goal_changes.items())
    max_time = opts.max_time_s or (
        mission.timeouts.takeoff_s + mission.goals.timeout_s * len(goals)
        + mission.timeouts.land_s + 10.0
    )
    wall0 = time.perf_counter()
    t = 0.0
    phase = "takeoff"
    goal_started = 0.0
    step_count = 0

    def distances(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return obstacle_distance(q, obstacles), wall_distance(q, room)

    try:
        while phase != "done":
            if t > max_time:
                tracker.failure = f"mission did not finish within {max_time:.0f} s (simulated)"
                break
            while removals and removals[0][0] <= t:
                _, vid = removals.pop(0)
                if vid in ids:
                    k = ids.index(vid)
                    keep = np.arange(len(ids)) != k
                    state = model.remove(state, keep)
                    ids.pop(k)
                    tracker.vehicles_lost.append(vid)
                    if writer:
                        writer.event(t, "vehicle_lost", vid)
            while goal_changes and goal_changes[0][0] <= t:
                _, g = goal_changes.pop(0)
                tracker.add_goal_now(np.asarray(g, dtype=float))
                if writer:
                    writer.event(t, "goal", str(list(g)))
            q = state.position
            if len(ids) == 0:
                tracker.failure = "every vehicle was lost"
                break
            reallocated = False
            ferr: float | None = None
            assign = None
            goal = tracker.current_goal
            if phase == "takeoff":
                u = np.zeros_like(q)
                u[:, 2] = np.clip(2.0 * (altitude - q[:, 2]), -opts.takeoff_speed,
                                  opts.takeoff_speed)
                if np.all(np.abs(q[:, 2] - altitude) < 0.05):
                    phase, goal_started = "goals", t
                    continue
            elif phase == "goals":
                if tracker.done:
                    phase = "land"
                    continue
                if t - goal_started > mission.goals.timeout_s:
                    tracker.failure = (f"goal {tracker.goal_index + 1} not reached within "
                                       f"{mission.goals.timeout_s:.0f} s")
                    break
                seen, ok = perception.positions(t, ids, q)
                plan = planner.step(seen, goal, [v for v, k in zip(ids, ok, strict=True) if k])
                if not ok.all():  # no usable sample yet for some (dropouts): they hold
                    full = np.zeros_like(q)
                    full[ok] = plan.velocity
                    plan = replace(plan, velocity=full, assign=None)
                u, reallocated, ferr, assign = (plan.velocity, plan.reallocated,
                                                plan.formation_error, plan.assign)
                if tracker.check_arrival(q):
                    goal_started = t
                    if writer:
                        writer.event(t, "goal_reached", str(tracker.goals_reached))
            else:  # land
                u = np.zeros_like(q)
                u[:, 2] = -opts.land_speed
                if np.all(q[:, 2] <= floor + 0.02):
                    phase = "done"
                    tracker.completed = tracker.goals_reached == tracker.goals_total
                    continue
            u = saturate(u, cfg.gains.v_max)
            t_step = t
            state, trace = model.advance(state, u, substeps)
            perception.sample(t, dt, trace, ids)
            t += substeps * dt
            # Safety figures on this control step's positions and on every dynamics step after
            # it, so nothing between control steps is missed.
            snaps = np.concatenate([q[None], trace[:, 0]])
            d_o, d_w = distances(snaps.reshape(-1, 3))
            sep = min_separation_series(snaps)
            tracker.observe(t_step, ids, q, d_o, d_w, reallocated, ferr, separation=sep)
            if writer:
                d_now = d_o[: len(q)]
                writer.step(t_step, phase, tracker.goal_index if goal is not None else None,
                            goal, ids, q, u, assign, ferr if ferr is not None else float("nan"),
                            min_separation_series(q[None]),
                            float(d_now.min()) if len(d_now) else float("inf"))
            step_count += 1
            if opts.progress and step_count % max(1, int(rate)) == 0:
                opts.progress({
                    "t": t, "phase": phase, "goal": tracker.goal_index,
                    "goals_total": tracker.goals_total, "min_separation": tracker.min_separation,
                    "formation_error": ferr,
                })
        q = state.position
        if len(ids):
            tracker.observe(t, ids, q)
    finally:
        if writer:
            writer.close()
    wall = time.perf_counter() - wall0
    summary = tracker.summary(
        wall_clock_s=round(wall, 3),
        speedup=round((tracker.end_time or 0.0) / wall, 1) if wall > 0 else None,
        control_rate_hz=rate,
        dynamics_hz=round(1.0 / dt, 1),
    )
    return SimResult(summary, state.position.copy(), list(ids))
