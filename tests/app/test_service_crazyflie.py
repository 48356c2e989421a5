"""End to end: Crazyflies (simulated, reached by cflib over UDP) in `gcs start`, alone
and mixed with MAVLink vehicles in one formation; a Crazyflie that stops answering."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from gcs.app.service import ServiceOptions, run_service
from gcs.mission import load_mission, parse_mission
from gcs.mission.status import Phase

ROOT = Path(__file__).resolve().parents[2]


def _short(links: list[str]) -> dict:
    base = load_mission(ROOT / "missions" / "short.yaml").model_dump()
    starts = [[0.8, 0.8, 0.0], [1.4, 0.8, 0.0], [0.8, 1.4, 0.0], [1.4, 1.4, 0.0],
              [2.0, 0.8, 0.0]]
    base["vehicles"] = [{"id": f"v{k + 1}", "link": link, "start": starts[k]}
                        for k, link in enumerate(links)]
    return base


def test_mixed_mavlink_and_crazyflie_fly_one_formation(tmp_path: Path) -> None:
    spec = _short(["sim://px4", "sim://crazyflie", "sim://px4", "sim://crazyflie"])
    # Also exercises the large-swarm path: the allocation solved off the control loop.
    spec["control"]["offloop_allocation_above"] = 1
    mission = parse_mission(spec)
    kinds: dict = {}

    def on_status(st) -> None:
        host = kinds.get("host")
        if host is not None and st.phase == Phase.GOALS and st.allocation:
            kinds["allocated"] = sorted(st.allocation)

    s = asyncio.run(asyncio.wait_for(run_service(mission, ServiceOptions(
        on_status=on_status, on_simhost=lambda h: kinds.setdefault("host", h))), 200)).as_dict()
    host = kinds["host"]
    assert host.px4_ids == ["v1", "v3"] and host.crazyflie_ids == ["v2", "v4"]
    assert kinds["allocated"] == ["v1", "v2", "v3", "v4"]  # one formation of all four
    assert s["completed"], s
    assert s["min_separation_m"] >= 0.2 and s["min_obstacle_distance_m"] >= 0.2


def test_crazyflie_that_stops_answering_leaves_and_the_rest_reform() -> None:
    mission = parse_mission(_short(["sim://crazyflie"] * 4))
    box: dict = {}

    def on_status(st) -> None:
        host = box.get("host")
        if host is not None and st.phase == Phase.GOALS and st.formation_error_m is not None \
                and "silenced" not in box:
            box["silenced"] = "v2"
            host.silence("v2")

    s = asyncio.run(asyncio.wait_for(run_service(mission, ServiceOptions(
        on_status=on_status, on_simhost=lambda h: box.setdefault("host", h))), 200)).as_dict()
    assert box["silenced"] == "v2"
    assert s["vehicles_lost"] == ["v2"]
    # The others reformed and reached every goal; v2, silent in the air, keeps the run from
    # counting as completed (it never said it landed).
    assert s["goals_reached"] == s["goals_total"], s
    assert not s["completed"] and s["outcome"] == "not all landed", s
    assert s["vehicles_final"]["v2"]["lost"] is True
    assert all(s["vehicles_final"][v]["armed"] is False for v in ("v1", "v3", "v4"))
    assert s["min_separation_m"] >= 0.2


@pytest.mark.heavy
def test_seven_crazyflie_arrow_mission() -> None:
    """missions/crazyflie_arrow.yaml with --sim: the paper's experiment on simulated
    Crazyflies, in real time (about a minute)."""
    mission = load_mission(ROOT / "missions" / "crazyflie_arrow.yaml")
    s = asyncio.run(run_service(mission, ServiceOptions(sim=True))).as_dict()
    assert s["completed"]
    assert s["min_separation_m"] >= 0.2 and s["min_obstacle_distance_m"] >= 0.2
