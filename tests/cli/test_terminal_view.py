"""The terminal view of ``gcs start``: per-vehicle rows, counts that mean what they say, the
safety margins, a readable table for hundreds of vehicles, plain lines off a terminal, a summary
without Python's ``None``, and the exit statuses (rendered with rich's recording console)."""

from __future__ import annotations

import io
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from gcs.cli.common import ExitCode, mission_exit
from gcs.cli.display import LiveStatus, Margins, print_summary
from gcs.cli.main import main
from gcs.cli.terminal_view import vehicle_counts
from gcs.mission import load_mission
from gcs.mission.status import (
    OUTCOMES,
    MissionStatus,
    MissionSummary,
    Phase,
    VehicleOutcome,
)
from links.base import LandedState, VehicleTelemetry

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"
MARGINS = Margins(min_separation_m=0.2, obstacle_margin_m=0.1, wall_margin_m=0.15)


class _Handle:
    """What the display reads of a vehicle handle: its newest telemetry."""

    def __init__(self, tel: VehicleTelemetry | None) -> None:
        self.tel = tel

    def telemetry(self) -> VehicleTelemetry | None:
        return self.tel


def _tel(vid: str, pos: tuple[float, float, float], *, received_s: float = 99.5,
         armed: bool = True, landed: LandedState = LandedState.IN_AIR, battery: float = 0.87,
         quality: float = 0.98) -> VehicleTelemetry:
    return VehicleTelemetry(vehicle_id=vid, stamp_s=0.0, received_s=received_s,
                            position=np.array(pos), battery_v=15.9, battery_remaining=battery,
                            armed=armed, mode="OFFBOARD", landed=landed, link_quality=quality,
                            autopilot="px4")


def _render(live: LiveStatus, st: MissionStatus | None, width: int = 160) -> str:
    console = Console(record=True, width=width, file=io.StringIO())
    console.print(live.renderable(st))
    return console.export_text()


def _live(handles: dict[str, _Handle], total: int | None = None, **kw: object) -> LiveStatus:
    live = LiveStatus(True, "short", total or len(handles), margins=MARGINS, ids=list(handles),
                      console=Console(file=io.StringIO()), clock=lambda: 12.5, **kw)  # type: ignore[arg-type]
    live._t0 = 0.0  # as if entered 12.5 s ago
    live.attach_handles(handles, lambda: 100.0)
    return live


def _flying() -> MissionStatus:
    return MissionStatus(
        mission="short", phase=Phase.GOALS, goal_index=0, goals_total=2, goal=(4.6, 1.6, 1.0),
        connected=("a", "b"), active=("a", "b"), lost=("c",), formation_error_m=0.1234,
        min_separation_m=0.6, lowest_separation_m=0.41, obstacle_distance_m=0.8,
        lowest_obstacle_distance_m=0.35, wall_distance_m=0.5, lowest_wall_distance_m=0.12,
        allocation={"a": 0, "b": 1}, slots={"a": (1.0, 2.1, 1.0), "b": (1.6, 2.1, 1.0)},
        message="flying")


def test_per_vehicle_rows_and_the_safety_margins() -> None:
    handles = {"a": _Handle(_tel("a", (1.0, 2.0, 1.0))),
               "b": _Handle(_tel("b", (1.6, 2.0, 1.0), battery=0.42, quality=0.75)),
               "c": _Handle(_tel("c", (3.0, 3.0, 1.0), received_s=90.0)),
               "d": _Handle(None)}
    live = _live(handles)
    live.event("vehicle_lost", "c", "left the formation")
    text = _render(live, _flying())
    lines = {line.split()[0]: line for line in text.splitlines() if line.split()
             and line.split()[0] in handles}
    for label in ("elapsed", "12.5 s", "goals", "1/2 (4.6, 1.6, 1.0)", "0.123 m",
                  "0.600 m now, 0.410 m lowest (limit 0.2 m)",
                  "0.800 m now, 0.350 m lowest (margin 0.1 m)",
                  "0.500 m now, 0.120 m lowest (margin 0.15 m)",
                  "2/4 connected, 2 in formation, lost: c", "vehicle_lost: c: left the formation"):
        assert label in text, f"{label!r} not in\n{text}"
    for col in ("position m", "slot m", "mode", "armed", "battery", "lq", "age s", "nearest m"):
        assert col in text
    a = lines["a"].split()
    assert a[:5] == ["a", "OK", "1.00", "2.00", "1.00"]
    assert "#0" in a and "OFFBOARD" in a and "yes" in a and "87%" in a and "98%" in a
    assert "15.9 V 87%" in lines["a"] and "0.5" in a and "0.60" in a  # age 100 - 99.5 s
    assert "42%" in lines["b"] and "75%" in lines["b"]
    assert "LOST" in lines["c"] and "10.0" in lines["c"].split()  # silent for 10 s
    assert "never heard" in lines["d"]
    assert "None" not in text and "nan" not in text


def test_counts_before_take_off_say_nobody_is_in_formation() -> None:
    everyone = tuple(f"uav{k}" for k in range(1, 8))
    st = MissionStatus(phase=Phase.CONNECT, goals_total=2, active=everyone)
    assert vehicle_counts(st, 7) == "0/7 connected"
    text = _render(_live({v: _Handle(None) for v in everyone}), st)
    assert "0/7 connected" in text and "in formation" not in text
    assert "1/2 after take-off" in text
    assert text.count("never heard") == 7
    armed = MissionStatus(phase=Phase.ARM, connected=everyone, active=everyone)
    assert vehicle_counts(armed, 7) == "7/7 connected"
    up = MissionStatus(phase=Phase.TAKEOFF, connected=everyone, active=everyone)
    assert vehicle_counts(up, 7) == "7/7 connected, 7 taking off"
    flying = MissionStatus(phase=Phase.GOALS, connected=everyone[1:], active=everyone[1:],
                           lost=everyone[:1])
    assert vehicle_counts(flying, 7) == "6/7 connected, 6 in formation, lost: uav1"
    done = MissionStatus(phase=Phase.DONE, connected=everyone, active=everyone)
    down = {v: _tel(v, (1.0, 1.0, 0.0), armed=False, landed=LandedState.ON_GROUND)
            for v in everyone[1:]}
    assert vehicle_counts(done, 7, {**down, "uav1": None}) == (
        "7/7 connected, 6/7 landed and disarmed")


def test_hundreds_of_vehicles_show_the_most_interesting_rows_first() -> None:
    n = 300
    grid = [(1.0 * (k % 20), 1.0 * (k // 20), 1.0) for k in range(n)]
    handles = {f"v{k:03d}": _Handle(_tel(f"v{k:03d}", grid[k])) for k in range(n)}
    handles["v150"].tel = _tel("v150", (grid[151][0] - 0.25, grid[151][1], 1.0))  # close pair
    handles["v290"].tel = _tel("v290", grid[290], battery=0.1)
    handles["v007"].tel = None
    ids = list(handles)
    lost = ("v200", "v201")
    connected = tuple(v for v in ids if v not in lost and v != "v007" and v != "v100")
    st = MissionStatus(phase=Phase.GOALS, connected=connected, active=connected, lost=lost)
    text = _render(_live(handles), st, width=200)
    rows = [line.split()[0] for line in text.splitlines()
            if line.split() and re.fullmatch(r"v\d{3}", line.split()[0])]
    assert len(rows) == 20
    assert rows[:2] == ["v200", "v201"]  # lost first
    assert set(rows[2:4]) == {"v007", "v100"}  # never heard, silent
    assert rows[4] == "v290"  # low battery
    assert set(rows[5:7]) == {"v150", "v151"}  # the closest pair
    assert "... and 280 more" in text
    small = _render(_live(handles, max_rows=5), st, width=200)
    assert "... and 295 more" in small


def test_plain_lines_when_stderr_is_not_a_terminal() -> None:
    out = io.StringIO()
    now = [0.0]
    live = LiveStatus(True, "short", 4, margins=MARGINS, console=Console(file=out),
                      clock=lambda: now[0])
    assert live.plain

    def at(t: float, st: MissionStatus) -> None:
        now[0] = t
        live.status(st)

    with live:
        at(1.0, MissionStatus(phase=Phase.CONNECT, goals_total=2, active=("a", "b", "c", "d")))
        at(2.0, MissionStatus(phase=Phase.CONNECT, goals_total=2))  # same phase: quiet
        now[0] = 3.0
        live.event("vehicle_lost", "c", "left the formation")
        at(9.0, _flying())
        at(10.0, _flying())  # the same again: never repeated
        at(11.0, replace(_flying(), min_separation_m=0.55))  # within 5 s: quiet till the end
    lines = out.getvalue().splitlines()
    assert lines[0] == "gcs start: short, 4 vehicles"
    assert lines[1].startswith("[    1.0 s] phase connect; goal 1/2 after take-off; "
                               "vehicles 0/4 connected;")
    assert lines[2] == "[    3.0 s] vehicle_lost: c: left the formation"
    assert lines[3].startswith("[    9.0 s] phase goals; goal 1/2 (4.6, 1.6, 1.0); vehicles "
                               "2/4 connected, 2 in formation, lost: c;")
    assert "wall 0.500 m now, 0.120 m lowest (margin 0.15 m)" in lines[3]
    assert lines[4].startswith("[   11.0 s] phase goals")  # the last state, at the end
    assert "separation 0.550 m now" in lines[4]
    assert len(lines) == 5
    assert "None" not in out.getvalue() and "\x1b[" not in out.getvalue()


def _summary(**kw: object) -> MissionSummary:
    base: dict = dict(vehicles=4, goals_total=2, goals_reached=2, completed=False,
                      duration_s=20.0, min_separation_m=0.3, min_obstacle_distance_m=None,
                      min_wall_distance_m=0.5, final_formation_error_m=0.01, reallocations=1,
                      distance_flown_m=30.0, outcome="not all landed")
    base.update(kw)
    return MissionSummary(**base)


def test_the_summary_says_how_each_vehicle_ended_and_never_none() -> None:
    final = {"a": VehicleOutcome(armed=False, landed="on_ground"),
             "b": VehicleOutcome(armed=False, landed="unknown"),
             "c": VehicleOutcome(armed=True, landed="in_air", lost=True, silent_s=12.3),
             "uav1": VehicleOutcome(armed=None, landed=None)}
    console = Console(record=True, width=200, file=io.StringIO())
    print_summary(_summary(vehicles_final=final, vehicles_lost=("c",)), console=console)
    text = console.export_text()
    assert ("2/4 landed and disarmed; c (lost in the air, armed, last heard 12.3 s before the "
            "end), uav1 (never heard)") in text
    assert "not all landed: " + OUTCOMES["not all landed"][:30] in text
    assert "None" not in text
    assert re.search(r"min_obstacle_distance_m\s+│\s+-", text)
    assert re.search(r"vehicles_lost\s+│\s+c", text)
    assert VehicleOutcome(armed=False, landed="on_ground", lost=True, silent_s=2.0).describe() == (
        "landed and disarmed, then silent, last heard 2.0 s before the end")
    assert VehicleOutcome(armed=True, landed="on_ground").describe() == "on the ground, armed"


@pytest.mark.parametrize(("outcome", "safe", "code"), [
    ("completed", True, ExitCode.OK),
    ("failed", True, ExitCode.ABORTED),
    ("not all landed", True, ExitCode.ABORTED),
    ("refused", True, ExitCode.REFUSED),
    ("landed before the last goal", True, ExitCode.ON_REQUEST),
    ("live goals", True, ExitCode.ON_REQUEST),
    ("interrupted", True, ExitCode.INTERRUPTED),
    ("completed", False, ExitCode.UNSAFE),
    ("landed before the last goal", False, ExitCode.UNSAFE),
    ("interrupted", False, ExitCode.INTERRUPTED),
])
def test_exit_status_by_outcome(outcome: str, safe: bool, code: ExitCode) -> None:
    assert outcome in OUTCOMES
    assert mission_exit(outcome == "completed", safe, outcome) == code


def test_every_outcome_has_an_exit_status_and_batches_keep_theirs() -> None:
    assert {int(mission_exit(False, True, o)) for o in OUTCOMES} == {0, 1, 4, 5, 130}
    assert mission_exit(True, True) == ExitCode.OK
    assert mission_exit(False, True) == ExitCode.ABORTED == 1
    assert mission_exit(True, False) == ExitCode.UNSAFE


def test_start_help_documents_the_exit_statuses(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["start", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "exit status:" in out
    for code, words in ((0, "completed"), (1, "aborted"), (2, "a mistake"), (3, "unsafe"),
                        (4, "refused"), (5, "on request"), (130, "interrupted")):
        assert re.search(rf"^  {code}\s+{words}", out, re.M), (code, out)


def test_margins_come_from_the_mission() -> None:
    m = load_mission(SHORT)
    margins = Margins.of(m)
    assert (margins.min_separation_m, margins.obstacle_margin_m, margins.wall_margin_m) == (
        m.safety.min_separation_m, m.safety.obstacle_margin_m, m.safety.wall_margin_m)
    assert margins.obstacles and margins.walls
    bare = Margins(obstacles=False)
    live = LiveStatus(True, "m", 1, margins=bare, console=Console(file=io.StringIO()))
    text = _render(live, MissionStatus(phase=Phase.GOALS))
    assert re.search(r"obstacle\s+│ none", text)
