"""The landing steers clear of vehicles on the floor: a vehicle whose spot is over a lost one
(or over another one's spot) moves aside under the safety filter before it comes down
(:mod:`gcs.flight.aside`, :mod:`gcs.flight.landing`). The choice of spot, then flights in fast
time with the simulator's scripted failsafe (``SimOptions.failsafe_lands``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.app.fastsim import SimOptions, simulate
from gcs.flight.aside import LandingSpots, SpotRules, aside_point, blocked_spots
from gcs.flight.losses import LOST_RADIUS_M
from gcs.formation.obstacles import Cylinder
from gcs.formation.safety_settings import SafetySettings
from gcs.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
ARROW = ROOT / "missions" / "arrow.yaml"

RULES = SpotRules.of(SafetySettings(), LOST_RADIUS_M)
LO, HI = (0.0, 0.0, 0.0), (6.0, 5.0, 2.0)
NONE = np.zeros((0, 2))


def _gap(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.hypot(*(np.asarray(a)[:2] - np.asarray(b)[:2])))


# ----- the choice of spot (pure) -------------------------------------------------------------
def test_the_rules_of_a_mission() -> None:
    s = SafetySettings()
    # A lost vehicle's sphere with the obstacle margin is wider than the separation here.
    assert RULES.footprint_m == pytest.approx(LOST_RADIUS_M + s.obstacle_margin_m
                                              + s.position_error_m)
    assert RULES.pair_m == s.min_separation_m
    assert RULES.wall_m == pytest.approx(s.wall_margin_m + s.position_error_m)
    wide = SpotRules.of(SafetySettings(min_separation_m=0.5), LOST_RADIUS_M)
    assert wide.footprint_m == pytest.approx(0.5 + s.position_error_m)


def test_a_spot_over_a_lost_vehicle_moves_radially_to_the_nearest_clear_point() -> None:
    lost = np.array([[2.0, 2.0]])
    need = RULES.footprint_m + RULES.margin_m
    spot = aside_point(np.array([2.1, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI)
    np.testing.assert_allclose(spot, [2.0 + need, 2.0], atol=1e-5)
    # The same inputs, the same spot; a clear spot stays where it is.
    again = aside_point(np.array([2.1, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI)
    assert np.array_equal(spot, again)
    np.testing.assert_array_equal(
        aside_point(np.array([3.0, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI), [3.0, 2.0])
    # Straight over it (no way is away): towards the arena's middle.
    over = aside_point(np.array([2.0, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI)
    assert _gap(over, lost[0]) == pytest.approx(need, abs=1e-5)
    mid = np.array([3.0, 2.5]) - lost[0]
    assert np.dot(over - lost[0], mid / np.linalg.norm(mid)) == pytest.approx(need, abs=1e-5)


def test_the_nearest_clear_point_keeps_clear_of_the_other_spots_and_the_obstacles() -> None:
    lost = np.array([[2.0, 2.0]])
    need = RULES.footprint_m + RULES.margin_m
    # Radially away (+x) lands on another vehicle's spot: the next clear point along the ray.
    other = np.array([[2.0 + need, 2.0]])
    spot = aside_point(np.array([2.1, 2.0]), 1.0, 0.0, lost, other, RULES, LO, HI)
    assert _gap(spot, lost[0]) >= need - 1e-6
    assert _gap(spot, other[0]) >= RULES.pair_m + RULES.margin_m - 1e-6
    # A pillar on that side: its column is never clear there, so another way.
    pillar = Cylinder(center=(2.0 + need + 0.2, 2.0), radius=0.3, z_min=0.0, z_max=2.0)
    spot = aside_point(np.array([2.1, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI, (pillar,))
    assert _gap(spot, lost[0]) >= need - 1e-6
    d, _ = pillar.distance_normal(np.array([[spot[0], spot[1], z] for z in (0.0, 0.5, 1.0)]))
    assert d.min() >= RULES.obstacle_m + RULES.margin_m - 1e-6


def test_a_lost_vehicle_near_a_wall_sends_the_spot_along_the_wall() -> None:
    # The spot is between the wall x = 0 and the lost vehicle: radially away is into the wall.
    lost = np.array([[0.3, 2.0]])
    need = RULES.footprint_m + RULES.margin_m
    spot = aside_point(np.array([0.25, 2.0]), 1.0, 0.0, lost, NONE, RULES, LO, HI)
    assert _gap(spot, lost[0]) >= need - 1e-6
    assert spot[0] >= LO[0] + RULES.wall_m + RULES.margin_m - 1e-9
    assert abs(spot[1] - 2.0) > abs(spot[0] - 0.25)  # along the wall, not into it
    # In a corner: out of it, inside both walls.
    corner = np.array([[0.25, 0.25]])
    spot = aside_point(np.array([0.2, 0.2]), 1.0, 0.0, corner, NONE, RULES, LO, HI)
    assert _gap(spot, corner[0]) >= need - 1e-6
    assert min(spot) >= RULES.wall_m + RULES.margin_m - 1e-9


def test_with_no_clear_point_within_reach_the_least_short_one() -> None:
    # A corridor too narrow and too short for any clear spot: still a spot, inside, and the
    # same one each time.
    lost = np.array([[0.5, 0.3]])
    hi = (1.0, 0.6, 2.0)
    spot = aside_point(np.array([0.55, 0.3]), 1.0, 0.0, lost, NONE, RULES, LO, hi)
    assert np.all(np.isfinite(spot))
    assert np.array_equal(spot, aside_point(np.array([0.55, 0.3]), 1.0, 0.0, lost, NONE,
                                            RULES, LO, hi))
    assert _gap(spot, lost[0]) > 0.05  # farther than where it was


def test_which_spots_are_blocked() -> None:
    lost = np.array([[1.0, 1.0]])
    spots = np.array([[1.1, 1.0], [3.0, 1.0], [3.0 + RULES.pair_m + 0.01, 1.0],
                      [5.0, 1.0], [5.05, 1.0]])
    heights = np.array([0.5, 1.0, 1.0, 0.6, 1.0])
    # Over the lost one; side by side farther than the separation: not; one over the other:
    # the higher one.
    assert blocked_spots(spots, heights, lost, RULES).tolist() == [True, False, False,
                                                                  False, True]
    # One already moving aside is the one that moves again.
    movers = np.array([False, False, False, True, False])
    assert blocked_spots(spots, heights, lost, RULES, movers).tolist() == [True, False, False,
                                                                          True, False]
    assert not blocked_spots(spots[1:3], heights[1:3], NONE, RULES).any()


def test_landing_spots_are_kept_once_chosen_and_cheap_when_nothing_is_blocked() -> None:
    ids = ["a", "b", "c"]
    q = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0], [3.0, 1.0, 1.0]])
    spots = LandingSpots(RULES, LO, HI, 0.0)
    assert spots.update(ids, q, NONE) is None and spots.targets == {}
    lost = np.array([[2.05, 1.0]])
    aside = spots.update(ids, q, lost)
    assert aside is not None and np.isnan(aside[[0, 2]]).all()
    assert _gap(aside[1], lost[0]) >= RULES.footprint_m + RULES.margin_m - 1e-6
    assert _gap(aside[1], q[0]) >= RULES.pair_m and _gap(aside[1], q[2]) >= RULES.pair_m
    # On its way there it keeps that spot.
    q2 = q.copy()
    q2[1, :2] = 0.5 * (q[1, :2] + aside[1])
    np.testing.assert_array_equal(spots.update(ids, q2, lost)[1], aside[1])
    # A vehicle without an estimate is neither blocked nor in the way.
    q3 = q.copy()
    q3[0] = np.nan
    assert np.isnan(spots.update(ids, q3, lost)[0]).all()


# ----- flights in fast time ------------------------------------------------------------------
def test_a_vehicle_landed_by_its_failsafe_under_a_final_slot_is_not_landed_on() -> None:
    # At 12 s uav3's failsafe lands it under a slot of the last goal's formation; that slot's
    # vehicle (uav7) used to be stopped just above it by the filter and then landed on it by
    # its autopilot (0.02 m apart).
    mission = load_mission(ARROW)
    gone = mission.vehicle_list()[2].id
    res = simulate(mission, SimOptions(failsafe_lands={12.0: gone}))
    s = res.summary.as_dict()
    assert s["goals_reached"] == s["goals_total"] == 3 and s["outcome"] == "vehicles left"
    assert s["vehicles_lost"] == [gone]
    assert s["safe"] and s["min_separation_m"] >= mission.safety.min_separation_m
    p = res.positions
    assert np.all(p[:, 2] <= mission.arena.lo[2] + 0.02)  # everyone on the floor
    k = res.ids.index(gone)
    rules = SpotRules.of(mission.safety, LOST_RADIUS_M)
    for j in range(len(p)):
        if j != k:
            assert _gap(p[j], p[k]) >= rules.footprint_m
    moved = min(_gap(p[j], p[k]) for j in range(len(p)) if j != k)
    assert moved < rules.footprint_m + 2 * rules.margin_m  # the one moved aside, just enough


def _corridor() -> dict:
    """Two vehicles in a corridor 0.7 m wide along x: ``a`` lands by itself where it takes
    off, ``b`` flies to the goal right over it."""
    return {
        "name": "corridor",
        "vehicles": [{"id": "a", "link": "sim://", "start": [1.0, 0.35, 0.0]},
                     {"id": "b", "link": "sim://", "start": [2.0, 0.35, 0.0]}],
        "formation": {"shape": "line", "spacing": 0.3, "altitude": 1.0},
        "gains": {"delta": 0.004, "safety_priority": True},
        "arena": {"size": [4.0, 0.7, 2.0], "wall_influence": 0.4},
        "goals": {"points": [[1.0, 0.35, 1.0]], "order": "sequence", "tolerance": 0.05,
                  "timeout_s": 60},
        "control": {"rate_hz": 20},
        "timeouts": {"connect_s": 20, "vehicle_lost_s": 1.0, "takeoff_s": 20, "land_s": 20},
    }


def test_a_lost_vehicle_near_the_walls_the_spot_moves_along_them() -> None:
    mission = parse_mission(_corridor(), "corridor")
    # 2.7 s: just after the take-off (at 2.65 s the vehicles start on set points).
    res = simulate(mission, SimOptions(failsafe_lands={2.7: "a"}))
    s = res.summary.as_dict()
    assert s["vehicles_lost"] == ["a"] and s["goals_reached"] == 1
    assert s["safe"] and s["min_separation_m"] >= mission.safety.min_separation_m
    a, b = (res.positions[res.ids.index(v)] for v in "ab")
    rules = SpotRules.of(mission.safety, LOST_RADIUS_M)
    assert _gap(a, b) >= rules.footprint_m
    # Across the corridor there is no room to get clear: it went along it, inside the walls.
    assert abs(b[0] - a[0]) > abs(b[1] - a[1])
    assert rules.wall_m <= b[1] <= mission.arena.hi[1] - rules.wall_m
    assert b[2] <= mission.arena.lo[2] + 0.02
