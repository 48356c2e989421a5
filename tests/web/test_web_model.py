"""The web view's model, mission geometry and replay source (fast, no browser, no bus)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs.bus.keys import KeySpace
from gcs.bus.mission_info import MissionInfo
from gcs.bus.schema import PayloadError, VehicleState, decode, encode
from gcs.flight.steplog import LogError, StepLogWriter, mission_header
from gcs.mission import load_mission
from gcs.mission.status import LARGE_SWARM_STATUS_N, LARGE_SWARM_STATUS_PERIOD_S
from gcs.web.bus_source import BusSource
from gcs.web.embed import parse_address
from gcs.web.model import ViewModel, wall_distance
from gcs.web.replay import ReplaySource, load_replay
from gcs.web.source import ActionRefused
from tests.support.aio import run

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_mission_info_from_mission_round_trips_and_matches_the_log_header() -> None:
    mission = load_mission(MISSIONS / "short.yaml")
    info = MissionInfo.from_mission(mission, 1.0)
    assert info.vehicle_ids == ("a", "b", "c", "d")
    assert info.arena_hi == (6.0, 5.0, 2.0)
    assert info.obstacles[0].kind == "cylinder" and info.obstacles[0].z_max == 2.0
    assert info.goals == [(4.6, 1.6, 1.0), (4.6, 3.6, 1.0)]
    assert info.min_separation_m == mission.safety.min_separation_m
    assert decode(encode(info), MissionInfo) == info
    header = json.loads(json.dumps(mission_header(mission)))
    from_log = MissionInfo.from_header(header)
    assert from_log.obstacles == info.obstacles and from_log.goals == info.goals
    assert from_log.arena_lo == info.arena_lo and from_log.vehicle_ids == info.vehicle_ids
    assert (from_log.min_separation_m, from_log.obstacle_margin_m, from_log.wall_margin_m) == (
        info.min_separation_m, info.obstacle_margin_m, info.wall_margin_m)
    header.pop("safety")  # an older log: the safety section's defaults
    assert MissionInfo.from_header(header).wall_margin_m == 0.1


def test_mission_info_decoding_is_strict() -> None:
    with pytest.raises(PayloadError):
        decode(b'{"v":1,"type":"mission_info","arena_lo":[0,0,"x"],"arena_hi":[1,1,1]}',
               MissionInfo)
    with pytest.raises(ValueError, match="no arena"):
        MissionInfo.from_header({"mission": "m"})


def test_paths_are_thinned_and_bounded_and_updates_carry_only_new_points() -> None:
    m = ViewModel(max_path_points=5, path_step_m=0.1)
    m.add_path_point("a", (0.0, 0.0, 1.0))
    m.add_path_point("a", (0.05, 0.0, 1.0))  # closer than path_step_m: skipped
    for k in range(1, 10):
        m.add_path_point("a", (0.2 * k, 0.0, 1.0))
    assert len(m.paths["a"]) == 5 and m.paths["a"].tolist()[-1] == [1.8, 0.0, 1.0]
    first = m.take_update()
    assert len(first["append"]["paths"]["a"]) == 10
    assert m.take_update()["append"]["paths"] == {}
    m.add_path_point("a", (float("nan"), 0.0, 1.0))  # dropped, never sent
    assert m.take_update()["append"]["paths"] == {}
    snap = m.snapshot()
    assert snap["type"] == "snapshot" and len(snap["paths"]["a"]) == 5
    json.dumps(snap, allow_nan=False)


def test_status_changes_become_events_and_metrics_are_bounded() -> None:
    m = ViewModel(max_history=3, max_events=4)
    m.set_status({"phase": "takeoff", "goal": None})
    m.set_status({"phase": "goals", "goal": [1.0, 2.0, 1.0], "goal_index": 0, "goals_total": 2})
    m.set_status({"phase": "goals", "goal": [1.0, 2.0, 1.0], "goal_index": 0, "goals_total": 2})
    kinds = [e["kind"] for e in m.events]
    assert kinds == ["phase", "phase", "goal"]
    assert "goal 1/2 [1.00, 2.00, 1.00] from mission" in m.events[-1]["detail"]
    for k in range(5):
        m.add_metrics(float(k), 0.5, float("inf"), None)
    assert [h[0] for h in m.history] == [2.0, 3.0, 4.0]
    assert m.history[-1] == [4.0, 0.5, None, None]


def test_wall_distance() -> None:
    lo, hi = (0.0, 0.0, 0.0), (6.0, 5.0, 2.0)
    assert wall_distance([(1.0, 2.0, 1.0), (5.5, 2.0, 1.0)], lo, hi) == pytest.approx(0.5)
    assert wall_distance([(3.0, 2.5, 1.9)], lo, hi) == pytest.approx(0.1)
    assert wall_distance([], lo, hi) is None


@pytest.mark.parametrize(("text", "expected"), [
    ("127.0.0.1:8765", ("127.0.0.1", 8765)), (":9000", ("127.0.0.1", 9000)),
    ("[::1]:80", ("::1", 80)), ("0.0.0.0:0", ("0.0.0.0", 0))])
def test_parse_address(text: str, expected: tuple[str, int]) -> None:
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["8765", "host:", "host:http", "h:70000"])
def test_parse_address_refuses(text: str) -> None:
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_address(text)


def write_log(path: Path, steps: int = 40, dt: float = 0.1) -> None:
    """A two-vehicle log flying +x at 1 m/s, with one event at t = 1 s."""
    mission = load_mission(MISSIONS / "short.yaml")
    w = StepLogWriter(path, mission_header(mission))
    for k in range(steps):
        t = k * dt
        pos = np.array([[1.0 + t, 1.0, 1.0], [1.0 + t, 2.0, 1.0]])
        w.step(t, "goals", 0, np.array([4.6, 1.6, 1.0]), ["a", "b"], pos,
               np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.array([0, 1]), 0.1, 1.0, 0.8)
        if k == 10:
            w.event(t, "goal_reached", "goal 1")
    w.close()


def test_replay_plays_pauses_seeks_and_refuses_actions(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    write_log(path)
    clock = Clock()
    model = ViewModel()
    src = load_replay(str(path), model, monotonic=clock)
    assert isinstance(src, ReplaySource) and model.mode == "replay" and model.read_only
    assert model.mission is not None and model.mission["mission"] == "short"
    x0 = model.vehicles["a"]["position"][0]
    clock.t += 1.0
    src.tick()
    assert model.vehicles["a"]["position"][0] == x0  # paused at the start
    src.control({"type": "play"})
    clock.t += 1.0
    src.tick()
    assert model.vehicles["a"]["position"][0] == pytest.approx(x0 + 1.0, abs=0.11)
    assert model.replay is not None and model.replay["playing"]
    assert any(e["kind"] == "goal_reached" for e in model.events)
    assert model.status is not None and model.status["wall_distance_m"] == pytest.approx(1.0)
    src.control({"type": "speed", "value": 100})
    assert src.speed == 8.0
    src.control({"type": "pause"})
    x1 = model.vehicles["a"]["position"][0]
    clock.t += 5.0
    src.tick()
    assert model.vehicles["a"]["position"][0] == x1
    assert src.control({"type": "seek", "t": 0.5}) is True
    assert model.vehicles["a"]["position"][0] == pytest.approx(x0 + 0.5, abs=0.11)
    assert not any(e["kind"] == "goal_reached" for e in model.events)  # before it happened
    assert len(model.paths["a"]) <= 7
    src.control({"type": "seek", "t": 1e9})
    assert model.replay["t"] == model.replay["duration"]
    with pytest.raises(ActionRefused):
        run(src.goal(1.0, 1.0, 1.0))
    with pytest.raises(ActionRefused):
        src.control({"type": "seek", "t": "soon"})


def test_replay_refuses_bad_logs(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such log file"):
        load_replay(str(tmp_path / "missing.jsonl"), ViewModel())
    junk = tmp_path / "junk.jsonl"
    junk.write_text("hello\n")
    with pytest.raises(LogError, match="not a flight log"):
        load_replay(str(junk), ViewModel())
    empty = tmp_path / "empty.jsonl"
    StepLogWriter(empty, mission_header(load_mission(MISSIONS / "short.yaml"))).close()
    with pytest.raises(LogError, match="no control steps"):
        load_replay(str(empty), ViewModel())


def test_geometry_that_comes_late_reaches_pages_already_open() -> None:
    m = ViewModel()
    assert "mission" not in m.take_update()
    m.set_mission({"mission": "late"})
    assert m.take_update()["mission"] == {"mission": "late"}
    assert "mission" not in m.take_update()


def _state(vid: str, seq: int, x: float) -> VehicleState:
    return VehicleState(vehicle_id=vid, seq=seq, stamp_s=seq * 0.1, sent_s=1e9 + seq,
                        position=(x, 1.23456, 1.5), velocity=(0.1, 0.0, 0.0), source="shard-0")


@pytest.mark.parametrize("n", [3, LARGE_SWARM_STATUS_N])
def test_bus_rows_show_each_new_state_and_age_the_rest(n: int) -> None:
    """A vehicle with a new state gets a new row (rounded, its path extended); one without
    keeps its row with a fresh age; a large swarm's rows refresh every LARGE_SWARM_STATUS_PERIOD_S,
    not at every tick (a small one's at every tick)."""
    clock = Clock()
    model = ViewModel()
    src = BusSource(model, KeySpace("web-test"), monotonic=clock)
    ids = [f"uav{k}" for k in range(n)]
    for vid in ids:
        src.watch.on_state(vid, (_state(vid, 1, 1.0), clock.t))
    src.tick()
    row = model.vehicles["uav0"]
    assert row["position"] == [1.0, 1.235, 1.5] and row["ok"] and row["age_s"] == 0.0
    clock.t += 0.1
    src.watch.on_state("uav0", (_state("uav0", 2, 2.0), clock.t))
    src.tick()
    moved = model.vehicles["uav0"]["position"][0]
    assert moved == (1.0 if n >= LARGE_SWARM_STATUS_N else 2.0)
    clock.t += LARGE_SWARM_STATUS_PERIOD_S
    src.tick()
    assert model.vehicles["uav0"]["position"][0] == 2.0
    assert [p[0] for p in model.paths["uav0"].tolist()] == [1.0, 2.0]
    stale = model.vehicles["uav1"]  # no new state: the same row, older
    assert stale["position"] == [1.0, 1.235, 1.5]
    assert stale["age_s"] == round(clock.t - 100.0, 2)
    clock.t += 2.0
    src.tick()
    assert not model.vehicles["uav1"]["ok"]  # unheard past the loss timeout
    update = json.loads(json.dumps(model.take_update()))
    assert len(update["vehicles"]) == n
