"""Batched bus traffic (gcs.bus.batch): the encoding round-trips, untrusted bytes never escape
as anything but PayloadError, and bridges and the planner fly through batches with the same
per-vehicle checks."""

from __future__ import annotations

import asyncio
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.bus.batch import (
    MAX_BATCH_ENTRIES,
    decode_setpoints,
    decode_states,
    encode_setpoints,
    encode_states,
)
from gcs.bus.batch_columns import decode_state_columns
from gcs.bus.guard import GuardSettings
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.remote import BusFleet
from gcs.bus.schema import (
    BusEvent,
    EventKind,
    PayloadError,
    PayloadErrorKind,
    Setpoint,
    VehicleState,
    decode,
)
from gcs.bus.shards import ShardTable
from gcs.bus.state_row import StateRow
from gcs.bus.watch import WatchModel, subscribe
from links.base import LandedState
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import connecting_session, listening_session, wait_until

KEYS = KeySpace.for_mission("batch")

ident = st.from_regex(r"\A[A-Za-z0-9_.\-]{1,64}\Z")
name = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=64)
coord = st.floats(-1e6, 1e6, allow_nan=False)
speed = st.floats(-1e3, 1e3, allow_nan=False)
time_s = st.floats(-1e11, 1e11, allow_nan=False)
frac = st.floats(0.0, 1.0)
seq = st.integers(0, 2**63 - 1)


@st.composite
def states(draw: st.DrawFn) -> list[VehicleState]:
    ids = draw(st.lists(ident, max_size=20, unique=True))
    src = draw(st.one_of(st.just(""), ident))
    sent = draw(time_s)
    opt = st.one_of(st.none(), st.tuples(coord, coord, coord))
    return [
        VehicleState(
            vehicle_id=v, seq=draw(seq), stamp_s=draw(time_s), sent_s=sent, position=draw(opt),
            velocity=draw(st.one_of(st.none(), st.tuples(speed, speed, speed))),
            battery_v=draw(st.one_of(st.none(), st.floats(0.0, 1000.0))),
            battery_remaining=draw(st.one_of(st.none(), frac)), armed=draw(st.booleans()),
            mode=draw(name), landed=draw(st.sampled_from(list(LandedState))),
            link_quality=draw(frac), autopilot=draw(name), connected=draw(st.booleans()),
            source=src,
        )
        for v in ids
    ]


@st.composite
def setpoints(draw: st.DrawFn) -> list[Setpoint]:
    ids = draw(st.lists(ident, max_size=20, unique=True))
    return [
        Setpoint(vehicle_id=v, seq=draw(seq), velocity=draw(st.tuples(speed, speed, speed)),
                 sent_s=draw(time_s), state_seq=draw(st.one_of(st.none(), seq)),
                 state_stamp_s=draw(st.one_of(st.none(), time_s)))
        for v in ids
    ]


@settings(max_examples=150, deadline=None)
@given(states())
def test_state_batches_round_trip(sts: list[VehicleState]):
    src = sts[0].source if sts else ""
    sent = sts[0].sent_s if sts else 0.0
    back = decode_states(encode_states(sts, sent_s=sent, source=src))
    assert back.source == src and back.sent_s == sent
    assert [s.model_dump() for s in back.states] == [s.model_dump() for s in sts]


@settings(max_examples=150, deadline=None)
@given(states())
def test_a_batch_row_reads_as_the_state_it_carries(sts: list[VehicleState]):
    """StateRow (what gcs watch and the web view hold per vehicle) gives every field of the
    VehicleState the batch carries, without building one."""
    src = sts[0].source if sts else ""
    sent = sts[0].sent_s if sts else 0.0
    c = decode_state_columns(encode_states(sts, sent_s=sent, source=src))
    fields = set(VehicleState.model_fields) - {"v", "type"}
    for i, s in enumerate(sts):
        row = StateRow(c, i)
        assert {f: getattr(row, f) for f in fields} == {f: getattr(s, f) for f in fields}


@settings(max_examples=150, deadline=None)
@given(setpoints(), time_s)
def test_setpoint_batches_round_trip(sps: list[Setpoint], sent: float):
    back = decode_setpoints(encode_setpoints(sps, sent_s=sent, source="planner"))
    assert back.source == "planner" and back.sent_s == sent
    assert [s.model_dump() for s in back.setpoints] == [s.model_dump() for s in sps]


def _one_state(**kw: object) -> bytes:
    s = VehicleState(vehicle_id="v1", seq=3, stamp_s=1.0, sent_s=2.0, position=(1.0, 2.0, 3.0),
                     source="l1")
    return encode_states([s], sent_s=2.0, source="l1")


def _total(fn, raw: bytes) -> PayloadError | None:
    """``fn(raw)``; the PayloadError it raised, or None if it decoded. Anything else fails."""
    try:
        fn(raw)
    except PayloadError as e:
        return e
    return None


def test_every_truncation_and_extension_is_refused():
    for good, fn in ((_one_state(), decode_states),
                     (encode_setpoints([Setpoint(vehicle_id="v1", seq=1, velocity=(0, 0, 0),
                                                 sent_s=1.0, state_seq=2)],
                                       sent_s=1.0, source="p"), decode_setpoints)):
        assert _total(fn, good) is None
        for n in range(len(good)):
            assert _total(fn, good[:n]) is not None, n
        assert _total(fn, good + b"\0") is not None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_garbage_is_a_payload_error(raw: bytes):
    for fn in (decode_states, decode_setpoints):
        _total(fn, raw)
        _total(fn, b"SB\x01\x01" + raw)
        _total(fn, b"SB\x01\x02" + raw)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 200), st.integers(0, 255))
def test_flipped_bytes_never_escape(pos: int, value: int):
    good = bytearray(_one_state())
    good[pos % len(good)] = value
    _total(decode_states, bytes(good))


def test_version_type_counts_and_values_are_checked():
    good = _one_state()
    wrong_version = good[:2] + b"\x02" + good[3:]
    assert _total(decode_states, wrong_version).kind is PayloadErrorKind.WRONG_VERSION
    assert _total(decode_setpoints, good).kind is PayloadErrorKind.WRONG_TYPE
    assert _total(decode_states, b"XX" + good[2:]).kind is PayloadErrorKind.NOT_OBJECT
    absurd = good[:4] + struct.pack("<H", MAX_BATCH_ENTRIES + 1) + good[6:]
    assert _total(decode_states, absurd) is not None
    assert _total(decode_states, b"\0" * (5 * 1024 * 1024)).kind is PayloadErrorKind.TOO_LARGE
    # NaN / inf / out of bounds in any float column, and indices beyond the string table.
    base = VehicleState(vehicle_id="v1", seq=3, stamp_s=1.0, sent_s=2.0,
                        position=(1.0, 2.0, 3.0), velocity=(0.0, 0.0, 0.0), battery_v=12.0,
                        battery_remaining=0.5, source="l1")
    raw = encode_states([base], sent_s=2.0, source="l1")
    entry = raw[-80:]  # the float columns of the only entry: stamp, pos, vel, batt, rem, lq
    for k in range(10):
        for bad in (math.nan, math.inf, -math.inf, 1e12):
            e = bytearray(entry)
            e[8 * k : 8 * k + 8] = struct.pack("<d", bad)
            assert _total(decode_states, raw[:-80] + bytes(e)) is not None, (k, bad)
    idx = bytearray(raw)
    off = len(raw) - 96  # the entry's id index
    idx[off : off + 2] = struct.pack("<H", 77)
    assert _total(decode_states, bytes(idx)) is not None
    two = encode_states([base, base.model_copy(update={"vehicle_id": "v1"})], sent_s=2.0,
                        source="l1")
    assert _total(decode_states, two) is not None  # a vehicle twice
    bad_id = raw.replace(b"\x02v1", b"\x02v/")
    assert _total(decode_states, bad_id) is not None


def test_a_shard_falls_behind_once_per_episode():
    t = ShardTable(behind_after_s=0.3)
    ages = {"a": 0.1, "b": 0.1}
    t.heard("l1", ["a", "b"], 10.0)
    assert t.check(10.1, ages.get) == []
    ages["b"] = 0.5
    (b,) = t.check(10.2, ages.get)
    assert b.link == "l1" and b.vehicles == ("b",) and "l1" in b.detail()
    assert t.check(10.3, ages.get) == []  # the same episode
    assert t.check(10.3, ages.get, {"b": True}) == []  # the link says b is lost: its news
    ages["b"] = 0.1
    t.heard("l1", ["a", "b"], 10.4)
    assert t.check(10.5, ages.get) == []
    assert t.check(11.0, ages.get) != []  # no batch for 0.6 s
    f = t.figures(11.0, ages.get)["l1"]
    assert f["vehicles"] == 2 and not f["heard"] and f["age_max_s"] == 0.1


def test_bridges_and_the_planner_fly_through_batches():
    async def main() -> None:
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        rogue_s = connecting_session(ep, mode="client")
        try:
            ids = ["v1", "v2", "v3"]
            link = MemoryLink(ids)
            applied: list[tuple[str, Setpoint]] = []
            async with (
                LinkBridge(link_s, link, KEYS, name="link-1", guard=GuardSettings(max_age_s=5.0),
                           on_setpoint=lambda v, sp: applied.append((v, sp)),
                           vehicle_state_rate_hz=0.01) as bridge,
                BusFleet(planner_s, KEYS, ids, loss_timeout_s=5.0) as fleet,
            ):
                def all_batched() -> bool:
                    for v in ids:
                        link.vehicle(v).report([1.0, 2.0, 3.0])
                    return all(h.link == "link-1" and h.connected()
                               for h in fleet.handles.values())

                await wait_until(all_batched)
                # gcs watch and the web view read the batches: every vehicle at the full rate
                # (the JSON beside them goes out once per 100 s here).
                model = WatchModel(KEYS, loss_timeout_s=5.0)
                entities = subscribe(planner_s, model)
                seq0 = fleet.handles["v1"].state.seq

                def watch_sees_every_batch() -> bool:
                    for v in ids:
                        link.vehicle(v).report([1.0, 2.0, 3.0])
                    return all(v in model.states and model.states[v].seq >= seq0 + 10
                               for v in ids)

                await wait_until(watch_sees_every_batch)
                for e in entities:
                    e.undeclare()
                # One step: every vehicle's set point, sent as one batch after the step.
                sent = fleet._outbox.batches_sent
                for h in fleet.handles.values():
                    h.set_velocity(np.array([0.5, 0.0, 0.0]))
                await wait_until(lambda: {v for v, _ in applied} == set(ids))
                assert fleet._outbox.batches_sent == sent + 1
                for vid in ids:
                    assert link.vehicle(vid).last_velocity[0] == 0.5
                shards = fleet.shards()
                assert shards["link-1"]["vehicles"] == 3 and shards["link-1"]["heard"]
                assert set(fleet.shard_status()["link-1"]) == {"vehicles", "heard", "age_max_s"}
                assert fleet.streams.dropped("v1") == {}  # both paths, each sample once
                # A second bridge's batch claiming v1, and garbage on both batch keys: dropped,
                # counted, and v1 flies on.
                forged = encode_states(
                    [VehicleState(vehicle_id="v1", seq=10**6, stamp_s=1.0, sent_s=1.0,
                                  position=(50.0, 0.0, 1.0), source="link-2")],
                    sent_s=1.0, source="link-2")
                rogue_s.put(KEYS.state_batch("link-2"), forged)
                rogue_s.put(KEYS.state_batch("link-1"), forged)  # names another link
                rogue_s.put(KEYS.state_batch("link-1"), b"\xff" * 40)
                rogue_s.put(KEYS.setpoint_batch("link-1"), b"SB\x01\x02garbage")
                await wait_until(lambda: fleet.counters.dropped.get("unconfirmed_source", 0) >= 1
                                 and fleet.counters.dropped.get("source_mismatch", 0) >= 1
                                 and bridge.counters.dropped_total >= 1)
                link.vehicle("v1").report([1.0, 2.0, 3.0])
                await asyncio.sleep(0.1)
                assert fleet.handles["v1"].telemetry().position[0] == 1.0
                assert fleet.handles["v1"].state.source == "link-1"
        finally:
            for s in (rogue_s, link_s, planner_s):
                s.close()

    run(main())


@pytest.mark.parametrize("batch", [True, False])
def test_the_per_vehicle_paths_stay_for_older_peers(batch: bool):
    """A bridge without batches is flown per vehicle; a per-vehicle set point still reaches a
    batching bridge (older planners and tools)."""

    async def main() -> None:
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        try:
            link = MemoryLink(["v1"])
            async with (
                LinkBridge(link_s, link, KEYS, name="old", batch=batch,
                           guard=GuardSettings(max_age_s=5.0)) as bridge,
                BusFleet(planner_s, KEYS, ["v1"], loss_timeout_s=5.0) as fleet,
            ):
                h = fleet.handles["v1"]

                def heard() -> bool:
                    link.vehicle("v1").report([1.0, 1.0, 1.0])
                    return h.connected()

                await wait_until(heard)
                h.link = None  # as a planner without batches would send it
                h.set_velocity(np.array([0.0, 0.25, 0.0]))
                await wait_until(lambda: bridge.setpoints_applied >= 1)
                assert link.vehicle("v1").last_velocity[1] == 0.25
        finally:
            link_s.close()
            planner_s.close()

    run(main())


def test_a_vehicle_claimed_by_two_bridges_batches_stays_with_the_first():
    """Two link processes both serving v1: the first stream binds; the second's batch entries
    are not believed and the conflict is reported (from its states on v1's own key)."""

    async def main() -> None:
        planner_s, ep = listening_session()
        one_s = connecting_session(ep, mode="client")
        two_s = connecting_session(ep, mode="client")
        try:
            one, two = MemoryLink(["v1"]), MemoryLink(["v1"])
            events = []
            sub = planner_s.declare_subscriber(KEYS.events, lambda s: events.append(
                decode(s.payload.to_bytes(), BusEvent)))
            async with BusFleet(planner_s, KEYS, ["v1"], loss_timeout_s=5.0) as fleet:
                h = fleet.handles["v1"]
                async with LinkBridge(one_s, one, KEYS, name="one"):

                    def bound() -> bool:
                        one.vehicle("v1").report([1.0, 1.0, 1.0])
                        return h.link == "one"

                    await wait_until(bound)
                    async with LinkBridge(two_s, two, KEYS, name="two",
                                          vehicle_state_rate_hz=20.0):

                        def conflict() -> bool:
                            one.vehicle("v1").report([1.0, 1.0, 1.0])
                            two.vehicle("v1").report([9.0, 9.0, 9.0])
                            return any(e.event is EventKind.STATE_CONFLICT for e in events)

                        await wait_until(conflict)
                        assert h.link == "one" and h.state.source == "one"
                        assert h.telemetry().position[0] == 1.0
                        assert fleet.counters.dropped.get("unconfirmed_source", 0) >= 1
            sub.undeclare()
        finally:
            for s in (two_s, one_s, planner_s):
                s.close()

    run(main())


def test_the_json_beside_the_batches_scales_with_the_vehicles_served():
    """At most about 50 JSON states per second per bridge by default (1 Hz up to 50 vehicles,
    0.2 Hz at 250); an explicit rate is kept. Every vehicle's first JSON goes out within a
    second (in one of 16 phases, not all in one burst), its first three at most a second
    apart; then, at 0.2 Hz, no vehicle sends more than two in 5 s (at the old 1 Hz: five)."""

    async def main() -> None:
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        try:
            few, many = MemoryLink([f"f{k}" for k in range(10)]), MemoryLink(
                [f"m{k}" for k in range(250)])
            seen: dict[str, int] = {}

            def on_json(sample) -> None:
                vid = KEYS.vehicle_id_of(str(sample.key_expr))
                seen[vid] = seen.get(vid, 0) + 1

            sub = planner_s.declare_subscriber(KEYS.all_states, on_json)
            async with (
                LinkBridge(link_s, few, KEYS, name="few") as b_few,
                LinkBridge(link_s, many, KEYS, name="many") as b_many,
                LinkBridge(link_s, MemoryLink(["x1"]), KEYS, name="fixed",
                           vehicle_state_rate_hz=5.0) as b_fixed,
            ):
                assert b_few.vehicle_state_rate_hz == 1.0
                assert b_many.vehicle_state_rate_hz == pytest.approx(0.2)
                assert b_fixed.vehicle_state_rate_hz == 5.0
                await asyncio.sleep(0.5)  # the subscription reaches the bridges' session
                loop = asyncio.get_running_loop()
                ids = list(many.vehicles())

                async def report_for(seconds: float) -> None:
                    end = loop.time() + seconds
                    while loop.time() < end:
                        for vid in ids:
                            many.vehicle(vid).report([1.0, 2.0, 3.0])
                        await asyncio.sleep(0.1)

                await report_for(3.5)  # the first three of each: in their phase, 1 s apart
                assert set(seen) == set(ids)
                seen.clear()
                await report_for(5.0)
                counts = [seen.get(vid, 0) for vid in ids]
                assert max(counts) <= 2, sorted(seen.items(), key=lambda kv: -kv[1])[:5]
                assert sum(counts) <= 1.5 * 250 * 0.2 * 5.0  # spread: about 50 per second
            sub.undeclare()
        finally:
            link_s.close()
            planner_s.close()

    run(main())


def test_what_tools_show_and_a_new_planner_send_the_json_at_once():
    """With a slow JSON period (100 s here, after each vehicle's first three): an armed
    vehicle's JSON goes out at once; a planner that starts after the bridge believes no batch
    entry until a JSON state named the bridge, and gets one from every vehicle soon after its
    status queryable appears."""

    async def main() -> None:
        from gcs.bus.planner_side import StatusService

        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        try:
            ids = ["v1", "v2", "v3"]
            link = MemoryLink(ids)
            json_states: list[VehicleState] = []
            sub = planner_s.declare_subscriber(
                KEYS.all_states,
                lambda s: json_states.append(decode(s.payload.to_bytes(), VehicleState)))
            async with LinkBridge(link_s, link, KEYS, name="link-1",
                                  vehicle_state_rate_hz=0.01):

                def first_jsons() -> bool:
                    for v in ids:
                        link.vehicle(v).report([1.0, 2.0, 3.0])
                    return {s.vehicle_id for s in json_states} == set(ids)

                await wait_until(first_jsons)

                def fast_ones_done() -> bool:  # a vehicle's first three are 1 s apart at most
                    for v in ids:
                        link.vehicle(v).report([1.0, 2.0, 3.0])
                    return all(sum(s.vehicle_id == v for s in json_states) >= 3 for v in ids)

                await wait_until(fast_ones_done)
                armed = {"v2": True}  # MemoryVehicle.report sends the fields it is given

                def report_all() -> None:
                    for v in ids:
                        link.vehicle(v).report([1.0, 2.0, 3.0], armed=armed.get(v, False))

                def armed_json() -> bool:
                    report_all()
                    return any(s.vehicle_id == "v2" and s.armed for s in json_states)

                await wait_until(armed_json)
                # A planner now: the vehicles' first JSON states went out before it existed.
                async with BusFleet(planner_s, KEYS, ids, loss_timeout_s=5.0) as fleet:

                    def unconfirmed() -> bool:
                        report_all()
                        return fleet.counters.dropped.get("unconfirmed_source", 0) >= 3 * len(ids)

                    await wait_until(unconfirmed)
                    assert all(h.link is None for h in fleet.handles.values())
                    status = StatusService(planner_s, KEYS)
                    await status.start()
                    try:
                        def all_batched() -> bool:
                            report_all()
                            return all(h.link == "link-1" and h.connected()
                                       for h in fleet.handles.values())

                        await wait_until(all_batched)
                    finally:
                        await status.close()
            sub.undeclare()
        finally:
            link_s.close()
            planner_s.close()

    run(main())
