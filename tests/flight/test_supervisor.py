"""The supervisor's phases on fast-time vehicles: the same code that flies `gcs start`.

The vehicles are the fast-time world's (:mod:`gcs.app.fastsim.world`) and the clock is the
world's, so these tests run in simulated time: nothing here waits on the wall clock.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gcs.app.fastsim.world import (
    FastVehicle,
    FastWorld,
    PerfectTelemetry,
    TruthObserver,
    WorldClock,
    WorldSettings,
)
from gcs.estimation import SwarmEstimator
from gcs.flight.requests import OperatorRequests
from gcs.flight.steplog import StepLogWriter, mission_header, read_log
from gcs.flight.supervisor import FlightRules, MissionAborted, Supervisor
from gcs.mission import Mission, load_mission
from gcs.mission.status import MissionEvent, MissionStatus, Phase

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


def _supervisor(mission: Mission, log: Path | None = None, max_time: float = 300.0,
                **kwargs: object) -> tuple[Supervisor, FastWorld]:
    cfg = mission.planner_config()
    ids = [v.id for v in mission.vehicle_list()]
    world = FastWorld(ids, mission.start_positions(), float(mission.arena.lo[2]),
                      WorldSettings(control_rate_hz=mission.control.rate_hz, v_max=cfg.gains.v_max))
    truth = PerfectTelemetry(world)
    writer = StepLogWriter(log, mission_header(mission)) if log else None
    clock = WorldClock(world, max_time, lambda: MissionAborted("out of simulated time"))
    sup = Supervisor(mission, world.handles, clock, log_writer=writer, estimator=truth,
                     feed=truth, observer=TruthObserver(world, cfg.obstacles, cfg.room),
                     rules=FlightRules(takeoff_tolerance_m=0.05, offloop_allocation=False),
                     **kwargs)  # type: ignore[arg-type]
    return sup, world


def test_phases_run_in_order_and_every_phase_is_observed(tmp_path: Path) -> None:
    mission = load_mission(SHORT)
    statuses: list[MissionStatus] = []
    events: list[MissionEvent] = []
    sup, world = _supervisor(mission, tmp_path / "log.jsonl", on_status=statuses.append,
                             on_event=lambda e, v, d: events.append(e))
    summary = asyncio.run(sup.run()).as_dict()
    sup.control.log_writer.close()  # type: ignore[union-attr]
    assert summary["completed"] and summary["failure"] is None
    phases = [s.phase for s in statuses]
    order = [Phase.CONNECT, Phase.ARM, Phase.TAKEOFF, Phase.GOALS, Phase.LAND, Phase.DONE]
    assert [p for p in order if p in phases] == order
    assert [phases.index(p) for p in order] == sorted(phases.index(p) for p in order)
    assert events.count(MissionEvent.GOAL_REACHED) == len(mission.flight_goals())
    log = read_log(tmp_path / "log.jsonl")
    logged = [st["phase"] for st in log.steps]
    assert logged[0] == "takeoff" and logged[-1] == "land" and "goals" in logged
    # One observation per control step: consecutive steps one period apart.
    t = np.array([st["t"] for st in log.steps])
    assert np.allclose(np.diff(t), 1.0 / mission.control.rate_hz, atol=1e-6)
    # Every vehicle landed and disarmed itself, as an autopilot does.
    assert all(not h.telemetry().armed for h in world.handles.values())  # type: ignore[union-attr]
    assert np.all(world.state.position[:, 2] <= mission.arena.lo[2] + 0.02)


def test_on_connected_is_called_once_after_connect_before_arming() -> None:
    """gcs start freezes its start-up heap there (gcs.bus.tuning.settle_heap): the hook runs
    once, when every vehicle is connected and none is armed yet."""
    mission = load_mission(SHORT)
    seen: list[tuple[Phase, bool]] = []
    flying: list[tuple[Supervisor, FastWorld]] = []

    def connected() -> None:
        sup, world = flying[0]
        armed = any(h.telemetry().armed for h in world.handles.values())  # type: ignore[union-attr]
        seen.append((sup.status.phase, armed))

    flying.append(_supervisor(mission, on_connected=connected))
    assert asyncio.run(flying[0][0].run()).completed
    assert seen == [(Phase.CONNECT, False)]


def test_land_request_lands_before_the_last_goal() -> None:
    mission = load_mission(SHORT)
    requests = OperatorRequests(mission)
    sup, world = _supervisor(mission, requests=requests)
    world.at(8.0, requests.request_land)
    summary = asyncio.run(sup.run()).as_dict()
    assert not summary["completed"] and summary["failure"] is None
    assert summary["goals_reached"] < summary["goals_total"]
    assert sup.status.phase == Phase.DONE and "before the last goal" in sup.status.message
    assert np.all(world.state.position[:, 2] <= mission.arena.lo[2] + 0.02)


def test_live_goal_replaces_the_current_one() -> None:
    # The live goal replaces the first mission goal, which is then never flown: the summary
    # says so, and the mission is not completed although every goal flown last was reached.
    mission = load_mission(SHORT)
    sup, world = _supervisor(mission)
    goal = np.array([1.5, 2.5, 1.0])
    world.at(6.0, lambda: sup.request_goal(goal, "alice@ops"))
    summary = asyncio.run(sup.run()).as_dict()
    assert not summary["completed"] and summary["outcome"] == "live goals"
    assert summary["goals_total"] == 2 and summary["goals_reached"] == 1
    assert summary["mission_goals_skipped"] == 1
    (live,) = summary["live_goals"]
    assert live["sender"] == "alice@ops" and live["position"] == [1.5, 2.5, 1.0]
    assert live["accepted"] and live["reached"] and live["replaced"] == "mission goal 1"
    assert 6.0 <= live["flown_from_s"] < live["reached_s"]
    assert "live goals" in sup.status.message and sup.status.phase == Phase.DONE


def test_lost_vehicle_leaves_the_formation_and_the_rest_finish() -> None:
    mission = load_mission(SHORT)
    sup, world = _supervisor(mission)
    gone = mission.vehicle_list()[0].id
    world.at(6.0, lambda: world.remove(gone))
    summary = asyncio.run(sup.run()).as_dict()
    assert summary["completed"] and summary["vehicles_lost"] == [gone]
    assert gone not in sup.active and sup.status.lost == (gone,)


def test_out_of_time_aborts_with_the_reason_and_lands() -> None:
    mission = load_mission(SHORT)
    sup, _ = _supervisor(mission, max_time=5.0)
    summary = asyncio.run(sup.run()).as_dict()
    assert not summary["completed"] and summary["failure"] == "out of simulated time"
    assert sup.status.phase == Phase.FAILED


@pytest.mark.parametrize("goal", [[float("nan"), 1.0, 1.0], [100.0, 1.0, 1.0], [1.0, 2.0]])
def test_operator_goals_that_cannot_be_flown_are_refused(goal: list[float]) -> None:
    requests = OperatorRequests(load_mission(SHORT))
    with pytest.raises(ValueError, match="goal"):
        requests.request_goal(goal)
    assert requests.take_goal() is None


class _SlowLander(FastVehicle):
    """Takes 2 s of the world's time to accept LAND, as a radio link with retries may."""

    async def land(self) -> None:
        await self.world_clock.sleep_until(self.world_clock.now() + 2.0)
        await super().land()


def test_a_command_slower_than_the_track_timeout_loses_nobody() -> None:
    """While the supervisor waits for an answer it reads no telemetry; the tracks must not
    take that gap for the vehicles' silence (they stay connected throughout)."""
    mission = load_mission(SHORT)
    cfg = mission.planner_config()
    ids = [v.id for v in mission.vehicle_list()]
    world = FastWorld(ids, mission.start_positions(), float(mission.arena.lo[2]),
                      WorldSettings(control_rate_hz=mission.control.rate_hz, v_max=cfg.gains.v_max))
    clock = WorldClock(world, 300.0, lambda: MissionAborted("out of simulated time"))
    handles = {}
    for vid in ids:
        h = _SlowLander(world, vid)
        h.world_clock = clock  # type: ignore[attr-defined]
        handles[vid] = h
    # The live feed: the newest snapshot of each handle, once per control step.
    settings = dataclasses.replace(mission.estimator_settings(), stamp_clock="local")
    assert settings.timeout_s < 2.0
    sup = Supervisor(mission, handles, clock, estimator=SwarmEstimator(settings),
                     observer=TruthObserver(world, cfg.obstacles, cfg.room),
                     rules=FlightRules(takeoff_tolerance_m=0.05, offloop_allocation=False))
    summary = asyncio.run(sup.run()).as_dict()
    assert summary["completed"] and summary["vehicles_lost"] == []
    assert np.all(world.state.position[:, 2] <= mission.arena.lo[2] + 0.02)


def test_vehicles_entering_the_fallback_are_one_event_per_step(tmp_path: Path) -> None:
    """A thousand vehicles entering the filter's fallback on one step were a thousand events
    (step log, bus, status): now one per step, naming the first few; one vehicle alone reads
    as before (its id as the event's vehicle)."""
    from gcs.formation.safety import FilterReport

    mission = load_mission(SHORT)
    events: list[tuple[MissionEvent, str | None, str]] = []
    sup, _ = _supervisor(mission, tmp_path / "log.jsonl",
                         on_event=lambda e, v, d: events.append((e, v, d)))

    def step(*infeasible: str) -> list[tuple[MissionEvent, str | None, str]]:
        events.clear()
        sup._safety_events(FilterReport(0.0, 0, (), 0, tuple(infeasible)))
        return list(events)

    what = "safety constraints cannot all be met: flying out of them"
    fb = MissionEvent.SAFETY_FALLBACK
    assert step("uav3") == [(fb, "uav3", what)]
    assert step("uav3") == []  # the same spell
    assert step("uav3", "uav7") == [(fb, "uav7", what)]
    assert step() == []
    assert step("uav7", "uav3") == [(fb, None, f"uav3 and uav7: {what}")]
    assert step("uav3", "uav7", "uav9", "uav1") == [(fb, None, f"uav1 and uav9: {what}")]
    many = [f"uav{k}" for k in range(100, 145)]
    assert step(*many) == [(fb, None, f"uav100, uav101, uav102 and 42 more: {what}")]
    assert step() == [] and step("b", "a", "c") == [(fb, None, f"a, b and c: {what}")]
    sup.control.log_writer.close()  # type: ignore[union-attr]
    logged = [e for e in read_log(tmp_path / "log.jsonl").events
              if e.get("event") == "safety_fallback"]
    assert len(logged) == 6 and logged[0]["detail"] == f"uav3: {what}"
    assert logged[-1]["detail"] == f"a, b and c: {what}"
