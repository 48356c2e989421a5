"""CLI clients (goal, land, status, watch), session options, and the embedded single-process bus."""

from __future__ import annotations

import asyncio
import io
import json

import numpy as np
import pytest
import zenoh

from gcs.bus.clients import (
    NoListener,
    StatusUnavailable,
    query_mission_status,
    query_status,
    request_land,
    send_goal,
    watch,
)
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.planner_side import EventPublisher, PlannerBus, StatusService
from gcs.bus.remote import BusFleet
from gcs.bus.schema import BusEvent, EventKind, SwarmStatus, decode
from gcs.bus.session import BusConfigError, SessionOptions, build_config, open_session
from gcs.bus.watch import WatchModel
from gcs.mission.status import MissionEvent, MissionStatus, Phase
from links.base import LandedState
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import listening_session, wait_until

pytestmark = pytest.mark.timeout(120)

KEYS = KeySpace.for_mission("cli")


STATUS = MissionStatus(
    mission="cli",
    phase=Phase.GOALS,
    goal=(1.0, 2.0, 3.0),
    goal_index=1,
    goals_total=3,
    allocation={"v1": 0, "v2": 1},
    formation_error_m=0.12,
    min_separation_m=1.4,
    lowest_separation_m=1.1,
    connected=("v1", "v2"),
    active=("v1", "v2"),
)


def test_goal_land_and_status_clients_reach_the_planner():
    async def main():
        planner_s, ep = listening_session()
        client = SessionOptions(connect=(ep,))
        try:
            goals, lands = [], []

            async def on_goal(g):  # an asyncio callback
                await asyncio.sleep(0)
                goals.append(g)

            async with PlannerBus(
                planner_s, KEYS, ["v1"], on_goal=on_goal, on_land=lands.append
            ) as planner:
                with pytest.raises(StatusUnavailable, match="no status yet"):
                    await query_status(client, KEYS)
                sent = await send_goal(client, KEYS, 4.0, -2.0, 10.0)
                await wait_until(lambda: goals)
                assert goals[0].position == (4.0, -2.0, 10.0) == sent.position
                await request_land(client, KEYS, reason="battery low")
                await wait_until(lambda: lands)
                assert lands[0].reason == "battery low"
                planner.publish_status(STATUS)
                got = await query_status(client, KEYS)  # the wire form, stamped when sent
                assert got.phase == "goals" and got.sent_s > 0
                assert got.to_status() == STATUS
                assert await query_mission_status(client, KEYS) == STATUS
                with pytest.raises(ValueError):
                    await send_goal(client, KEYS, float("nan"), 0.0, 0.0)
        finally:
            planner_s.close()

    run(main())


def test_clients_say_when_no_planner_listens():
    async def main():
        lonely, ep = listening_session()
        try:
            client = SessionOptions(connect=(ep,))
            with pytest.raises(NoListener):
                await send_goal(client, KEYS, 0.0, 0.0, 1.0, wait_s=0.3)
            with pytest.raises(NoListener):
                await request_land(client, KEYS, wait_s=0.3)
            with pytest.raises(StatusUnavailable, match="no planner answered"):
                await query_status(client, KEYS, timeout_s=0.5)
        finally:
            lonely.close()

    run(main())


def test_status_provider_failure_is_an_error_reply():
    async def main():
        s = open_session()  # embedded: this process only
        try:

            def broken():
                raise RuntimeError("estimator not ready")

            svc = StatusService(s, KEYS, provider=broken)
            await svc.start()
            with pytest.raises(StatusUnavailable, match="estimator not ready"):
                await query_status(SessionOptions(), KEYS, session=s)
            await svc.close()
        finally:
            s.close()

    run(main())


def test_status_provider_answers_with_the_mission_status():
    async def main():
        s = open_session()
        try:
            current = [STATUS]
            svc = StatusService(s, KEYS, provider=lambda: current[0], wall=lambda: 123.0)
            await svc.start()
            got = await query_status(SessionOptions(), KEYS, session=s)
            assert got.sent_s == 123.0 and got.to_status() == STATUS
            # One the wire cannot carry is an error reply, not a crash.
            current[0] = MissionStatus(allocation={"not/an/id": 0})
            with pytest.raises(StatusUnavailable, match="cannot be sent"):
                await query_status(SessionOptions(), KEYS, session=s)
            # A status of a phase this reader does not know.
            current[0] = SwarmStatus(phase="warp", sent_s=1.0)
            with pytest.raises(StatusUnavailable, match="unknown phase"):
                await query_mission_status(SessionOptions(), KEYS, session=s)
            await svc.close()
        finally:
            s.close()

    run(main())


def test_mission_events_are_published_as_bus_events():
    async def main():
        s = open_session()
        try:
            events: list[BusEvent] = []
            sub = s.declare_subscriber(
                KEYS.events, lambda x: events.append(decode(x.payload.to_bytes(), BusEvent))
            )
            async with PlannerBus(
                s, KEYS, ["v1"], on_goal=print, on_land=print, wall=lambda: 5.0
            ) as planner:
                planner.publish_event(MissionEvent.GOAL, None, "[1, 2, 3]")  # not an operator's
                planner.publish_event(MissionEvent.VEHICLE_LOST, "v1", "left the formation")
                planner.publish_event(MissionEvent.LAND_TIMEOUT, None, "after 30 s")
                planner.publish_event("interrupted", None, "landing everyone")  # its value too
                planner.publish_event("no_such_event", None, "")  # counted, not raised
                # One publisher, reliable: the last one's arrival means all have arrived.
                await wait_until(lambda: len(events) >= 3)
            sub.undeclare()
            assert [(e.event, e.vehicle_id, e.detail) for e in events] == [
                (EventKind.VEHICLE_LOST, "v1", "vehicle_lost: left the formation"),
                (EventKind.FAILSAFE, None, "land_timeout: after 30 s"),
                (EventKind.FAILSAFE, None, "interrupted: landing everyone"),
            ]
            assert all(e.source == "planner" and e.sent_s == 5.0 for e in events)
            assert planner.events.counters.dropped == {"unknown_event": 1}
        finally:
            s.close()

    run(main())


def test_watch_plain_prints_vehicle_states_status_and_events():
    async def main():
        link_s, ep = listening_session()
        try:
            link = MemoryLink(["v1", "v2"])
            status = StatusService(link_s, KEYS)  # any session may carry the planner's side
            events = EventPublisher(link_s, KEYS, source="supervisor")
            await status.start()
            await events.start()
            async with LinkBridge(link_s, link, KEYS, name="bridge-w"):
                out = io.StringIO()
                model = WatchModel(KEYS)
                task = asyncio.create_task(
                    watch(
                        SessionOptions(connect=(ep,)),
                        KEYS,
                        plain=True,
                        out=out,
                        model=model,
                        refresh_hz=20.0,
                    )
                )

                def shown():
                    for i, vid in enumerate(("v1", "v2")):
                        link.vehicle(vid).report(
                            [float(i), 2.0, 3.0],
                            [0.5, 0.0, 0.0],
                            battery_v=12.3,
                            battery_remaining=0.8,
                            armed=True,
                            mode="OFFBOARD",
                            landed=LandedState.IN_AIR,
                            autopilot="px4",
                        )
                    status.publish(SwarmStatus(phase="warp", sent_s=1.0))  # unknown: dropped
                    status.publish(STATUS)
                    events.publish(EventKind.FAILSAFE, "v2", "geofence")
                    text = out.getvalue()
                    return all(
                        s in text
                        for s in (
                            "vehicle v1 OK pos=(0.00,2.00,3.00)",
                            "vehicle v2 OK",
                            "mode=OFFBOARD",
                            "batt=12.3V/80%",
                            "status mission=cli",
                            "phase=goals",
                            "goal_index=1",
                            "event failsafe vehicle=v2",
                        )
                    )

                await wait_until(shown)
                assert "bridge-w" in model.links
                assert model.status == STATUS
                assert model.counters.dropped_by_key[KEYS.status] >= 1  # the unknown phase
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
            await status.close()
            await events.close()
        finally:
            link_s.close()

    run(main())


def test_watch_table_renders_and_stops_after_duration():
    async def main():
        s = open_session()
        try:
            link = MemoryLink(["cf1"])
            async with LinkBridge(s, link, KEYS):
                model = WatchModel(KEYS)
                out = io.StringIO()
                task = asyncio.create_task(
                    watch(
                        SessionOptions(),
                        KEYS,
                        plain=False,
                        out=out,
                        session=s,
                        model=model,
                        duration_s=30.0,
                    )
                )

                def seen():
                    link.vehicle("cf1").report([1.0, 1.0, 1.0], autopilot="crazyflie")
                    return "cf1" in model.states

                await wait_until(seen)
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
                assert "cf1" in out.getvalue() and "swarm/cli" in out.getvalue()
                # And a bounded watch returns by itself.
                done = await watch(
                    SessionOptions(), KEYS, plain=True, out=io.StringIO(), session=s, duration_s=0.2
                )
                assert isinstance(done, WatchModel)
        finally:
            s.close()

    run(main())


def test_embedded_session_carries_the_whole_bus_in_one_process():
    async def main():
        s = open_session()  # the embedded default: no socket at all
        try:
            link = MemoryLink(["v1"])
            async with LinkBridge(s, link, KEYS), BusFleet(s, KEYS, ["v1"]) as fleet:
                h = fleet.handles["v1"]

                def fresh():
                    link.vehicle("v1").report([0.0, 0.0, 1.0])
                    return h.connected()

                await wait_until(fresh)
                await h.arm()

                def applied():
                    h.set_velocity(np.array([0.0, 1.0, 0.0]))
                    return link.vehicle("v1").last_velocity is not None

                await wait_until(applied)
        finally:
            s.close()

    run(main())


def test_session_options(tmp_path):
    cfg = build_config(SessionOptions())
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == []
    assert json.loads(cfg.get_json("connect/endpoints")) == []

    cfg = build_config(SessionOptions(connect=("tcp/10.0.0.1:7447",), mode="client"))
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(cfg.get_json("mode")) == "client"

    f = tmp_path / "z.json5"
    f.write_text(
        '{ // a comment, JSON5\n mode: "peer", scouting: { multicast: { enabled: true } },\n'
        ' connect: { endpoints: ["tcp/10.0.0.2:7447"] } }'
    )
    cfg = build_config(SessionOptions(config_file=f, connect=("tcp/10.0.0.3:7447",)))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is True  # the file decides
    assert json.loads(cfg.get_json("connect/endpoints")) == [
        "tcp/10.0.0.2:7447",
        "tcp/10.0.0.3:7447",
    ]
    f.write_text("{ mode: 'peer' }")
    assert (
        json.loads(
            build_config(SessionOptions(config_file=f)).get_json("scouting/multicast/enabled")
        )
        is False
    )

    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(BusConfigError, match=r"bad\.json5"):
        build_config(SessionOptions(config_file=bad))
    with pytest.raises(BusConfigError, match="mode"):
        build_config(SessionOptions(mode="satellite"))
    with pytest.raises(BusConfigError):
        open_session(
            SessionOptions(
                connect=("tcp/127.0.0.1:1",),
                mode="client",
                overrides=(("scouting/timeout", "200"),),
            )
        )
    assert isinstance(zenoh.Config(), zenoh.Config)


def test_tools_find_the_planners_on_the_bus():
    """A tool given no mission finds every planner's prefix (``P/mission/query``), over a real
    zenoh connection; none answering is an empty list, not an error."""
    from pathlib import Path

    from gcs.bus.clients import discover_prefixes
    from gcs.bus.mission_info import MissionInfo, MissionInfoService
    from gcs.mission import load_mission

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "short.yaml")
    info = MissionInfo.from_mission(mission)

    async def main():
        planner_s, ep = listening_session()
        client = SessionOptions(connect=(ep,), mode="client")
        services = [MissionInfoService(planner_s, KeySpace(p), info)
                    for p in ("swarm/short", "lab/room2/short")]
        try:
            assert await discover_prefixes(client, timeout_s=1.0) == []
            for s in services:
                await s.start()
            found = await discover_prefixes(client, timeout_s=3.0)
            assert found == ["lab/room2/short", "swarm/short"]
        finally:
            for s in services:
                await s.close()
            planner_s.close()

    run(main())
