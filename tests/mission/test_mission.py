"""Mission files: the shipped missions load; each broken file gets its clear one-line error."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.estimation import EstimatorSettings
from gcs.formation.controller import Gains
from gcs.formation.obstacles import Box, Cylinder, Obstacle, Sphere
from gcs.mission import MissionError, TelemetryFaults, TelemetryLink, load_mission, parse_mission
from gcs.mission.feasibility import takeoff_clearance

ROOT = Path(__file__).resolve().parents[2]
BROKEN = ROOT / "tests" / "mission" / "missions_broken"

# file -> substrings the message must contain (field and what was expected)
EXPECTED = {
    "01_yaml_syntax.yaml": ["line 3, column 1", "YAML syntax error"],
    "02_not_mapping.yaml": ["expected a YAML mapping"],
    "03_missing_goals.yaml": ["goals:", "required field is missing"],
    "04_goal_not_number.yaml": ["goals.points.0.1", "expected a number", "'abc'"],
    "05_goal_two_coords.yaml": ["goals.points.0", "expected 3 numbers [x, y, z]", "[1, 2]"],
    "06_goal_outside_arena.yaml": ["goals.points.0", "inside the arena [0, 0, 0]..[6, 5, 2]"],
    "07_unknown_shape.yaml": ["formation.shape", "expected one of arrow", "'hexagon'"],
    "08_negative_spacing.yaml": ["formation.spacing", "greater than 0", "-0.6"],
    "09_duplicate_ids.yaml": ["vehicles", "duplicate vehicle id 'a'"],
    "10_unknown_obstacle.yaml": ["obstacles.0", "sphere, box or cylinder", "pyramid"],
    "11_sphere_no_radius.yaml": ["obstacles.0.radius", "required field is missing"],
    "12_bad_rate.yaml": ["control.rate_hz", "greater than 0"],
    "13_bad_allocation.yaml": ["control.allocation", "'lap' or 'ilp'", "'greedy'"],
    "14_typo_field.yaml": ["formaton", "unknown field"],
    "15_link_not_uri.yaml": ["vehicles.0.link", "expected a link URI", "'14540'"],
    "16_goal_inside_obstacle.yaml": ["goals.points.0", "inside obstacles.0"],
    "17_box_inverted.yaml": ["obstacles.0", "min < max", "got min [2.0, 2.0, 0.0], max [1.0, 3"],
    "18_empty_file.yaml": ["the mission file is empty"],
    "19_altitude_above_ceiling.yaml": ["formation.altitude", "less than the arena height"],
    "20_system_id_range.yaml": ["vehicles.0.system_id", "less than or equal to 255", "300"],
    "21_start_outside.yaml": ["vehicles.0.start", "inside the arena"],
    "22_no_vehicles.yaml": ["vehicles", "at least one vehicle"],
    "23_gains_string.yaml": ["gains.k_a", "expected a number", "'fast'"],
    "24_duplicate_sysid.yaml": ["share system_id 1", "udpin://0.0.0.0:14540"],
    "25_unknown_link_scheme.yaml": ["vehicles.0.link", "unknown link scheme upd://"],
    "26_estimator_gate.yaml": ["estimator.gate_probability", "less than 1", "1.5"],
    "27_estimator_ca_needs_filterpy.yaml": ["estimator:", "expected backend 'filterpy' with "
                                            "model 'ca'", "got 'batch'"],
    "28_estimator_typo.yaml": ["estimator.posiiton_sigma_m", "unknown field"],
    "29_faults_probability.yaml": ["telemetry_faults.dropout_probability",
                                   "less than or equal to 1", "1.5"],
    "30_faults_not_number.yaml": ["telemetry_faults.latency_s", "expected a number", "'fast'"],
    "31_faults_bad_rate.yaml": ["telemetry_faults.rate_hz", "greater than 0", "got 0"],
    "32_grid_unknown_link_scheme.yaml": ["vehicles.link", "unknown link scheme upd://"],
    # Missions that invite contact (gcs/mission/feasibility.py, docs/missions.md).
    "33_sphere_center_nan.yaml": ["obstacles.0.center.0", "expected a finite number", "nan"],
    "34_v_max_inf.yaml": ["gains.v_max", "expected a finite number", "inf"],
    "35_arena_size_inf.yaml": ["arena.size.0", "expected a finite number", "inf"],
    "36_starts_too_close.yaml": ["vehicles.2.start: start [1.1, 1.05, 0] is 0.112 m from "
                                 "vehicles.0's start [1, 1, 0]", "safety.min_separation_m is 0.2"],
    "37_grid_spacing_below_separation.yaml": ["vehicles.spacing", "0.15 m",
                                              "safety.min_separation_m (0.2 m)"],
    "38_start_under_obstacle.yaml": ["vehicles.0.start", "take-off", "passes through obstacles.0"],
    "39_start_inside_obstacle.yaml": ["vehicles.0.start", "is inside obstacles.0"],
    "40_takeoff_grazes_obstacle.yaml": ["vehicles.0.start", "passes 0.05 m from obstacles.0",
                                        "safety.obstacle_margin_m is 0.1 m"],
    "41_start_on_wall.yaml": ["vehicles.0.start", "0.05 m from the wall x = 0",
                              "safety.wall_margin_m is 0.1 m"],
    "42_formation_spacing_below_separation.yaml": ["formation.spacing", "0.15 m",
                                                   "safety.min_separation_m (0.2 m)"],
    "43_goal_on_floor.yaml": ["goals.points.0", "0 m above the floor", "at least 0.1 m"],
    "44_goal_under_ceiling.yaml": ["goals.points.1", "0.05 m under the ceiling z = 2",
                                   "at most 1.9 m"],
    "45_goal_on_wall.yaml": ["goals.points.0", "0 m from the wall x = 6",
                             "safety.wall_margin_m is 0.1 m"],
    "46_goal_near_obstacle.yaml": ["goals.points.0", "0.05 m from obstacles.0",
                                   "safety.obstacle_margin_m is 0.1 m"],
    "47_formation_crosses_wall_at_goal.yaml": ["goals.points.0", "arrow formation of 7",
                                               "crosses the wall y = 5 by 0.288 m",
                                               "at least 0.388 m"],
    "48_formation_wider_than_arena.yaml": ["goals.points.0", "line formation of 12",
                                           "lower formation.spacing or enlarge the arena"],
    "49_altitude_under_ceiling.yaml": ["formation.altitude", "0.05 m under the ceiling",
                                       "at most 1.9 m"],
    # Link URIs and system ids, checked at load by every command (gcs/mission/uris.py).
    "50_missing_system_id.yaml": ["vehicles.0: system_id", "MAVLink vehicle",
                                  "add system_id: N"],
    "51_link_port_not_number.yaml": ["vehicles.0.link", "expected udpin://HOST:PORT",
                                     "'udpin://0.0.0.0:1454O'"],
    "52_link_no_port.yaml": ["vehicles.0.link", "expected tcp://HOST:PORT"],
    "53_link_unknown_option.yaml": ["vehicles.0.link", "unknown link option(s) signin",
                                    "known: ?signing="],
    "54_radio_bad_rate.yaml": ["vehicles.0.link", "radio://DONGLE/CHANNEL/RATE/ADDRESS",
                               "RATE: 250K, 1M, 2M, not '3M'"],
    "55_grid_udp_no_port.yaml": ["vehicles.link", "expected udp://HOST:PORT"],
}


def test_every_broken_file_is_listed() -> None:
    files = sorted(p.name for p in BROKEN.glob("*.yaml"))
    assert files == sorted(EXPECTED)
    assert len(files) >= 15


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_broken_mission_error(name: str) -> None:
    path = BROKEN / name
    with pytest.raises(MissionError) as info:
        load_mission(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ": ")
    for part in EXPECTED[name]:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_missing_file() -> None:
    with pytest.raises(MissionError, match="no such mission file"):
        load_mission(BROKEN / "does_not_exist.yaml")


@pytest.mark.parametrize("name", ["03_missing_goals.yaml", "04_goal_not_number.yaml"])
def test_cli_answers_one_line_no_traceback(name: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "simulate", "--mission", str(BROKEN / name), "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcs: ")


@pytest.mark.parametrize("path", sorted((ROOT / "missions").glob("*.yaml")))
def test_shipped_missions_load(path: Path) -> None:
    m = load_mission(path)
    assert m.vehicle_list()
    assert m.flight_goals()


def test_arrow_is_the_papers_experiment() -> None:
    m = load_mission(ROOT / "missions" / "arrow.yaml")
    assert len(m.vehicle_list()) == 7
    assert m.arena.size == (6.0, 5.0, 2.0)
    assert len(m.goals.points) == 3 and m.goals.order == "random"
    assert [o.type for o in m.obstacles] == ["sphere"]
    assert m.obstacles[0].center[:2] == (3.0, 2.5)
    starts = [v.start for v in m.vehicle_list()]
    assert all(s is not None and s[0] < 2.0 and s[1] < 2.0 and s[2] == 0.0 for s in starts)
    # The goals are in the three other corners.
    corners = {(g[0] > 3.0, g[1] > 2.5) for g in m.goals.points}
    assert corners == {(True, False), (True, True), (False, True)}


MINIMAL = {"vehicles": [{"id": "a"}], "goals": {"points": [[1, 1, 1]]}}


def test_sections_are_the_typed_settings_of_their_packages() -> None:
    m = load_mission(ROOT / "missions" / "arrow_faults.yaml")
    assert isinstance(m.gains, Gains) and m.gains.safety_priority and m.gains.delta == 0.004
    assert m.planner_config().gains is m.gains
    assert isinstance(m.estimator_settings(), EstimatorSettings)
    link = m.telemetry_link()
    assert isinstance(link, TelemetryLink) and isinstance(link.faults, TelemetryFaults)
    assert (link.rate_hz, link.seed) == (50.0, 1)
    assert link.faults.dropout_probability == 0.1 and link.faults.latency_s == 0.06
    assert not link.faults.clean
    clean = parse_mission(MINIMAL).telemetry_link()
    assert clean.faults.clean and (clean.rate_hz, clean.seed) == (50.0, 0)


def test_estimator_track_timeout_defaults_to_the_vehicle_lost_timeout() -> None:
    assert parse_mission(MINIMAL).estimator_settings().timeout_s == 1.0
    lost = {**MINIMAL, "timeouts": {"vehicle_lost_s": 2.5}}
    assert parse_mission(lost).estimator_settings().timeout_s == 2.5
    assert parse_mission({**lost, "estimator": {"lead_s": 0.1}}).estimator_settings() == (
        EstimatorSettings(timeout_s=2.5, lead_s=0.1))
    given = parse_mission({**lost, "estimator": {"timeout_s": 4.0}})
    assert given.estimator_settings().timeout_s == 4.0


def test_a_dumped_mission_parses_back_to_itself() -> None:
    for path in sorted((ROOT / "missions").glob("*.yaml")):
        m = load_mission(path)
        assert parse_mission(m.model_dump()) == m, path.name


@pytest.mark.parametrize(("section", "value", "parts"), [
    ("estimator", {"enabled": "yes"}, ["estimator.enabled", "expected true or false"]),
    ("estimator", {"position_sigma_m": True}, ["estimator.position_sigma_m", "expected a number"]),
    ("estimator", {"lead_s": float("nan")}, ["estimator.lead_s", "expected a finite number"]),
    ("estimator", {"max_consecutive_rejections": 2.5},
     ["estimator.max_consecutive_rejections", "expected an integer"]),
    ("estimator", {"stamp_clock": "gps"}, ["estimator.stamp_clock", "'vehicle' or 'local'"]),
    ("estimator", 3, ["estimator:", "expected a mapping of fields"]),
    ("telemetry_faults", {"latency_s": -0.1},
     ["telemetry_faults.latency_s", "greater than or equal to 0", "-0.1"]),
    ("telemetry_faults", {"position_sigma_m": float("inf")},
     ["telemetry_faults.position_sigma_m", "expected a finite number"]),
    ("telemetry_faults", {"latncy_s": 0.06}, ["telemetry_faults.latncy_s", "unknown field"]),
    ("telemetry_faults", {"seed": -1}, ["telemetry_faults.seed", "greater than or equal to 0"]),
    ("telemetry_faults", {"seed": 1.5}, ["telemetry_faults.seed", "expected an integer"]),
    ("telemetry_faults", {"rate_hz": 5000}, ["telemetry_faults.rate_hz", "less than or equal"]),
    ("gains", {"min_distance": 0}, ["gains.min_distance", "greater than 0"]),
    ("gains", {"kk": 1.0}, ["gains.kk", "unknown field"]),
    ("gains", {"d0": float("nan")}, ["gains.d0", "expected a finite number"]),
    ("safety", {"wall_margin_m": float("inf")}, ["safety.wall_margin_m", "finite number"]),
    ("estimator", {"gate_probability": float("nan")},
     ["estimator.gate_probability", "expected a finite number"]),
    ("telemetry_faults", {"outlier_probability": float("nan")},
     ["telemetry_faults.outlier_probability", "expected a finite number"]),
    ("telemetry_faults", {"rate_hz": float("inf")},
     ["telemetry_faults.rate_hz", "expected a finite number"]),
    ("goals", {"points": [[1, 1, 1]], "tolerance": float("inf")},
     ["goals.tolerance", "expected a finite number"]),
    ("vehicles", [{"id": "a", "start": [1, float("nan"), 0]}],
     ["vehicles.0.start.1", "expected a finite number"]),
])
def test_typed_section_errors_are_one_line(section: str, value: object, parts: list[str]) -> None:
    with pytest.raises(MissionError) as info:
        parse_mission({**MINIMAL, section: value}, "m.yaml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("m.yaml: ")
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_fault_settings_are_validated_on_construction() -> None:
    with pytest.raises(ValueError, match="dropout_probability"):
        TelemetryFaults(dropout_probability=1.5)
    assert TelemetryFaults().clean and not TelemetryFaults(latency_s=0.01).clean


def _refusal(spec: dict) -> str:
    with pytest.raises(MissionError) as info:
        parse_mission(spec, "m.yaml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("path", sorted((ROOT / "missions").glob("*.yaml")))
def test_shipped_missions_load_in_every_goal_order(path: Path) -> None:
    """bench/sweep_arrow.py flies every order of the goals: each keeps the formation inside the
    walls at the heading it arrives with."""
    spec = yaml.safe_load(path.read_text(encoding="utf-8"))
    orders = set()
    for seed in range(12):
        spec["goals"] = {**spec["goals"], "order": "random", "seed": seed}
        m = parse_mission(spec, path.name)
        orders.add(tuple(m.goals.order_indices()))
    assert len(orders) == math.factorial(len(spec["goals"]["points"]))  # 12 seeds: 3! <= 6


def test_limits_are_inclusive_despite_float_rounding() -> None:
    """Values written exactly at a margin load (6.0 - 5.9 is a hair below 0.1 in floats)."""
    parse_mission({"vehicles": [{"id": "a", "start": [0.1, 0.1, 0]}],
                   "formation": {"altitude": 1.9},
                   "goals": {"points": [[5.9, 4.9, 1.9], [0.1, 0.1, 0.1]]}})
    m = parse_mission({"vehicles": [{"id": "a", "start": [0.1, 0.1, 0]},
                                    {"id": "b", "start": [0.3, 0.1, 0]}],
                       "formation": {"spacing": 0.2}, "goals": {"points": [[3, 3, 1]]}})
    assert len(m.vehicle_list()) == 2
    msg = _refusal({"vehicles": [{"id": "a", "start": [0.1, 0.1, 0]},
                                 {"id": "b", "start": [0.299, 0.1, 0]}],
                    "goals": {"points": [[3, 3, 1]]}})
    assert msg.startswith("m.yaml: vehicles.1.start: ") and "0.199 m from vehicles.0's" in msg


def test_starts_compare_horizontally_and_only_known_starts() -> None:
    # One above the other: 1 m apart in z, but they take off along the same vertical line.
    msg = _refusal({"vehicles": [{"id": "a", "start": [1, 1, 0]}, {"id": "b", "start": [1, 1, 1]}],
                    "goals": {"points": [[4, 3, 1]]}})
    assert "vehicles.1.start" in msg and "0 m from vehicles.0's start" in msg
    # A real vehicle without a start is wherever it is: the obstacle over the default grid's
    # first position does not concern it, but does a simulated vehicle started there.
    box = [{"type": "box", "min": [0.3, 0.3, 0.5], "max": [0.7, 0.7, 0.8]}]
    real = {"vehicles": [{"id": "a", "link": "udpin://0.0.0.0:14540", "system_id": 1}],
            "obstacles": box,
            "goals": {"points": [[4, 3, 1]]}}
    parse_mission(real)
    msg = _refusal({**real, "vehicles": [{"id": "a"}]})
    assert "vehicles.0: the vertical take-off from its default start [0.5, 0.5, 0] (no start " \
           "given)" in msg
    assert "passes through obstacles.0" in msg
    grid = _refusal({"vehicles": {"count": 4, "origin": [1, 1]}, "obstacles": [
        {"type": "cylinder", "center": [1.5, 1.5], "radius": 0.1, "z_min": 1.5, "z_max": 2}],
        "formation": {"altitude": 1.45}, "goals": {"points": [[4, 3, 1]]}})
    assert grid.startswith("m.yaml: vehicles: the vertical take-off from uav4's start "
                           "[1.5, 1.5, 0] on the grid to z = 1.45 m passes 0.05 m from obstacles.0")
    assert "move the grid (vehicles.origin" in grid


def test_margins_follow_the_safety_section() -> None:
    spec = {"vehicles": [{"id": "a", "start": [1, 1, 0]}, {"id": "b", "start": [1.5, 1, 0]}],
            "goals": {"points": [[4, 3, 1]]}}
    parse_mission(spec)
    msg = _refusal({**spec, "safety": {"min_separation_m": 0.55}, "formation": {"spacing": 0.6}})
    assert "vehicles.1.start" in msg and "safety.min_separation_m is 0.55 m" in msg
    msg = _refusal({**spec, "safety": {"wall_margin_m": 1.2}, "formation": {"altitude": 1.5},
                    "arena": {"size": [6, 5, 3]}})
    assert "vehicles.0.start" in msg and "from the wall x = 0" in msg


def test_walls_and_ceiling_count_only_with_walls_the_floor_always() -> None:
    near = {"vehicles": [{"id": "a", "start": [0.05, 1, 0]}],
            "goals": {"points": [[5.95, 3, 1.99]]}}
    assert "vehicles.0.start" in _refusal(near)
    open_room = {**near, "arena": {"walls": False}}
    parse_mission(open_room)
    msg = _refusal({**open_room, "goals": {"points": [[3, 3, 0.05]]}})
    assert "goals.points.0" in msg and "above the floor" in msg


def test_the_formation_must_fit_at_the_heading_it_arrives_with() -> None:
    """A column of 5 (2.4 m long) at a goal 0.5 m from the wall y = 5: it fits arriving along x,
    not arriving along y (Eq. (1): the heading points from where the swarm comes from)."""
    along_x = [{"id": f"v{k}", "start": [0.3 + 0.3 * k, 4.5, 0]} for k in range(5)]
    along_y = [{"id": f"v{k}", "start": [3, 0.3 + 0.3 * k, 0]} for k in range(5)]
    spec = {"formation": {"shape": "column"}, "goals": {"points": [[3, 4.5, 1]]}}
    parse_mission({**spec, "vehicles": along_x})
    msg = _refusal({**spec, "vehicles": along_y})
    assert "goals.points.0: the column formation of 5" in msg and "heading 90 deg" in msg
    assert "crosses the wall y = 5 by 0.7 m" in msg
    # From the previous goal in flight order, not from the starts, for a second goal.
    two = {**spec, "vehicles": along_x, "goals": {"points": [[3, 2, 1], [3, 4.5, 1]]}}
    assert "goals.points.1: the column formation" in _refusal(two)
    parse_mission({**two, "goals": {"points": [[1.5, 4.5, 1], [3, 4.5, 1]]}})


_OBSTACLES: list[Obstacle] = [
    Sphere((1.0, 1.0, 1.0), 0.4),
    Box((0.5, 0.8, 0.3), (1.2, 1.5, 0.9)),
    Cylinder((1.0, 1.2), 0.3, 0.4, 1.3),
]


@pytest.mark.parametrize("obstacle", _OBSTACLES, ids=lambda o: type(o).__name__)
def test_takeoff_clearance_is_the_segments_distance(obstacle: Obstacle) -> None:
    """Exact distance from a vertical segment: checked against the obstacle's own distance at
    finely sampled points of the segment (it can only be smaller, by at most the sample step's
    reach)."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(0.0, 2.0, size=(300, 2))
    z = np.sort(rng.uniform(0.0, 2.0, size=(300, 2)), axis=1)
    got = takeoff_clearance(obstacle, xy, z[:, 0], z[:, 1])
    t = np.linspace(0.0, 1.0, 2001)
    for k in range(len(xy)):
        pts = np.column_stack([np.full_like(t, xy[k, 0]), np.full_like(t, xy[k, 1]),
                               z[k, 0] + t * (z[k, 1] - z[k, 0])])
        sampled = max(float(np.min(obstacle.distance_normal(pts)[0])), 0.0)
        assert got[k] <= sampled + 1e-9
        assert sampled - got[k] <= 1e-3
    assert (got == 0).any() and (got > 0.1).any()  # both meeting and clear segments were drawn
