"""Live goals in flight: refused ones are never flown, accepted ones are, and the summary says
which goals were the mission's and which were not.

Fast time (the supervisor flying the fast-time world, as in test_supervisor.py) on
``missions/short.yaml``: two mission goals, (4.6, 1.6, 1) then (4.6, 3.6, 1), a cylinder of
radius 0.3 m at (3.0, 1.6).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gcs.app.fastsim.world import (
    FastWorld,
    PerfectTelemetry,
    TruthObserver,
    WorldClock,
    WorldSettings,
)
from gcs.flight.requests import MAX_LIVE_GOALS, GoalRefused, OperatorRequests
from gcs.flight.supervisor import FlightRules, MissionAborted, Supervisor
from gcs.mission import Mission, load_mission
from gcs.mission.status import LiveGoalOutcome, MissionEvent, MissionStatus, Phase

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


Schedule = Callable[[Supervisor], dict[float, Callable[[], object]]]


def _fly(mission: Mission, schedule: Schedule) -> tuple[dict, Supervisor, list, list]:
    """Fly ``mission`` with each action of ``schedule(supervisor)`` run at its simulated time
    (s); the summary (JSON form), the supervisor, its events and its statuses."""
    cfg = mission.planner_config()
    ids = [v.id for v in mission.vehicle_list()]
    world = FastWorld(
        ids,
        mission.start_positions(),
        float(mission.arena.lo[2]),
        WorldSettings(control_rate_hz=mission.control.rate_hz, v_max=cfg.gains.v_max),
    )
    truth = PerfectTelemetry(world)
    events: list[tuple[MissionEvent, str]] = []
    statuses: list[MissionStatus] = []
    sup = Supervisor(
        mission,
        world.handles,
        WorldClock(world, 300.0, lambda: MissionAborted("out of simulated time")),
        estimator=truth,
        feed=truth,
        observer=TruthObserver(world, cfg.obstacles, cfg.room),
        rules=FlightRules(takeoff_tolerance_m=0.05, offloop_allocation=False),
        on_event=lambda e, v, d: events.append((e, d)),
        on_status=statuses.append,
    )
    for t, action in schedule(sup).items():
        world.at(t, action)
    return asyncio.run(sup.run()).as_dict(), sup, events, statuses


def _try(sup: Supervisor, goal: list[float], sender: str, refusals: list[str]) -> None:
    try:
        sup.request_goal(np.asarray(goal), sender)
    except GoalRefused as exc:
        refusals.append(str(exc))


REFUSED = {  # goal -> words of the reason
    (3.0, 1.6, 1.0): "inside obstacles.0",
    (2.0, 2.0, 0.0): "above the floor",
    (0.0, 2.5, 1.0): "from the wall x = 0",
    (100.0, 100.0, 100.0): "outside the arena",
}


def test_refused_goals_are_never_flown_and_the_mission_completes() -> None:
    refusals: list[str] = []
    s, sup, events, statuses = _fly(
        load_mission(SHORT),
        lambda sup: {
            6.0 + 0.1 * k: (lambda g=g: _try(sup, list(g), "mallory", refusals))
            for k, g in enumerate(REFUSED)
        },
    )
    assert len(refusals) == 4
    for (goal, words), reason, listed in zip(
        REFUSED.items(), refusals, s["live_goals"], strict=True
    ):
        assert words in reason and listed["reason"] == reason
        assert listed["position"] == list(goal) and listed["sender"] == "mallory"
        assert not listed["accepted"] and listed["outcome"] == "refused"
        assert listed["flown_from_s"] is None and not listed["reached"]
    # Never flown: no goal event, no status with a live goal, the mission's goals as planned.
    assert not [d for e, d in events if e is MissionEvent.GOAL]
    assert all(st.goal_source == "" for st in statuses)
    assert s["completed"] and s["outcome"] == "completed" and s["goals_reached"] == 2
    assert s["mission_goals_skipped"] == 0
    assert s["min_obstacle_distance_m"] >= 0.1
    assert sup.tracker.goals_reached == 2


def test_accepted_goals_are_flown_and_listed_with_their_senders() -> None:
    # Goal 1 (alice) replaces the first mission goal; goal 2 (bob) replaces goal 1 before it is
    # reached; after bob's is reached the swarm flies the mission's second goal.
    s, sup, events, statuses = _fly(
        load_mission(SHORT),
        lambda sup: {
            6.0: lambda: sup.request_goal(np.array([3.0, 3.5, 1.0]), "alice@ops"),
            7.0: lambda: sup.request_goal(np.array([1.5, 3.0, 1.2]), "bob@ops"),
        },
    )
    a, b = s["live_goals"]
    assert (a["sender"], a["outcome"], a["replaced"]) == ("alice@ops", "replaced", "mission goal 1")
    assert (b["sender"], b["outcome"], b["replaced"]) == ("bob@ops", "reached", "live goal 1")
    assert a["accepted"] and b["accepted"] and b["reached"] and not a["reached"]
    assert a["flown_from_s"] < b["flown_from_s"] < b["reached_s"]
    # The mission's first goal was never flown: not completed, whatever was reached.
    assert (s["completed"], s["outcome"]) == (False, "live goals")
    assert (s["goals_reached"], s["goals_total"], s["mission_goals_skipped"]) == (1, 2, 1)
    flown = [d for e, d in events if e is MissionEvent.GOAL]
    assert len(flown) == 2 and "from alice@ops" in flown[0] and "from bob@ops" in flown[1]
    reached = [d for e, d in events if e is MissionEvent.GOAL_REACHED]
    assert reached == ["live goal 2 [1.5, 3, 1.2] from bob@ops reached", "1/2"]
    # The status names the live goal's sender while it is flown.
    assert {st.goal_source for st in statuses} >= {"alice@ops", "bob@ops", ""}
    assert "1/2 mission goals reached, 1 replaced by live goals" in sup.status.message


def test_after_the_goals_no_goal_is_accepted_and_a_waiting_one_was_not_flown() -> None:
    mission = load_mission(SHORT)
    requests = OperatorRequests(mission)
    requests.request_goal([2.0, 2.0, 1.0], "alice")
    requests.close("the mission's goals are over: the swarm is landing")
    with pytest.raises(GoalRefused, match="goals are over"):
        requests.request_goal([2.0, 2.5, 1.0], "bob")
    assert requests.take_goal() is None
    first, second = requests.log.final()
    assert (first.outcome, second.outcome) == (LiveGoalOutcome.NOT_FLOWN, LiveGoalOutcome.REFUSED)


def test_a_land_request_leaves_the_live_goal_not_reached() -> None:
    s, sup, _, _ = _fly(
        load_mission(SHORT),
        lambda sup: {
            6.0: lambda: sup.request_goal(np.array([1.0, 4.0, 1.0]), "alice"),
            7.0: sup.request_land,
        },
    )
    (g,) = s["live_goals"]
    assert g["outcome"] == "not reached" and g["reached_s"] is None
    assert s["outcome"] == "landed before the last goal" and not s["completed"]
    assert sup.status.phase == Phase.DONE


def test_a_flood_of_goals_is_bounded() -> None:
    requests = OperatorRequests(load_mission(SHORT))
    for k in range(MAX_LIVE_GOALS):
        with pytest.raises(GoalRefused):
            requests.request_goal([100.0 + k, 0.0, 1.0], "flood")
    with pytest.raises(GoalRefused, match="too many live goals"):
        requests.request_goal([2.0, 2.0, 1.0], "alice")
    assert len(requests.log) == MAX_LIVE_GOALS and requests.take_goal() is None
