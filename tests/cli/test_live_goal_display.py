"""What the terminal says of live goals: the live table names the sender of a live goal, and the
final summary keeps the mission's goals apart from the live ones."""

from __future__ import annotations

import pytest

from gcs.cli.display import LiveStatus, print_summary
from gcs.mission.status import (
    LiveGoal,
    LiveGoalOutcome,
    MissionStatus,
    MissionSummary,
    Phase,
)


@pytest.fixture(autouse=True)
def _wide(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "240")  # rich wraps table cells to the terminal's width


def test_the_live_table_says_a_live_goal_is_not_the_missions(
    capsys: pytest.CaptureFixture[str],
) -> None:
    st = MissionStatus(
        mission="m",
        phase=Phase.GOALS,
        goal_index=1,
        goals_total=3,
        goal=(2.0, 3.0, 1.0),
        goal_source="alice@ops",
    )
    with LiveStatus(True, "m", 3, min_period_s=0.0) as live:
        live.status(st)
    err = capsys.readouterr().err
    assert "live, from alice@ops (2.0, 3.0, 1.0) (mission goals passed: 1/3)" in err
    assert "2/3" not in err


def _summary(**over: object) -> MissionSummary:
    live = (
        LiveGoal(
            number=1,
            position=(3.0, 1.6, 1.0),
            sender="mallory",
            received_s=0.0,
            accepted=False,
            reason="goal [3, 1.6, 1] is inside obstacles.0",
            outcome=LiveGoalOutcome.REFUSED,
        ),
        LiveGoal(
            number=2,
            position=(2.0, 3.0, 1.0),
            sender="alice@ops",
            received_s=0.0,
            accepted=True,
            outcome=LiveGoalOutcome.REACHED,
            flown_from_s=3.0,
            reached_s=9.0,
            replaced="mission goal 1",
        ),
    )
    fields: dict[str, object] = dict(
        vehicles=4,
        goals_total=2,
        goals_reached=1,
        completed=False,
        duration_s=20.0,
        min_separation_m=0.3,
        min_obstacle_distance_m=0.3,
        min_wall_distance_m=0.5,
        final_formation_error_m=0.1,
        reallocations=1,
        distance_flown_m=30.0,
        outcome="live goals",
        mission_goals_skipped=1,
        live_goals=live,
    )
    fields.update(over)
    return MissionSummary(**fields)  # type: ignore[arg-type]


def test_the_summary_counts_the_missions_goals_and_lists_the_live_ones(
    capsys: pytest.CaptureFixture[str],
) -> None:
    print_summary(_summary())
    err = capsys.readouterr().err
    for text in (
        "1/2 of the mission's, 1 replaced by live goals (not flown)",
        "live goals",
        "1. [3, 1.6, 1] from mallory",
        "refused: goal [3, 1.6, 1] is inside",
        "2. [2, 3, 1] from alice@ops",
        "accepted, reached (replaced mission goal 1)",
    ):
        assert text in err, f"{text!r} not in the summary"
    assert "interrupted" not in err  # said only when it happened


def test_an_interrupted_run_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    print_summary(_summary(interrupted=True, outcome="interrupted", live_goals=()))
    err = capsys.readouterr().err
    assert "yes: Ctrl-C; every vehicle was told to land" in err
    assert "live_goals" in err and "none" in err


def test_the_json_form_carries_every_live_goal_field() -> None:
    d = _summary().as_dict()
    assert d["outcome"] == "live goals" and d["mission_goals_skipped"] == 1
    assert d["interrupted"] is False
    refused, reached = d["live_goals"]  # type: ignore[misc]
    assert refused == {
        "number": 1,
        "position": [3.0, 1.6, 1.0],
        "sender": "mallory",
        "received_s": 0.0,
        "accepted": False,
        "reason": "goal [3, 1.6, 1] is inside obstacles.0",
        "outcome": "refused",
        "reached": False,
        "flown_from_s": None,
        "reached_s": None,
        "replaced": "",
    }
    assert reached["reached"] is True and reached["replaced"] == "mission goal 1"
