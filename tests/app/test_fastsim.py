"""Fast-time simulation: the paper's experiment, the Fig. 1 claim, N(t), the CLI and report."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from gcs.app.fastsim import SimOptions, simulate
from gcs.cli.main import main
from gcs.flight.steplog import read_log
from gcs.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
ARROW = ROOT / "missions" / "arrow.yaml"

SUMMARY_KEYS = {
    "vehicles",
    "goals_total",
    "goals_reached",
    "completed",
    "duration_s",
    "min_separation_m",
    "min_obstacle_distance_m",
    "final_formation_error_m",
    "reallocations",
    "distance_flown_m",
}


def test_arrow_mission_is_safe_and_completes(tmp_path: Path) -> None:
    summary_path, log_path = tmp_path / "s.json", tmp_path / "log.jsonl"
    rc = main(
        [
            "simulate",
            "--mission",
            str(ARROW),
            "--summary",
            str(summary_path),
            "--log",
            str(log_path),
            "-q",
        ]
    )
    assert rc == 0
    s = json.loads(summary_path.read_text())
    assert set(s) >= SUMMARY_KEYS
    assert s["completed"] and s["goals_reached"] == s["goals_total"] == 3
    assert s["vehicles"] == 7
    assert s["min_separation_m"] >= 0.20
    assert s["min_obstacle_distance_m"] >= 0.20
    assert s["final_formation_error_m"] < 0.2
    assert s["reallocations"] >= 2  # each target change reshuffles the arrow (Fig. 8)
    log = read_log(log_path)
    assert log.header["vehicle_ids"] == [f"uav{i}" for i in range(1, 8)]
    step = next(st for st in log.steps if st["phase"] == "goals")
    assert {
        "t",
        "positions",
        "velocities",
        "assign",
        "formation_error",
        "min_separation",
        "min_obstacle_distance",
    } <= set(step)
    assert len(step["positions"]) == 7 and sorted(step["assign"]) == list(range(7))
    # Every logged step respects the figures the summary reports.
    assert min(st["min_separation"] for st in log.steps) >= s["min_separation_m"] - 1e-4

    out = tmp_path / "report"
    assert main(["report", str(log_path), "--out", str(out)]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == [
        "fig10_min_separation.png",
        "fig11_min_obstacle_distance.png",
        "fig7_trajectories.png",
        "fig9_formation_error.png",
    ]
    assert all((out / p).stat().st_size > 10_000 for p in pngs)


def _reversal_mission(**over: object) -> dict:
    """Seven vehicles fly east in an arrow, then the goal jumps 180 degrees behind them."""
    m = {
        "name": "reversal",
        "vehicles": {"count": 7, "origin": [2.0, 3.0], "spacing": 0.6},
        "arena": {"size": [14.0, 8.0, 3.0], "wall_influence": 0.4},
        "formation": {"shape": "arrow", "spacing": 0.6, "altitude": 1.0},
        "goals": {"points": [[9.0, 4.0, 1.0], [3.0, 4.0, 1.0]], "tolerance": 0.3, "timeout_s": 120},
    }
    m.update(over)
    return m


def test_fig1_reallocation_beats_frozen_allocation() -> None:
    mission = parse_mission(_reversal_mission())
    live = simulate(mission).summary.as_dict()
    frozen = simulate(mission, SimOptions(freeze_allocation=True)).summary.as_dict()
    assert live["completed"] and frozen["completed"]
    assert live["distance_flown_m"] < frozen["distance_flown_m"]
    assert live["min_separation_m"] > frozen["min_separation_m"]
    assert live["reallocations"] >= 1 and frozen["reallocations"] == 0


def test_vehicle_removed_mid_flight_others_reform() -> None:
    mission = load_mission(ARROW)
    res = simulate(mission, SimOptions(removals={12.0: "uav3"}))
    s = res.summary.as_dict()
    assert s["completed"], s
    assert s["vehicles_lost"] == ["uav3"]
    assert len(res.ids) == 6 and "uav3" not in res.ids
    assert s["min_separation_m"] >= 0.2
    assert s["min_obstacle_distance_m"] >= 0.2


def test_live_goal_change_is_flown() -> None:
    # The live goal replaces the goal flown at 15 s; the mission's other goal follows. Every
    # goal flown is reached, but one of the mission's was not flown: not "completed".
    mission = parse_mission(_reversal_mission())
    res = simulate(mission, SimOptions(goal_changes={15.0: (6.0, 6.5, 1.0)}))
    s = res.summary.as_dict()
    assert s["outcome"] == "live goals" and not s["completed"]
    assert s["goals_total"] == 2 and s["goals_reached"] == 1 and s["mission_goals_skipped"] == 1
    assert [(g["position"], g["reached"]) for g in s["live_goals"]] == [([6.0, 6.5, 1.0], True)]


def test_mission_that_cannot_finish_exits_nonzero(tmp_path: Path) -> None:
    bad = _reversal_mission()
    bad["goals"]["timeout_s"] = 2.0
    path = tmp_path / "short.yaml"
    import yaml

    path.write_text(yaml.safe_dump(bad))
    summary = tmp_path / "s.json"
    assert main(["simulate", "--mission", str(path), "--summary", str(summary), "-q"]) == 1
    s = json.loads(summary.read_text())
    assert not s["completed"] and "not reached" in s["failure"]


@pytest.mark.parametrize("shape", ["wedge", "line", "grid", "circle"])
def test_other_shapes_fly(shape: str) -> None:
    m = _reversal_mission(formation={"shape": shape, "spacing": 0.6, "altitude": 1.0})
    s = simulate(parse_mission(m)).summary.as_dict()
    assert s["completed"] and s["min_separation_m"] >= 0.2


def test_ilp_allocation_flies_the_same_mission() -> None:
    base = load_mission(ARROW)
    m = parse_mission(
        {**base.model_dump(), "control": {**base.control.model_dump(), "allocation": "ilp"}}
    )
    s = simulate(m).summary.as_dict()
    lap = simulate(base).summary.as_dict()
    assert s["completed"]
    assert s["min_separation_m"] == pytest.approx(lap["min_separation_m"], abs=0.02)


def test_report_on_a_bad_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.jsonl"
    bad.write_text("not json\n")
    assert main(["report", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not a flight log" in capsys.readouterr().err


def test_arrow_with_telemetry_faults_and_the_filter_stays_safe() -> None:
    """1 cm noise, 10 % dropouts, 0.5 m outliers, 60 ms latency; the filter on."""
    on = simulate(load_mission(ROOT / "missions" / "arrow_faults.yaml")).summary.as_dict()
    assert on["completed"]
    assert on["min_separation_m"] >= 0.2 and on["min_obstacle_distance_m"] >= 0.2
    off = simulate(load_mission(ROOT / "missions" / "arrow_faults_nofilter.yaml")).summary.as_dict()
    # Without the filter the planner steers on late, raw samples with outliers: it flies, but
    # closer to the sphere (docs/estimator.md has both runs' figures).
    assert off["min_obstacle_distance_m"] < on["min_obstacle_distance_m"]


# Figures of missions/arrow.yaml without the safety filter: those of the paper's controller
# before the layout change (the fast-time simulator had its own take-off, goal and landing loop
# then; it now flies through the live supervisor). With the filter (the default) the figures
# change a little: the filter hardly acts on this mission, but the climb after take-off and the
# descent before landing are flown under it. A deliberate change of behaviour updates these
# numbers and says why in its commit.
ARROW_FIGURES = {
    "duration_s": 47.05, "min_separation_m": 0.2667, "min_obstacle_distance_m": 0.2397,
    "min_wall_distance_m": 0.2125, "final_formation_error_m": 0.0078, "reallocations": 8,
    "distance_flown_m": 106.14, "goals_reached": 3, "completed": True, "safe": True,
}
ARROW_FIGURES_FILTERED = {
    **ARROW_FIGURES, "duration_s": 47.25, "min_separation_m": 0.2679,
    "min_obstacle_distance_m": 0.2398, "final_formation_error_m": 0.0142,
    "distance_flown_m": 106.12,
}


def test_arrow_figures_are_those_of_the_paper_experiment_run() -> None:
    m = load_mission(ARROW)
    s = simulate(m.model_copy(update={"safety": replace(m.safety, filter=False)})).summary
    assert {k: s.as_dict()[k] for k in ARROW_FIGURES} == pytest.approx(ARROW_FIGURES, abs=2e-3)
    s = simulate(m).summary
    assert {k: s.as_dict()[k] for k in ARROW_FIGURES} == pytest.approx(ARROW_FIGURES_FILTERED,
                                                                       abs=2e-3)
