"""The planner believes one bridge's numbered stream per vehicle (gcs.bus.trust, BusFleet).

The rules, on :class:`StateStreams` alone; then the attack of issue 11 on a fleet over real
zenoh sessions: 2 s of false ``vehicle_state`` for one vehicle from an outside client, while its
bridge keeps publishing. Before, one ``connected: false`` from anyone dropped the vehicle; now
the vehicle stays connected throughout, the false states are counted and reported, and a real
loss is still seen.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterable

import pytest
import zenoh

from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.remote import BusFleet
from gcs.bus.schema import BusEvent, EventKind, VehicleState, decode, encode
from gcs.bus.trust import StateStreams, StateVerdict, TrustSettings
from links.base import LinkEvent
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import connecting_session, listening_session, wait_until

pytestmark = pytest.mark.timeout(120)

A = StateVerdict.ACCEPT
KEYS = KeySpace.for_mission("trust")


def streams(**kw: float) -> StateStreams:
    return StateStreams(stale_after_s=1.0, settings=TrustSettings(**kw))


# --- the rules ---------------------------------------------------------------------------


def test_the_first_stream_binds_and_others_are_dropped():
    s = streams()
    assert s.judge("v1", "link-1", 10, True, 0.00) is A
    assert s.judge("v1", "intruder", 11, False, 0.01) is StateVerdict.FOREIGN_SOURCE
    assert s.judge("v1", "", 0, False, 0.02) is StateVerdict.FOREIGN_SOURCE
    assert s.judge("v1", "link-1", 11, True, 0.03) is A
    assert s.bound_source("v1") == "link-1"
    assert s.dropped("v1") == {"foreign_source": 2}
    assert s.judge("v2", "intruder", 0, True, 0.03) is A  # each vehicle has its own stream


def test_the_stream_must_move_forward_at_a_possible_pace():
    s = streams(max_state_rate_hz=1000.0)
    assert s.judge("v1", "b", 100, True, 0.0) is A
    assert s.judge("v1", "b", 100, True, 0.01) is StateVerdict.SEQ_REPLAY  # duplicate
    assert s.judge("v1", "b", 42, True, 0.02) is StateVerdict.SEQ_REPLAY  # replay
    assert s.judge("v1", "b", 10**9, False, 0.03) is StateVerdict.SEQ_JUMP  # forged far ahead
    # Samples lost on the way (best-effort telemetry) are fine: 0.5 s allows 501 numbers.
    assert s.judge("v1", "b", 600, True, 0.5) is A
    assert s.judge("v1", "b", 1102, True, 1.0) is StateVerdict.SEQ_JUMP
    assert s.judge("v1", "b", 601, True, 1.0) is A
    assert s.dropped("v1") == {"seq_replay": 2, "seq_jump": 2}


def test_a_silent_or_withdrawn_stream_is_replaced():
    s = streams()
    assert s.judge("v1", "old", 500, True, 0.0) is A
    assert s.judge("v1", "new", 0, True, 0.5) is StateVerdict.FOREIGN_SOURCE
    assert s.judge("v1", "new", 1, True, 1.6) is A  # the old one fell silent: a new binding
    assert s.bound_source("v1") == "new"
    s.unbind("v1")  # its tokens went away (the bridge closed or died)
    assert s.judge("v1", "restarted", 0, True, 1.7) is A
    assert s.judge("v1", "restarted", 1, True, 1.8) is A


def test_a_disconnect_claim_counts_once_it_stood_uncontradicted():
    s = streams(disconnect_confirm_s=0.25)
    s.judge("v1", "b", 0, True, 0.0)
    s.judge("v1", "b", 1, False, 1.0)  # the link's own "lost"
    assert not s.claims_down("v1", 1.1)
    assert s.claims_down("v1", 1.25)
    s.judge("v1", "b", 2, True, 1.3)  # back
    assert not s.claims_down("v1", 2.0)
    s.judge("v1", "b", 3, False, 2.0)  # a claim the stream contradicts at once
    s.judge("v1", "b", 4, True, 2.02)
    assert not s.claims_down("v1", 3.0)
    # The first state of a binding has nothing to contradict: a vehicle heard again after a
    # silence, before its link calls it back, is not connected yet.
    s.judge("v1", "b", 5, False, 4.5)
    assert s.claims_down("v1", 4.5)
    s.unbind("v1")
    s.judge("v1", "b", 0, False, 5.0)
    assert s.claims_down("v1", 5.0)


def test_while_contested_no_disconnect_claim_is_believed():
    s = streams(disconnect_confirm_s=0.25, contest_window_s=5.0)
    s.judge("v1", "b", 0, True, 0.0)
    s.judge("v1", "b", 1, False, 0.1)  # a forger won the race for seq 1 ...
    assert s.judge("v1", "b", 1, True, 0.12) is StateVerdict.SEQ_REPLAY  # ... the bridge's lost
    assert s.contested("v1", 0.2)
    assert not s.claims_down("v1", 1.0)  # the vehicle is lost by silence only, for 5 s
    assert s.claims_down("v1", 5.2)


def test_conflicts_are_reported_at_a_bounded_rate():
    s = streams(report_every_s=1.0)
    s.judge("v1", "b", 0, True, 0.0)
    assert s.report_due("v1", 0.0) is None  # nothing dropped
    for k in range(10):
        s.judge("v1", "x", k, False, 0.1 + k * 0.01)
    c = s.report_due("v1", 0.2)
    assert c is not None and c.dropped == 10 and c.reason is StateVerdict.FOREIGN_SOURCE
    assert (c.source, c.bound, c.vehicle_id) == ("x", "b", "v1")
    s.judge("v1", "x", 99, False, 0.5)
    assert s.report_due("v1", 0.6) is None  # too soon
    c = s.report_due("v1", 1.3)
    assert c is not None and c.dropped == 1


def test_a_late_copy_of_the_batches_stream_is_ignored_not_a_conflict():
    """A bridge's JSON copy of a sample whose batch the planner superseded unjudged arrives
    behind the stream: ignored (late_copy), the stream not contested. An old number with a
    newer stamp, from anyone, or on the batch path, is still a replay."""
    s = streams()
    assert s.judge("v1", "b", 10, True, 0.0, 1.0) is A
    assert s.judge("v1", "b", 12, True, 0.2, 1.2) is A
    assert s.judge("v1", "b", 11, True, 0.3, 1.1, copy=True) is StateVerdict.LATE_COPY
    assert s.judge("v1", "b", 12, True, 0.3, 1.2, copy=True) is StateVerdict.DUPLICATE
    assert not s.contested("v1", 0.3) and s.dropped("v1") == {}
    assert s.report_due("v1", 0.3) is None
    assert s.judge("v1", "b", 11, True, 0.4, 1.3, copy=True) is StateVerdict.SEQ_REPLAY
    assert s.judge("v1", "b", 11, True, 0.4, 1.1) is StateVerdict.SEQ_REPLAY
    assert s.judge("v1", "x", 11, True, 0.4, 1.1, copy=True) is StateVerdict.FOREIGN_SOURCE
    assert s.judge("v1", "b", 12, True, 0.4, 1.15, copy=True) is StateVerdict.SEQ_REPLAY
    assert s.contested("v1", 0.5)
    assert s.dropped("v1") == {"seq_replay": 3, "foreign_source": 1}


def test_late_json_copies_are_counted_not_reported():
    """On a fleet: a copy behind the stream on the vehicle's own key, from the bridge whose
    batches carry it, counts as late_copy (no conflict event, no warning line)."""

    async def main() -> None:
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        try:
            link = MemoryLink(["v1"])
            events: list[BusEvent] = []
            watch = planner_s.declare_subscriber(
                KEYS.events, lambda s: events.append(decode(s.payload.to_bytes(), BusEvent)))
            async with (
                LinkBridge(link_s, link, KEYS, name="link-1") as bridge,
                BusFleet(planner_s, KEYS, ["v1"], loss_timeout_s=5.0) as fleet,
            ):
                h = fleet.handles["v1"]

                def batched() -> bool:
                    link.vehicle("v1").report([1.0, 1.0, 1.0])
                    return h.link == "link-1" and h.state.seq >= 5

                await wait_until(batched)
                old = h.state
                late = VehicleState(**{**old.model_dump(), "seq": old.seq - 3,
                                       "stamp_s": old.stamp_s - 0.5})
                pub = link_s.declare_publisher(KEYS.state("v1"))
                for _ in range(3):
                    pub.put(encode(late))
                await wait_until(lambda: fleet.counters.dropped.get("late_copy", 0) >= 3)
                link.vehicle("v1").report([1.0, 1.0, 1.0])
                await asyncio.sleep(0.2)
                assert fleet.streams.dropped("v1") == {}
                assert not fleet.streams.contested("v1", fleet.monotonic())
                assert not any(e.event is EventKind.STATE_CONFLICT for e in events)
                assert h.state.source == bridge.name and h.state.seq > old.seq - 3
                pub.undeclare()
            watch.undeclare()
        finally:
            link_s.close()
            planner_s.close()

    run(main())


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_settings_are_checked(bad: float):
    with pytest.raises(ValueError, match="disconnect_confirm_s"):
        TrustSettings(disconnect_confirm_s=bad)


# --- the attack, on a fleet over zenoh ---------------------------------------------------


def _report(link: MemoryLink, ids: Iterable[str]) -> None:
    """One sample of each vehicle in ``ids``: vehicle vK at x = 1 + K m."""
    for vid in ids:
        link.vehicle(vid).report([1.0 + int(vid[1:]), 1.0, 1.0])


def _forged(vid: str, seq: int, source: str, x: float) -> bytes:
    return encode(
        VehicleState(
            vehicle_id=vid,
            seq=seq,
            stamp_s=time.monotonic(),
            sent_s=time.time(),
            position=(x, 0.0, 1.0),
            connected=False,
            source=source,
        )
    )


async def _attack(
    name: str,
    attacker: zenoh.Session,
    fleet: BusFleet,
    link: MemoryLink,
    bridge: LinkBridge,
    duration_s: float,
) -> dict[str, int]:
    """``duration_s`` of false states for v2 while every vehicle reports at 50 Hz; returns how
    often each vehicle was seen disconnected, sampled every 5 ms."""
    seen_down = {vid: 0 for vid in fleet.handles}
    pub = attacker.declare_publisher(KEYS.state("v2"))
    copied: list[VehicleState] = []
    sub = None
    if name == "copycat":  # reads the bridge's stream and answers each state with a forgery
        sub = attacker.declare_subscriber(
            KEYS.state("v2"), lambda s: copied.append(decode(s.payload.to_bytes(), VehicleState))
        )
    loop = asyncio.get_running_loop()
    end = loop.time() + duration_s
    k = 0

    async def report() -> None:
        while loop.time() < end:
            _report(link, fleet.handles)
            await asyncio.sleep(0.02)

    reporter = asyncio.create_task(report())
    try:
        while loop.time() < end:
            k += 1
            if name == "naive":  # its own numbering, no source: what the issue measured
                pub.put(_forged("v2", k, "", 50.0))
            elif name == "forged-name":  # the bridge's name, numbers far ahead or behind
                pub.put(_forged("v2", 10**6 + k, bridge.name, 50.0))
                pub.put(_forged("v2", k % 3, bridge.name, 50.0))
            elif copied:
                last = copied[-1]
                pub.put(_forged("v2", last.seq + 1, last.source, last.position[0] + 0.5))
            await asyncio.sleep(0.002)
            for vid, h in fleet.handles.items():
                seen_down[vid] += not h.connected()
    finally:
        await reporter
        if sub is not None:
            sub.undeclare()
        pub.undeclare()
    return seen_down


@pytest.mark.parametrize("attack", ["naive", "forged-name", "copycat"])
def test_two_seconds_of_false_state_do_not_drop_the_vehicle(attack: str):
    async def main() -> None:
        # As measured in the issue: the attacker is a client of the planner's endpoint, like
        # the link process.
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        attacker = connecting_session(ep, mode="client")
        try:
            link = MemoryLink(["v1", "v2", "v3"])
            events: list[BusEvent] = []
            watch = planner_s.declare_subscriber(
                KEYS.events, lambda s: events.append(decode(s.payload.to_bytes(), BusEvent))
            )
            async with (
                LinkBridge(link_s, link, KEYS, name="link-1") as bridge,
                BusFleet(planner_s, KEYS, ["v1", "v2", "v3"], loss_timeout_s=1.0) as fleet,
            ):

                def all_connected() -> bool:
                    _report(link, fleet.handles)
                    return all(h.connected() for h in fleet.handles.values())

                await wait_until(all_connected)
                seen_down = await _attack(attack, attacker, fleet, link, bridge, 2.0)
                assert seen_down == {"v1": 0, "v2": 0, "v3": 0}
                dropped = fleet.streams.dropped("v2")
                assert sum(dropped.values()) > 10, dropped
                if attack != "copycat":
                    # Nothing of the forger's was believed: its position is 50 m away.
                    assert fleet.handles["v2"].telemetry().position[0] == 3.0
                    assert fleet.streams.bound_source("v2") == "link-1"
                await wait_until(lambda: any(e.event is EventKind.STATE_CONFLICT for e in events))
                ev = next(e for e in events if e.event is EventKind.STATE_CONFLICT)
                assert ev.vehicle_id == "v2" and ev.source == "planner"
                assert "served by 'link-1'" in ev.detail
                # A real loss is still seen: the link's own view for an uncontested vehicle
                # (v3), silence for the contested one (v2); v1 flies on.
                link.emit_event("v3", LinkEvent.VEHICLE_LOST, "silent")

                def v1_and_v3_report() -> bool:
                    _report(link, ("v1", "v3"))
                    return not fleet.handles["v3"].connected()

                await wait_until(v1_and_v3_report)
                await wait_until(lambda: v1_and_v3_report() and not fleet.handles["v2"].connected())
                assert fleet.handles["v1"].connected()
            watch.undeclare()
        finally:
            for s in (attacker, planner_s, link_s):
                s.close()

    run(main())


def test_a_bridge_restart_is_believed_at_once():
    """The old bridge's tokens go with it, so the new one's stream (seq from 0) binds."""

    async def main() -> None:
        link_s, ep = listening_session()
        planner_s = connecting_session(ep)
        try:
            link = MemoryLink(["v1"])
            async with BusFleet(planner_s, KEYS, ["v1"], loss_timeout_s=30.0) as fleet:
                h = fleet.handles["v1"]
                for name in ("first", "second"):
                    async with LinkBridge(link_s, link, KEYS, name=name):

                        def heard(name: str = name) -> bool:
                            link.vehicle("v1").report([1.0, 1.0, 1.0])
                            return h.connected() and h.state.source == name

                        await wait_until(heard)
                    await wait_until(lambda: not h.alive)
                assert fleet.streams.dropped("v1") == {}
        finally:
            planner_s.close()
            link_s.close()

    run(main())


def test_bridges_name_their_states():
    state = json.loads(
        encode(VehicleState(vehicle_id="v1", seq=0, stamp_s=0.0, sent_s=0.0, source="link-1"))
    )
    assert state["source"] == "link-1"
    old = {k: v for k, v in state.items() if k != "source"}  # from a bridge before the field
    assert decode(json.dumps(old), VehicleState).source == ""
