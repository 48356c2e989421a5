"""Live goals are checked by the rule the mission's goals meet at load: same code, same words.

``missions/short.yaml``: a 6 x 5 x 2 m room with walls, a cylinder of radius 0.3 m at
(3.0, 1.6) from the floor to the ceiling, 4 vehicles in an arrow of spacing 0.6 m, margins 0.1 m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.mission import MissionError, load_mission, parse_mission
from gcs.mission.feasibility import live_goal_refusal

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"

# (live goal, words its refusal must hold): one per rule of a goal at load.
REFUSED = {
    "inside the cylinder": ([3.0, 1.6, 1.0], "is inside obstacles.0"),
    "grazing the cylinder": ([3.0, 1.95, 1.0], "0.05 m from obstacles.0"),
    "on the floor": ([2.0, 2.0, 0.0], "0 m above the floor"),
    "under the ceiling": ([2.0, 2.0, 1.95], "0.05 m under the ceiling z = 2"),
    "on a wall": ([0.0, 2.5, 1.0], "0 m from the wall x = 0"),
    "near a wall": ([2.0, 4.95, 1.0], "0.05 m from the wall y = 5"),
    "formation over a wall": ([5.85, 2.5, 1.0], "crosses the wall x = 6"),
}


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_a_live_goal_is_refused_with_the_load_time_reason(name: str) -> None:
    point, words = REFUSED[name]
    mission = load_mission(SHORT)
    reason = live_goal_refusal(mission, point)
    assert reason is not None and words in reason, reason
    # One rule, one place: the same point as the file's goal gets the same words.
    data = mission.model_dump()
    data["goals"]["points"] = [point]
    with pytest.raises(MissionError) as err:
        parse_mission(data, "m.yaml")
    assert str(err.value) == f"m.yaml: goals.points.0: {reason}"


@pytest.mark.parametrize(
    "point, words",
    [
        ([100.0, 100.0, 100.0], "goal [100, 100, 100] is outside the arena [0, 0, 0]..[6, 5, 2]"),
        ([float("nan"), 1.0, 1.0], "three finite numbers"),
        ([1.0, 2.0], "three numbers"),
        ("up", "three numbers"),
    ],
)
def test_points_that_are_not_in_the_room_are_refused(point: object, words: str) -> None:
    reason = live_goal_refusal(load_mission(SHORT), point)
    assert reason is not None and words in reason, reason


def test_goals_clear_of_everything_are_accepted() -> None:
    mission = load_mission(SHORT)
    for point in ([2.0, 2.0, 1.0], [4.6, 3.6, 1.0], [1.0, 4.0, 0.5], [3.0, 2.6, 1.9]):
        assert live_goal_refusal(mission, point) is None, point
    # The file's own goals pass, of course.
    for point in mission.goals.points:
        assert live_goal_refusal(mission, point) is None


def test_the_formation_is_checked_from_where_the_swarm_is() -> None:
    # The arrow's heading at a goal is Eq. (1) from the swarm: 0.45 m from the wall y = 5, the
    # 4-vehicle arrow (1.04 m deep, 1.2 m wide) fits when it comes from the south (heading
    # 90 deg: its width lies along x) but not from the west (its width along y).
    mission = load_mission(SHORT)
    goal = [3.0, 4.55, 1.0]
    assert live_goal_refusal(mission, goal, came_from=np.array([3.0, 1.0, 1.0])) is None
    reason = live_goal_refusal(mission, goal, came_from=np.array([0.5, 4.55, 1.0]))
    assert reason is not None and "heading 0 deg" in reason and "wall y = 5" in reason


def test_without_walls_only_the_floor_and_the_obstacles_count() -> None:
    data = load_mission(SHORT).model_dump()
    data["arena"]["walls"] = False
    mission = parse_mission(data)
    assert live_goal_refusal(mission, [0.0, 2.5, 1.0]) is None  # on the room's side: no wall
    assert live_goal_refusal(mission, [5.9, 2.5, 2.0]) is None  # formation over the side too
    assert "above the floor" in (live_goal_refusal(mission, [2.0, 2.0, 0.05]) or "")
    assert "inside obstacles.0" in (live_goal_refusal(mission, [3.0, 1.6, 1.0]) or "")
    assert "outside the arena" in (live_goal_refusal(mission, [7.0, 2.5, 1.0]) or "")
