"""The web server over real sockets (aiohttp's client), and the bus source on real zenoh
sessions (a planner side with the mission's geometry, status, goals and land requests)."""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from gcs.bus.keys import KeySpace
from gcs.bus.mission_info import MissionInfo, query_mission_info
from gcs.bus.planner_side import PlannerBus
from gcs.bus.schema import Goal, LandRequest, VehicleState, encode
from gcs.mission import load_mission
from gcs.mission.status import MissionStatus, Phase
from gcs.web.bus_source import BusSource
from gcs.web.model import ViewModel
from gcs.web.replay import load_replay
from gcs.web.server import STATIC_DIR, WebAddressInUse, WebServer
from gcs.web.source import ActionRefused, Source
from tests.support.aio import run, until
from tests.support.bus import session_pair
from tests.web.test_web_model import MISSIONS, write_log

KEYS = KeySpace("swarm/webtest")


async def _next(ws: aiohttp.ClientWebSocketResponse, kind: str) -> dict[str, Any]:
    while True:
        msg = json.loads((await ws.receive(timeout=10)).data)
        if msg["type"] == kind:
            return msg


def test_static_page_ships_every_asset_and_loads_nothing_from_elsewhere() -> None:
    for name in ("index.html", "app.js", "style.css"):
        text = (STATIC_DIR / name).read_text(encoding="utf-8")
        assert not re.search(r"(src|href)=[\"']?(https?:)?//", text), name
        assert "cdn" not in text.lower(), name


def test_replay_over_the_websocket_plays_and_refuses_actions(tmp_path: Path) -> None:
    log = tmp_path / "log.jsonl"
    write_log(log, steps=60)

    async def main() -> None:
        source = load_replay(str(log), ViewModel(), speed=4.0)
        async with (WebServer(source, host="127.0.0.1", port=0, rate_hz=20) as server,
                    aiohttp.ClientSession() as http):
            async with http.get(server.url + "/") as r:
                assert r.status == 200 and "app.js" in await r.text()
            async with http.get(server.url + "/static/app.js") as r:
                assert r.status == 200
            async with http.get(server.url + "/api/snapshot") as r:
                assert (await r.json())["mode"] == "replay"
            # A page of another site may not drive this server.
            async with http.get(server.url + "/ws",
                                headers={"Origin": "http://evil.example"}) as r:
                assert r.status == 403
            async with http.ws_connect(server.url + "/ws") as ws:
                snap = await _next(ws, "snapshot")
                assert snap["mission"]["mission"] == "short"
                x0 = snap["vehicles"][0]["position"][0]
                await ws.send_str(json.dumps({"type": "play"}))
                while True:  # updates carry the vehicles as they move
                    upd = await _next(ws, "update")
                    if upd["vehicles"][0]["position"][0] > x0 + 0.5:
                        break
                assert upd["replay"]["playing"] is True
                assert upd["append"]["paths"] or upd["append"]["history"]
                await ws.send_str(json.dumps({"type": "goal", "position": [1, 1, 1]}))
                reply = await _next(ws, "goal_reply")
                assert reply["accepted"] is False and "replay" in reply["reason"]
                await ws.send_str(json.dumps({"type": "seek", "t": 0.0}))
                snap = await _next(ws, "snapshot")
                assert snap["replay"]["t"] == 0.0
                await ws.send_str("not json")
                assert (await _next(ws, "error"))["detail"] == "not JSON"

    run(main(), 30)


def test_a_taken_address_is_named() -> None:
    async def main() -> None:
        first = WebServer(load_replay_stub(), host="127.0.0.1", port=0)
        await first.start()
        try:
            second = WebServer(load_replay_stub(), host="127.0.0.1", port=first.port)
            with pytest.raises(WebAddressInUse, match=f"127.0.0.1:{first.port} is already in use"):
                await second.start()
        finally:
            await first.close()

    run(main(), 20)


def load_replay_stub() -> Source:
    return Source(ViewModel())


def _state(vid: str, x: float, seq: int) -> bytes:
    return encode(VehicleState(vehicle_id=vid, seq=seq, stamp_s=float(seq), sent_s=time.time(),
                               position=(x, 1.0, 1.0), velocity=(0.5, 0.0, 0.0), armed=True,
                               mode="OFFBOARD", battery_v=16.0, battery_remaining=0.9,
                               link_quality=0.8))


def test_bus_source_shows_the_bus_and_sends_goals_and_land_requests_as_the_cli_does() -> None:
    mission = load_mission(MISSIONS / "short.yaml")
    info = MissionInfo.from_mission(mission)
    goals: list[Goal] = []
    lands: list[LandRequest] = []

    def on_goal(goal: Goal) -> None:
        if goal.position[0] < 0:
            raise ValueError("outside the arena")
        goals.append(goal)

    async def main() -> None:
        with session_pair() as (planner_s, web_s, _ep):
            bus = PlannerBus(planner_s, KEYS, ["a", "b"], on_goal=on_goal,
                             on_land=lands.append, mission_info=info)
            async with bus:
                assert (await query_mission_info(None, KEYS, session=web_s)) == info
                model = ViewModel()
                source = BusSource(model, KEYS, session=web_s, sender="web-test",
                                   info_retry_s=0.5)
                await source.start()
                try:
                    await until(lambda: model.mission is not None, 10, "mission info")
                    assert model.mission["vehicle_ids"] == ["a", "b", "c", "d"]
                    pub = planner_s.declare_publisher(KEYS.state("a"))
                    for k in range(3):
                        pub.put(_state("a", 1.0 + 0.2 * k, k))
                        bus.publish_status(MissionStatus(
                            mission="short", phase=Phase.GOALS, goal=(4.6, 1.6, 1.0),
                            goals_total=2, min_separation_m=0.5, wall_distance_m=0.9,
                            slots={"a": (1.5, 1.0, 1.0)}))
                        await asyncio.sleep(0.1)
                        source.tick()
                    await until(lambda: (source.tick() or
                                         model.vehicles.get("a", {}).get("position")
                                         == [1.4, 1.0, 1.0]), 10, "vehicle a")
                    row = model.vehicles["a"]
                    assert row["mode"] == "OFFBOARD" and row["link_quality"] == 0.8 and row["ok"]
                    assert model.vehicles["b"]["position"] is None  # in the mission, unheard
                    assert model.status is not None and model.status["slots"]["a"] == [1.5, 1, 1]
                    assert model.history and model.history[-1][1] == 0.5
                    assert len(model.paths["a"]) >= 2
                    answer = await source.goal(2.0, 3.0, 1.0)
                    assert answer["accepted"] and goals[-1].position == (2.0, 3.0, 1.0)
                    assert goals[-1].source == "web-test"
                    answer = await source.goal(-1.0, 3.0, 1.0)
                    assert not answer["accepted"] and "outside the arena" in answer["reason"]
                    assert (await source.land())["ok"]
                    await until(lambda: bool(lands), 10, "land request")
                    source.read_only = True
                    with pytest.raises(ActionRefused, match="read-only"):
                        await source.goal(2.0, 3.0, 1.0)
                finally:
                    await source.close()
                assert not web_s.is_closed()  # a given session is left open

    run(main(), 60)
