"""Garbage on every key: every component counts it, drops it and keeps working.

Three real sessions on 127.0.0.1: the link side (bridge), the planner side (fleet, status,
goal and land subscribers, events, and a plain-mode watcher) and a hostile client connected to
both that publishes malformed payloads on every key and sends malformed queries. Each batch of
garbage is followed, on the same publisher, by one valid message: once that one has arrived,
everything before it has been handled, so the counts can be checked without timing.
"""

from __future__ import annotations

import asyncio
import io
import json

import numpy as np
import pytest
import zenoh

from gcs.bus.guard import GuardSettings
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.planner_side import PlannerBus
from gcs.bus.schema import (
    BusEvent,
    Command,
    CommandName,
    CommandResult,
    CommandStatus,
    EventKind,
    Goal,
    LandRequest,
    Setpoint,
    SwarmStatus,
    VehicleState,
    decode,
    encode,
)
from gcs.bus.session import SessionOptions, open_session
from gcs.bus.watch import WatchModel, watch
from gcs.mission.status import MissionStatus, Phase
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import listening_session, wait_until

pytestmark = pytest.mark.timeout(120)

KEYS = KeySpace.for_mission("garbage")


def _garbage(valid: bytes) -> list[bytes]:
    obj = json.loads(valid)
    field = next(k for k in obj if k not in ("v", "type"))

    def with_(**changes) -> bytes:
        return json.dumps({**obj, **changes}).encode()

    return [
        b"",
        b"\xff\xfe\x00\x01 garbage bytes",
        b"not json at all",
        b"[1, 2, 3]",
        b"null",
        with_(v=2),
        with_(v="1"),
        with_(type="something_else"),
        # a valid message of another type
        encode(
            LandRequest(sent_s=0.0)
            if obj["type"] == "goal"
            else Goal(position=(0, 0, 0), sent_s=0.0)
        ),
        with_(**{field: {"nested": [1, 2]}}),
        valid.replace(b"1.5", b"NaN"),
        valid.replace(b"1.5", b"1e400"),
        valid.replace(b"1.5", b"1" * 5000),
        b"[" * 20_000 + b"]" * 20_000,
        b'{"v": 1, "pad": "' + b"x" * 100_000 + b'"}',
    ]


VALID = {
    "state": VehicleState(vehicle_id="v1", seq=1, stamp_s=1.5, sent_s=1.5, position=(42, 0, 1)),
    "setpoint": Setpoint(vehicle_id="v1", seq=1, velocity=(1.5, 4.0, 4.0), sent_s=1.5),
    "status": SwarmStatus(phase="goals", sent_s=1.5, goal=(1.5, 0, 2)),
    "goal": Goal(position=(1.5, 2.0, 3.0), sent_s=1.5, source="hostile"),
    "land": LandRequest(reason="x", sent_s=1.5),
    "events": BusEvent(event=EventKind.FAILSAFE, detail="marker", sent_s=1.5),
}
KEY_OF = {
    "state": KEYS.state("v1"),
    "setpoint": KEYS.setpoint("v1"),
    "status": KEYS.status,
    "goal": KEYS.goal,
    "land": KEYS.land,
    "events": KEYS.events,
}


def test_malformed_payloads_on_every_key_are_counted_and_dropped():
    async def main():
        link_s, link_ep = listening_session()
        sessions = [link_s]
        try:
            planner_s, planner_ep = listening_session(connect=(link_ep,))
            sessions.append(planner_s)
            hostile = open_session(SessionOptions(connect=(link_ep, planner_ep)))
            sessions.append(hostile)
            link = MemoryLink(["v1"])
            goals, lands = [], []
            # The marker set point is valid and names the bridge's newest sample; the garbage
            # burst may take longer than the default freshness bound to go through.
            bridge = LinkBridge(link_s, link, KEYS, guard=GuardSettings(max_age_s=60.0))
            planner = PlannerBus(
                planner_s,
                KEYS,
                ["v1"],
                on_goal=goals.append,
                on_land=lands.append,
                loss_timeout_s=60.0,
            )
            out = io.StringIO()
            model = WatchModel(KEYS, loss_timeout_s=60.0)
            await bridge.start()
            await planner.start()
            watcher = asyncio.create_task(
                watch(
                    SessionOptions(),
                    KEYS,
                    plain=True,
                    out=out,
                    session=planner_s,
                    model=model,
                    refresh_hz=20.0,
                )
            )
            n = len(_garbage(encode(VALID["state"])))

            def watcher_sees_link():  # the watcher's subscriptions are in place
                link.vehicle("v1").report([0.0, 0.0, 0.0])
                return "v1" in model.states and model.alive.get("v1")

            await wait_until(watcher_sees_link)
            # Let the last held-back snapshot go out, so that it cannot overtake the markers.
            await wait_until(lambda: bridge.pending_states == 0)
            last = link.vehicle("v1").telemetry().stamp_s
            await wait_until(lambda: model.states["v1"].stamp_s == last)
            # ... and the planner has it too: the state marker continues the bridge's stream.
            await wait_until(lambda: (st := planner.fleet.handles["v1"].state) is not None
                             and st.stamp_s == last)

            real_seq = planner.fleet.handles["v1"].state.seq  # the bridge's last sample
            # The state marker jumps 10 numbers ahead: gcs.bus.trust believes such a jump only
            # once a bridge at 50 Hz could have published that many (0.2 s after the last).
            await asyncio.sleep(0.5)

            # Publish garbage then a marker on each key, once someone listens there.
            for name, key in KEY_OF.items():
                pub = hostile.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK
                )
                await wait_until(lambda pub=pub: pub.matching_status.matching)
                marker = VALID[name]
                if name == "setpoint":  # names a sample the bridge really published
                    marker = marker.model_copy(update={"state_seq": real_seq})
                if name == "state":  # the bridge's stream continued (gcs.bus.trust): believed
                    # A few numbers ahead: the bridge may still republish its last snapshot
                    # (a link event) meanwhile, which must not make the marker a replay.
                    seq = real_seq + 10
                    marker = marker.model_copy(update={"source": bridge.name, "seq": seq})
                valid = encode(marker)
                for g in _garbage(valid):
                    pub.put(g)
                pub.put(valid)

            await wait_until(
                lambda: (
                    (t := planner.fleet.handles["v1"].telemetry()) is not None
                    and t.position[0] == 42.0
                )
            )
            await wait_until(lambda: link.vehicle("v1").last_velocity is not None)
            await wait_until(lambda: goals and lands)
            await wait_until(
                lambda: (
                    model.status is not None
                    and model.events
                    and any(e.detail == "marker" for e in model.events)
                )
            )
            await wait_until(
                lambda: (
                    42.0 in (model.states.get("v1").position or ())
                    if "v1" in model.states
                    else False
                )
            )

            assert planner.fleet.counters.dropped_by_key[KEYS.state("v1")] == n
            assert bridge.counters.dropped_by_key[KEYS.setpoint("v1")] == n
            assert planner.goals.counters.dropped_by_key[KEYS.goal] == n
            assert planner.land.counters.dropped_by_key[KEYS.land] == n
            for key in (KEYS.state("v1"), KEYS.status, KEYS.events):
                assert model.counters.dropped_by_key[key] == n, key
            np.testing.assert_allclose(link.vehicle("v1").last_velocity, [1.5, 4.0, 4.0])
            assert goals[-1].position == (1.5, 2.0, 3.0)

            # Malformed command queries get a typed "rejected" answer, one each.
            for g in _garbage(encode(Command(command=CommandName.TAKEOFF, altitude_m=1.5))):
                replies = await asyncio.to_thread(
                    lambda g=g: list(hostile.get(KEYS.cmd("v1"), payload=g, timeout=10.0))
                )
                oks = [r.ok for r in replies if r.ok is not None]
                assert len(oks) == 1
                res = decode(oks[0].payload.to_bytes(), CommandResult)
                assert res.status is CommandStatus.REJECTED
            # A garbage status query is still answered with the status.
            planner.publish_status(MissionStatus(phase=Phase.LAND, message="after garbage"))
            replies = await asyncio.to_thread(
                lambda: list(hostile.get(KEYS.status_query, payload=b"\xff", timeout=10.0))
            )
            got = decode(replies[0].ok.payload.to_bytes(), SwarmStatus).to_status()
            assert got == MissionStatus(phase=Phase.LAND, message="after garbage")

            # Everything still works end to end.
            h = planner.fleet.handles["v1"]

            def reported():
                link.vehicle("v1").report([7.0, 7.0, 7.0])
                return h.telemetry().position[0] == 7.0

            await wait_until(reported)
            await h.arm()
            assert link.vehicle("v1").commands[-1] == ("arm", None)
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)
            assert "vehicle v1" in out.getvalue()
            await planner.close()
            await bridge.close()
        finally:
            for s in reversed(sessions):
                if not s.is_closed():
                    s.close()

    run(main(), timeout_s=100.0)
