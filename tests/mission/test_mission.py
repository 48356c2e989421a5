"""Mission files: the shipped missions load; each broken file gets its clear one-line error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.estimation import EstimatorSettings
from gcs.formation.controller import Gains
from gcs.mission import MissionError, TelemetryFaults, TelemetryLink, load_mission, parse_mission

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
