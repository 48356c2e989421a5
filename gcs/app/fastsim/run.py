"""``gcs simulate``: a whole mission in fast time, flown by the live service's own supervisor.

The mission's vehicles are :class:`~gcs.app.fastsim.world.FastVehicle` handles of one
:class:`~gcs.app.fastsim.world.FastWorld` (the Eq. (8) model at ``dynamics_hz``, 200 Hz or
more), the clock is the world's (waiting advances it), and the
:class:`~gcs.flight.supervisor.Supervisor` flies them exactly as it flies real vehicles: the
same phases, the same control step (telemetry -> estimate -> plan -> observe -> log). There is
no network.

What the planner sees is what a link would deliver: the true state sampled at the telemetry rate,
passed through the mission's ``telemetry_faults`` and then the estimator. With no faults
configured (the default) the telemetry is the truth at each control step and passes the estimator
unfiltered. The figures are taken on the true positions at every dynamics step.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs.app.fastsim.timing import LinkTiming, TimingDraws
from gcs.app.fastsim.world import (
    FastWorld,
    PerfectTelemetry,
    SimulatedTelemetry,
    TruthObserver,
    WorldClock,
    WorldSettings,
)
from gcs.app.faults import FaultInjector
from gcs.estimation import SwarmEstimator
from gcs.flight.requests import GoalRefused
from gcs.flight.steplog import StepLogWriter, mission_header
from gcs.flight.supervisor import FlightRules, MissionAborted, Supervisor
from gcs.flight.verdict import SafetyJudge
from gcs.mission import Mission
from gcs.mission.status import MissionStatus, MissionSummary

__all__ = ["SimOptions", "SimResult", "SimulationInterrupted", "simulate"]

ProgressFn = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class SimOptions:
    dynamics_hz: float = 200.0
    log_path: Path | None = None
    freeze_allocation: bool = False
    # Vehicle removals, by simulated time (s) -> vehicle id: the vehicle falls silent (it is
    # lost), is taken out of the world, and the others reallocate to N-1.
    removals: Mapping[float, str] = field(default_factory=dict)
    # Autopilot failsafes, by simulated time (s) -> vehicle id(s): the vehicle's autopilot
    # lands it by itself then (FastWorld.failsafe_land), as a low battery, an offboard loss or
    # a geofence would; the supervisor sees it only in the telemetry.
    failsafe_lands: Mapping[float, str | tuple[str, ...]] = field(default_factory=dict)
    # Live goal changes, by simulated time (s) -> goal (x, y, z).
    goal_changes: Mapping[float, tuple[float, float, float]] = field(default_factory=dict)
    max_time_s: float | None = None
    takeoff_speed: float = 0.4  # m/s
    land_speed: float = 0.3  # m/s
    progress: ProgressFn | None = None
    # The live path's timing (late set points and steps, telemetry's tail); None: none.
    timing: LinkTiming | None = None


@dataclass
class SimResult:
    summary: MissionSummary
    positions: np.ndarray  # final true positions of the remaining vehicles
    ids: list[str]


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`simulate` once the swarm was landed; ``result`` is the run so far
    (its summary says ``interrupted: true``). A KeyboardInterrupt, so whatever ran the
    simulation (a batch) stops as it would have."""

    def __init__(self, result: SimResult) -> None:
        super().__init__("interrupted")
        self.result = result


# Fast time decides take-off on the true altitude, so it can ask for more than live flight.
_TAKEOFF_TOLERANCE_M = 0.05


def simulate(mission: Mission, options: SimOptions | None = None) -> SimResult:
    opts = options or SimOptions()
    cfg = mission.planner_config()
    if opts.freeze_allocation:
        cfg = replace(cfg, freeze_allocation=True)
    ids = [v.id for v in mission.vehicle_list()]
    draws = TimingDraws(opts.timing) if opts.timing is not None else None
    world = FastWorld(ids, mission.start_positions(), float(mission.arena.lo[2]), WorldSettings(
        control_rate_hz=mission.control.rate_hz, dynamics_hz=opts.dynamics_hz,
        v_max=cfg.gains.v_max, takeoff_speed=opts.takeoff_speed, land_speed=opts.land_speed),
        timing=draws)
    link = mission.telemetry_link()
    if link.faults.clean:
        feed: PerfectTelemetry | SimulatedTelemetry = PerfectTelemetry(world)
        estimator: PerfectTelemetry | SwarmEstimator = feed
    else:
        injector = FaultInjector(link.faults, np.random.default_rng(link.seed))
        feed = SimulatedTelemetry(world, injector, link.rate_hz, draws)
        # Stamps are on the simulated clock, which is also the planner's: a "local" clock.
        estimator = SwarmEstimator(replace(mission.estimator_settings(), stamp_clock="local"))
    max_time = opts.max_time_s or (
        mission.timeouts.takeoff_s + mission.goals.timeout_s * len(mission.flight_goals())
        + mission.timeouts.land_s + 10.0)
    clock = WorldClock(world, max_time, lambda: MissionAborted(
        f"mission did not finish within {max_time:.0f} s (simulated)"))
    writer = StepLogWriter(opts.log_path, mission_header(mission)) if opts.log_path else None
    progress = _Progress(opts.progress, world) if opts.progress else None
    sup = Supervisor(
        mission, world.handles, clock, log_writer=writer,
        on_status=progress.status if progress else None,
        estimator=estimator, feed=feed,
        observer=TruthObserver(world, cfg.obstacles, cfg.room,
                               SafetyJudge(cfg.safety, cfg.obstacles, cfg.room)),
        planner_config=cfg, flight_states=world,
        rules=FlightRules(takeoff_tolerance_m=_TAKEOFF_TOLERANCE_M, offloop_allocation=False,
                          status_period_s=1.0),
    )
    for t, vid in sorted(opts.removals.items()):
        world.at(t, lambda vid=vid: world.remove(vid))
    for t, who in sorted(opts.failsafe_lands.items()):
        for vid in (who,) if isinstance(who, str) else who:
            world.at(t, lambda vid=vid: world.failsafe_land(vid))
    for t, g in sorted(opts.goal_changes.items()):
        world.at(t, lambda g=g: _live_goal(sup, g))
    wall0 = time.perf_counter()
    interrupted = False
    try:
        asyncio.run(sup.run())
    except KeyboardInterrupt:
        # asyncio.run turns Ctrl-C into a cancellation: the supervisor landed everyone first.
        interrupted = True
        sup.tracker.interrupted = True
        sup.tracker.failure = sup.tracker.failure or "interrupted"
    finally:
        if writer:
            writer.close()
    wall = time.perf_counter() - wall0
    tracker = sup.tracker
    summary = tracker.summary(
        wall_clock_s=round(wall, 3),
        speedup=round((tracker.end_time or 0.0) / wall, 1) if wall > 0 else None,
        control_rate_hz=mission.control.rate_hz,
        dynamics_hz=round(1.0 / world.dt, 1),
    )
    result = SimResult(summary, world.state.position.copy(), list(world.ids))
    if interrupted:
        raise SimulationInterrupted(result)
    return result


class _Progress:
    """The supervisor's status, as the ``gcs simulate`` progress display wants it."""

    def __init__(self, fn: ProgressFn, world: FastWorld) -> None:
        self.fn = fn
        self.world = world

    def status(self, st: MissionStatus) -> None:
        self.fn({"t": self.world.t, "phase": st.phase.value, "goal": st.goal_index,
                 "goals_total": st.goals_total, "min_separation": st.lowest_separation_m,
                 "formation_error": st.formation_error_m})


def _live_goal(sup: Supervisor, goal: tuple[float, float, float]) -> None:
    """A scripted live goal; one the checks refuse is in the summary's ``live_goals``."""
    with contextlib.suppress(GoalRefused):
        sup.request_goal(np.asarray(goal, dtype=float), sender="simulate")
