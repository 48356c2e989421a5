"""The mission summary's JSON form: every figure, plus the live or the fast-time fields."""

from __future__ import annotations

import json

from gcs.mission.status import MissionSummary, VehicleOutcome

FIGURES = dict(vehicles=2, goals_total=1, goals_reached=1, completed=True, duration_s=10.0,
               min_separation_m=0.3, min_obstacle_distance_m=None, min_wall_distance_m=0.5,
               final_formation_error_m=0.01, reallocations=0, distance_flown_m=4.0)


def test_fast_time_summary_has_its_run_fields_and_no_vehicle_outcomes() -> None:
    s = MissionSummary(**FIGURES, wall_clock_s=0.1, speedup=100.0, control_rate_hz=20.0,
                       dynamics_hz=200.0).as_dict()
    assert list(s)[:13] == [*FIGURES, "vehicles_lost", "failure"]
    assert s["speedup"] == 100.0 and "vehicles_final" not in s
    assert s["min_obstacle_distance_m"] is None  # never measured: null, not missing
    json.dumps(s)


def test_live_summary_lists_each_vehicle_and_no_fast_time_fields() -> None:
    s = MissionSummary(**FIGURES, vehicles_lost=("b",), failure="x", vehicles_final={
        "a": VehicleOutcome(armed=False, landed="on_ground"),
        "b": VehicleOutcome(armed=None, landed=None)}).as_dict()
    assert s["vehicles_final"] == {"a": {"armed": False, "landed": "on_ground"},
                                   "b": {"armed": None, "landed": None}}
    assert s["vehicles_lost"] == ["b"] and "speedup" not in s and "wall_clock_s" not in s
    json.dumps(s)
