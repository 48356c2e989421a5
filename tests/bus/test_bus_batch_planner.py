"""The planner side of batched traffic under load: fast construction keeps the schema's bounds,
shards falling behind are reported, the status carries the shards, and the step log each
vehicle's telemetry age."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from gcs.bus.batch import setpoint_of, state_of, telemetry_of
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.planner_side import StatusService
from gcs.bus.remote import BusFleet
from gcs.bus.schema import (
    BusEvent,
    EventKind,
    Setpoint,
    SwarmStatus,
    VehicleState,
    decode,
    encode,
)
from gcs.flight.sensing import HandleFeed
from gcs.flight.steplog import StepLogWriter, read_log
from gcs.mission.status import MissionStatus, Phase
from links.base import LandedState, VehicleTelemetry
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import connecting_session, listening_session, wait_until

KEYS = KeySpace.for_mission("batchplan")

num = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(st.tuples(num, num, num), num, num, num)
def test_fast_states_keep_the_schema_bounds(pos, stamp, batt, lq):
    t = VehicleTelemetry(vehicle_id="v1", stamp_s=stamp, received_s=0.0,
                         position=np.array(pos), velocity=np.array([0.1, 0.0, 0.0]),
                         battery_v=batt, link_quality=lq, mode="OFFBOARD",
                         landed=LandedState.IN_AIR, autopilot="px4")
    try:
        slow = VehicleState.from_telemetry(t, seq=1, sent_s=5.0, connected=True, source="l")
    except Exception:
        slow = None
    try:
        fast = state_of(t, seq=1, sent_s=5.0, connected=True, source="l")
    except ValueError:
        fast = None
    assert (slow is None) == (fast is None)
    if fast is not None:
        assert fast.model_dump() == slow.model_dump()
        assert json.loads(encode(fast)) == json.loads(encode(slow))
        a, b = telemetry_of(fast, 7.0), slow.to_telemetry(7.0)
        assert set(vars(a)) == {f.name for f in dataclasses.fields(VehicleTelemetry)}
        for f in dataclasses.fields(VehicleTelemetry):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert (np.array_equal(x, y) if isinstance(y, np.ndarray) else x == y), f.name


@settings(max_examples=200, deadline=None)
@given(st.tuples(num, num, num), num)
def test_fast_setpoints_keep_the_schema_bounds(vel, stamp):
    try:
        slow = Setpoint(vehicle_id="v1", seq=2, velocity=vel, sent_s=1.0, state_seq=3,
                        state_stamp_s=stamp)
    except Exception:
        slow = None
    try:
        fast = setpoint_of("v1", 2, np.array(vel), 1.0, 3, stamp)
    except ValueError:
        fast = None
    assert (slow is None) == (fast is None)
    if fast is not None:
        assert fast.model_dump() == slow.model_dump()


def test_the_status_carries_the_shards():
    status = MissionStatus(mission="m", phase=Phase.GOALS)
    shards = {"link-1": {"vehicles": 250, "heard": True, "age_max_s": 0.04}}
    wire = SwarmStatus.from_status(status, 1.0, shards)
    back = decode(encode(wire), SwarmStatus)
    assert back.shards["link-1"].vehicles == 250 and back.shards["link-1"].heard
    old = json.loads(encode(SwarmStatus.from_status(status, 1.0)))
    del old["shards"]  # from a planner before the field
    assert decode(json.dumps(old), SwarmStatus).shards == {}
    with pytest.raises(ValidationError):
        SwarmStatus.from_status(status, 1.0, {"bad/name": {"vehicles": 1}})


def test_a_shard_that_falls_behind_is_reported_and_in_the_status():
    async def main() -> None:
        planner_s, ep = listening_session()
        link_s = connecting_session(ep, mode="client")
        try:
            link = MemoryLink(["v1", "v2"])
            events: list[BusEvent] = []
            sub = planner_s.declare_subscriber(
                KEYS.events, lambda s: events.append(decode(s.payload.to_bytes(), BusEvent)))
            async with (
                LinkBridge(link_s, link, KEYS, name="shard-a"),
                BusFleet(planner_s, KEYS, ["v1", "v2"], loss_timeout_s=30.0,
                         shard_behind_s=0.2) as fleet,
            ):
                status = StatusService(planner_s, KEYS, shards=fleet.shard_status)

                def heard() -> bool:
                    for v in ("v1", "v2"):
                        link.vehicle(v).report([1.0, 1.0, 1.0])
                    return all(h.link == "shard-a" for h in fleet.handles.values())

                await wait_until(heard)
                ages = fleet.telemetry_ages(["v1", "v2", "nobody"])
                assert ages[2] is None and all(a is not None and a >= 0 for a in ages[:2])
                # The link goes quiet (its process stalls): the shard is behind.
                await wait_until(lambda: any(e.event is EventKind.SHARD_BEHIND for e in events))
                ev = next(e for e in events if e.event is EventKind.SHARD_BEHIND)
                assert "shard-a" in ev.detail and ev.source == "planner"
                f = fleet.shards()["shard-a"]
                assert f["behind"] and f["vehicles"] == 2 and f["age_max_s"] > 0.2
                wire = status.wire(MissionStatus(mission="m", phase=Phase.GOALS))
                assert wire.shards["shard-a"].vehicles == 2
                assert not wire.shards["shard-a"].heard
            sub.undeclare()
        finally:
            link_s.close()
            planner_s.close()

    run(main())


def test_the_step_log_records_each_vehicles_telemetry_age(tmp_path):
    link = MemoryLink(["a", "b"])
    link.vehicle("a").report([1.0, 2.0, 3.0])
    feed = HandleFeed(link.vehicles())
    received = link.vehicle("a").telemetry().received_s
    feed.drain(received + 0.25)
    ages = feed.ages(["a", "b"])
    assert math.isclose(ages[0], 0.25, abs_tol=1e-6) and ages[1] is None
    w = StepLogWriter(tmp_path / "log.jsonl", {"mission": "m", "vehicle_ids": ["a", "b"]})
    q = np.zeros((2, 3))
    w.step(1.0, "formation", 0, None, ["a", "b"], q, q, None, 0.0, 1.0, 1.0,
           telemetry_age=ages)
    w.close()
    (step,) = read_log(tmp_path / "log.jsonl").steps
    assert step["telemetry_age"] == [0.25, None]
