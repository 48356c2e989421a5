"""Goal arrival is judged on the vehicles that have a position, and the summary names each
lost vehicle once (gcs/flight/tracker.py)."""

from __future__ import annotations

import numpy as np

from gcs.flight.tracker import MissionTracker


def _tracker() -> MissionTracker:
    return MissionTracker(goals=[np.array([42.2, 69.5, 1.5])], tolerance=0.5, vehicles=3)


def test_a_vehicle_without_a_position_does_not_make_a_far_goal_reached() -> None:
    t = _tracker()
    far = np.array([[28.0, 16.0, 1.5], [29.0, 17.0, 1.5], [np.nan, np.nan, np.nan]])
    assert not t.check_arrival(far)  # a NaN barycenter used to compare as "within tolerance"
    assert t.goals_reached == 0


def test_no_position_at_all_is_not_an_arrival() -> None:
    t = _tracker()
    assert not t.check_arrival(np.full((3, 3), np.nan))
    assert not t.check_arrival(np.zeros((0, 3)))


def test_arrival_on_the_vehicles_with_a_position() -> None:
    t = _tracker()
    near = np.array([[42.0, 69.4, 1.5], [42.4, 69.6, 1.5], [np.nan, np.nan, np.nan]])
    assert t.check_arrival(near)
    assert t.goals_reached == 1 and t.last_arrival == "1/1"


def test_a_vehicle_lost_twice_is_one_vehicle_in_the_summary() -> None:
    t = _tracker()
    t.vehicles_lost.extend(["b", "a", "b", "b", "c", "a"])  # lost, rejoined, lost again ...
    assert t.summary().vehicles_lost == ("b", "a", "c")  # in the order first lost
