"""The terminal display: the live table of ``gcs start`` and the ``gcs simulate`` progress."""

from __future__ import annotations

import pytest

from gcs.cli.display import LiveStatus, SimProgress
from gcs.mission.status import MissionEvent, MissionStatus, Phase


def test_live_status_shows_a_mission_status(capsys: pytest.CaptureFixture[str]) -> None:
    st = MissionStatus(mission="m", phase=Phase.GOALS, goal_index=1, goals_total=3,
                       goal=(1.0, 2.0, 1.5), connected=("a", "b", "c"), active=("a", "b"),
                       lost=("c",), formation_error_m=0.1234, min_separation_m=0.4567,
                       lowest_separation_m=0.3012, message="flying goal 2")
    with LiveStatus(True, "m", 3, min_period_s=0.0) as live:
        live.status(st)
        live.event(MissionEvent.VEHICLE_LOST, "c", "silent for 1.0 s")
    err = capsys.readouterr().err
    for text in ("gcs start: m", "goals", "2/3 (1.0, 2.0, 1.5)", "3/3 connected, 2 in formation",
                 "lost: c", "0.123 m", "0.457 m now, 0.301 m lowest (limit 0.2 m)",
                 "flying goal 2", "vehicle_lost: c: silent for 1.0 s"):
        assert text in err, f"{text!r} not in the display"
    assert "Phase." not in err and "MissionEvent." not in err


def test_live_status_before_any_figure(capsys: pytest.CaptureFixture[str]) -> None:
    with LiveStatus(True, "m", 2, min_period_s=0.0) as live:
        live.status(MissionStatus(phase=Phase.CONNECT, goals_total=2))
    err = capsys.readouterr().err
    assert "connect" in err and "0/2 connected" in err and "in formation" not in err
    assert "formation error -" in err and "separation - (limit 0.2 m)" in err
    assert "None" not in err


def test_events_print_when_the_table_is_off(capsys: pytest.CaptureFixture[str]) -> None:
    live = LiveStatus(True, "m", 1)  # not entered: no live table
    live.event(MissionEvent.GOAL_REACHED, None, "goal 1")
    assert capsys.readouterr().err == "goal_reached: goal 1\n"
    LiveStatus(False, "m", 1).event("goal", None, "quiet")
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("phase", ["goals", Phase.GOALS])
def test_sim_progress_shows_time_phase_and_safety(phase: object,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with SimProgress(enabled=True, goals=2) as progress:
        progress.update({"t": 12.5, "phase": phase, "goal": 1, "goals_total": 2,
                         "min_separation": 0.42, "formation_error": 0.05})
    err = capsys.readouterr().err
    assert "t=  12.5s goals" in err
    assert "min sep 0.42 m" in err and "form err 0.05 m" in err
    assert "goal 1/2" in err
