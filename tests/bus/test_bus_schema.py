"""Bus payloads: every message round-trips, every kind of bad payload is refused typed, and the
wire forms carry the in-process types (telemetry, mission status, events) without loss."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.bus.keys import KeySpace, validate_ident
from gcs.bus.schema import (
    MAX_PAYLOAD_BYTES,
    MESSAGE_TYPES,
    BusEvent,
    Command,
    CommandName,
    CommandResult,
    CommandStatus,
    EventKind,
    Goal,
    LandRequest,
    PayloadError,
    PayloadErrorKind,
    Setpoint,
    SwarmStatus,
    VehicleState,
    decode,
    decode_any,
    encode,
)
from gcs.mission.status import MissionEvent, MissionStatus, Phase
from links.base import LandedState, LinkEvent, VehicleTelemetry

ids = st.from_regex(r"\A[A-Za-z0-9_.\-]{1,16}\Z")
names = st.text(max_size=64)
texts = st.text(max_size=200)
coords = st.floats(-1e6, 1e6, allow_nan=False)
speeds = st.floats(-1e3, 1e3, allow_nan=False)
times = st.floats(0, 1e10, allow_nan=False)
fractions = st.floats(0, 1, allow_nan=False)
seqs = st.integers(0, 2**63 - 1)
positions = st.tuples(coords, coords, coords)
velocities = st.tuples(speeds, speeds, speeds)

messages = st.one_of(
    st.builds(
        VehicleState,
        vehicle_id=ids,
        seq=seqs,
        stamp_s=times,
        sent_s=times,
        position=st.none() | positions,
        velocity=st.none() | velocities,
        battery_v=st.none() | st.floats(0, 1000, allow_nan=False),
        battery_remaining=st.none() | fractions,
        armed=st.booleans(),
        mode=names,
        landed=st.sampled_from(LandedState),
        link_quality=fractions,
        autopilot=names,
        connected=st.booleans(),
    ),
    st.builds(
        Setpoint,
        vehicle_id=ids,
        seq=seqs,
        velocity=velocities,
        sent_s=times,
        state_seq=st.none() | seqs,
        state_stamp_s=st.none() | times,
    ),
    st.builds(
        Command,
        command=st.sampled_from([c for c in CommandName if c is not CommandName.TAKEOFF]),
        request_id=names,
        sent_s=times,
    ),
    st.builds(
        Command,
        command=st.just(CommandName.TAKEOFF),
        altitude_m=st.floats(0.01, 1e4, allow_nan=False),
        request_id=names,
        sent_s=times,
    ),
    st.builds(
        CommandResult,
        vehicle_id=ids,
        command=names,
        request_id=names,
        status=st.sampled_from(CommandStatus),
        detail=texts,
    ),
    st.builds(
        SwarmStatus,
        mission=names,
        phase=names,
        goal=st.none() | positions,
        goal_index=st.none() | st.integers(0, 1000),
        goals_total=st.none() | st.integers(0, 1000),
        allocation=st.dictionaries(ids, st.integers(0, 1000), max_size=8),
        formation_error_m=st.none() | st.floats(0, 1e6, allow_nan=False),
        min_separation_m=st.none() | st.floats(0, 1e6, allow_nan=False),
        lowest_separation_m=st.none() | st.floats(0, 1e6, allow_nan=False),
        vehicles_connected=st.lists(ids, max_size=8).map(tuple),
        vehicles_active=st.lists(ids, max_size=8).map(tuple),
        vehicles_lost=st.lists(ids, max_size=8).map(tuple),
        detail=texts,
        sent_s=times,
    ),
    st.builds(Goal, position=positions, sent_s=times, source=names),
    st.builds(LandRequest, reason=texts, sent_s=times, source=names),
    st.builds(
        BusEvent,
        event=st.sampled_from(EventKind),
        vehicle_id=st.none() | ids,
        detail=texts,
        source=names,
        sent_s=times,
    ),
)


@settings(max_examples=300, deadline=None)
@given(messages)
def test_every_message_round_trips(msg):
    raw = encode(msg)
    assert decode(raw, type(msg)) == msg
    assert decode_any(raw) == msg
    obj = json.loads(raw)  # plain JSON any client can read
    assert obj["v"] == 1 and obj["type"] == type(msg).TYPE


def _state_bytes(**changes) -> bytes:
    obj = json.loads(
        encode(VehicleState(vehicle_id="v1", seq=3, stamp_s=1.5, sent_s=2.5, position=(1, 2, 3)))
    )
    obj.update(changes)
    return json.dumps(obj).encode()


BAD = [
    (b"", PayloadErrorKind.NOT_JSON),
    (b"\xff\xfe\x00garbage", PayloadErrorKind.NOT_JSON),
    (b"{not json", PayloadErrorKind.NOT_JSON),
    (b"[1, 2, 3]", PayloadErrorKind.NOT_OBJECT),
    (b'"a string"', PayloadErrorKind.NOT_OBJECT),
    (b"[" * 50_000 + b"]" * 50_000, PayloadErrorKind.TOO_LARGE),
    (b"[" * 30_000 + b"]" * 30_000, PayloadErrorKind.NOT_JSON),  # nesting deeper than the parser
    (b"x" * (MAX_PAYLOAD_BYTES + 1), PayloadErrorKind.TOO_LARGE),
    (b'{"type": "vehicle_state"}', PayloadErrorKind.WRONG_VERSION),
    (_state_bytes(v=2), PayloadErrorKind.WRONG_VERSION),
    (_state_bytes(v="1"), PayloadErrorKind.WRONG_VERSION),
    (_state_bytes(v=True), PayloadErrorKind.WRONG_VERSION),
    (_state_bytes(v=1.0), PayloadErrorKind.WRONG_VERSION),
    (_state_bytes(type="setpoint"), PayloadErrorKind.WRONG_TYPE),
    (_state_bytes(armed=1), PayloadErrorKind.INVALID),
    (_state_bytes(seq="3"), PayloadErrorKind.INVALID),
    (_state_bytes(seq=-1), PayloadErrorKind.INVALID),
    (_state_bytes(position=[1, 2]), PayloadErrorKind.INVALID),
    (_state_bytes(position=["1", 2, 3]), PayloadErrorKind.INVALID),
    (_state_bytes(position=[1e7, 0, 0]), PayloadErrorKind.INVALID),
    (_state_bytes(link_quality=1.5), PayloadErrorKind.INVALID),
    (_state_bytes(landed="flying"), PayloadErrorKind.INVALID),
    (_state_bytes(vehicle_id="v1/*"), PayloadErrorKind.INVALID),
    (_state_bytes(vehicle_id=""), PayloadErrorKind.INVALID),
    (_state_bytes(mode="M" * 65), PayloadErrorKind.INVALID),
    (_state_bytes(seq=2**64), PayloadErrorKind.INVALID),
    (_state_bytes(vehicle_id=None), PayloadErrorKind.INVALID),
    (_state_bytes().replace(b"[1.0, 2.0, 3.0]", b"[NaN, 2, 3]"), PayloadErrorKind.NOT_JSON),
    (_state_bytes().replace(b"[1.0, 2.0, 3.0]", b"[Infinity, 2, 3]"), PayloadErrorKind.NOT_JSON),
    (_state_bytes().replace(b"[1.0, 2.0, 3.0]", b"[1e400, 2, 3]"), PayloadErrorKind.INVALID),
    (_state_bytes().replace(b'"seq": 3', b'"seq": ' + b"9" * 5000), PayloadErrorKind.NOT_JSON),
]


@pytest.mark.parametrize(
    ("raw", "kind"), BAD, ids=[f"{k.value}-{i}" for i, (_, k) in enumerate(BAD)]
)
def test_bad_payloads_raise_typed_errors(raw, kind):
    with pytest.raises(PayloadError) as info:
        decode(raw, VehicleState)
    assert info.value.kind is kind
    with pytest.raises(PayloadError):
        decode_any(raw)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_never_escape_as_other_errors(raw):
    for model in MESSAGE_TYPES.values():
        with contextlib.suppress(PayloadError):
            decode(raw, model)


def test_takeoff_needs_altitude_and_extra_fields_are_ignored():
    with pytest.raises(PayloadError) as info:
        decode(b'{"v": 1, "type": "command", "command": "takeoff"}', Command)
    assert info.value.kind is PayloadErrorKind.INVALID
    cmd = decode(b'{"v": 1, "type": "command", "command": "arm", "future_field": [1]}', Command)
    assert cmd.command is CommandName.ARM


def test_vehicle_state_carries_every_telemetry_field():
    # A field added to VehicleTelemetry must be declared on the wire too (same name), or this
    # fails; only the receiver's own arrival time stays local.
    telemetry = {f.name for f in dataclasses.fields(VehicleTelemetry)} - {"received_s"}
    assert set(VehicleState.model_fields) - VehicleState.BUS_FIELDS == telemetry


def test_telemetry_conversion_keeps_every_field():
    t = VehicleTelemetry(
        vehicle_id="cf1",
        stamp_s=12.5,
        received_s=100.0,
        position=np.array([1.0, -2.0, 0.5]),
        velocity=np.array([0.1, 0.2, -0.3]),
        battery_v=3.9,
        battery_remaining=0.7,
        armed=True,
        mode="OFFBOARD",
        landed=LandedState.IN_AIR,
        link_quality=0.93,
        autopilot="crazyflie",
    )
    defaults = VehicleTelemetry(vehicle_id="x", stamp_s=0.0, received_s=0.0)
    for f in dataclasses.fields(VehicleTelemetry):  # the sample exercises every field
        if f.name not in ("position", "velocity"):
            assert getattr(t, f.name) != getattr(defaults, f.name), f.name
    msg = VehicleState.from_telemetry(t, seq=7, sent_s=1.7e9, connected=True)
    assert (msg.seq, msg.sent_s, msg.connected) == (7, 1.7e9, True)
    back = decode(encode(msg), VehicleState).to_telemetry(received_s=200.0)
    assert back.received_s == 200.0
    for f in dataclasses.fields(VehicleTelemetry):
        if f.name == "received_s":
            continue
        if isinstance(getattr(t, f.name), np.ndarray):
            np.testing.assert_array_equal(getattr(back, f.name), getattr(t, f.name))
        else:
            assert getattr(back, f.name) == getattr(t, f.name), f.name


def test_non_finite_telemetry_cannot_be_encoded():
    t = VehicleTelemetry(
        vehicle_id="v1", stamp_s=0.0, received_s=0.0, position=np.array([math.nan, 0.0, 0.0])
    )
    with pytest.raises(ValueError):
        VehicleState.from_telemetry(t, seq=0, sent_s=0.0, connected=True)


def test_key_space():
    k = KeySpace.for_mission("demo")
    assert k.state("v1") == "swarm/demo/vehicle/v1/state"
    assert k.vehicle_id_of("swarm/demo/vehicle/v1/setpoint") == "v1"
    assert k.vehicle_id_of("swarm/demo/vehicle/v1/x/state") is None
    assert k.vehicle_id_of("swarm/other/vehicle/v1/state") is None
    assert k.link_name_of(k.link("b1")) == "b1"
    for bad in ("", "a/b", "*", "**", "v$1", "v 1", "x" * 65):
        with pytest.raises(ValueError):
            validate_ident(bad)
    with pytest.raises(ValueError):
        KeySpace("swarm/**")


# MissionStatus field -> SwarmStatus field. A field added to MissionStatus must be carried.
STATUS_WIRE_NAMES = {
    "mission": "mission",
    "phase": "phase",
    "goal_index": "goal_index",
    "goals_total": "goals_total",
    "goal": "goal",
    "connected": "vehicles_connected",
    "active": "vehicles_active",
    "lost": "vehicles_lost",
    "formation_error_m": "formation_error_m",
    "min_separation_m": "min_separation_m",
    "lowest_separation_m": "lowest_separation_m",
    "obstacle_distance_m": "obstacle_distance_m",
    "lowest_obstacle_distance_m": "lowest_obstacle_distance_m",
    "wall_distance_m": "wall_distance_m",
    "lowest_wall_distance_m": "lowest_wall_distance_m",
    "allocation": "allocation",
    "slots": "slots",
    "message": "detail",
    "goal_source": "goal_source",
}


def test_swarm_status_carries_every_mission_status_field():
    assert {f.name for f in dataclasses.fields(MissionStatus)} == set(STATUS_WIRE_NAMES)
    # ``shards`` is the bus fleet's own view (BusFleet.shard_status), not the mission's.
    wire = set(SwarmStatus.model_fields) - {"v", "type", "sent_s", "shards"}
    assert wire == set(STATUS_WIRE_NAMES.values())


metres = st.none() | st.floats(0, 1e6, allow_nan=False)
# Distances to a surface are negative past it (a vehicle inside an obstacle, beyond a wall).
signed_metres = st.none() | st.floats(-1e6, 1e6, allow_nan=False)
statuses = st.builds(
    MissionStatus,
    mission=ids,
    phase=st.sampled_from(Phase),
    goal_index=st.integers(0, 1000),
    goals_total=st.integers(0, 1000),
    goal=st.none() | positions,
    connected=st.lists(ids, max_size=5).map(tuple),
    active=st.lists(ids, max_size=5).map(tuple),
    lost=st.lists(ids, max_size=5).map(tuple),
    formation_error_m=metres,
    min_separation_m=metres,
    lowest_separation_m=metres,
    obstacle_distance_m=signed_metres,
    lowest_obstacle_distance_m=signed_metres,
    wall_distance_m=signed_metres,
    lowest_wall_distance_m=signed_metres,
    allocation=st.dictionaries(ids, st.integers(0, 1000), max_size=5),
    slots=st.dictionaries(ids, positions, max_size=5),
    message=texts,
    goal_source=st.text(max_size=64),
)


@settings(max_examples=200, deadline=None)
@given(statuses)
def test_mission_status_round_trips_through_the_wire(status):
    wire = SwarmStatus.from_status(status, sent_s=1.7e9)
    assert wire.sent_s == 1.7e9 and wire.phase == status.phase.value
    assert decode(encode(wire), SwarmStatus).to_status() == status


def test_status_conversion_edges():
    status = MissionStatus(
        phase=Phase.GOALS,
        formation_error_m=math.inf,
        min_separation_m=math.nan,
        goal=(1.0, 2.0, 3.0),
        message="m" * 2000,
    )
    wire = SwarmStatus.from_status(status, sent_s=0.0)
    assert wire.formation_error_m is None and wire.min_separation_m is None  # unknown
    assert len(wire.detail) == 1024
    # A status from an older publisher (no goals_total, vehicles_active, lowest_separation_m).
    old = (
        b'{"v": 1, "type": "swarm_status", "mission": "demo", "phase": "goals",'
        b' "goal": [10.0, 0.0, 3.0], "goal_index": 1, "allocation": {"v1": 0, "v2": 1},'
        b' "formation_error_m": 0.12, "min_separation_m": 1.4,'
        b' "vehicles_connected": ["v1", "v2"], "vehicles_lost": [], "detail": "",'
        b' "sent_s": 1765630000.5}'
    )
    assert decode(old, SwarmStatus).to_status() == MissionStatus(
        mission="demo",
        phase=Phase.GOALS,
        goal=(10.0, 0.0, 3.0),
        goal_index=1,
        allocation={"v1": 0, "v2": 1},
        formation_error_m=0.12,
        min_separation_m=1.4,
        connected=("v1", "v2"),
    )
    # A phase this reader does not know is a typed error, not a crash.
    with pytest.raises(PayloadError) as info:
        SwarmStatus(phase="warp", sent_s=0.0).to_status()
    assert info.value.kind is PayloadErrorKind.INVALID


def test_link_events_map_one_to_one():
    for event in LinkEvent:
        assert EventKind.of_link(event).value == event.value


def test_mission_events_map_to_the_operators_events():
    expected = {
        MissionEvent.VEHICLE_LOST: EventKind.VEHICLE_LOST,
        MissionEvent.VEHICLE_BACK: EventKind.VEHICLE_BACK,
        MissionEvent.GOAL: None,
        MissionEvent.GOAL_REACHED: None,
        MissionEvent.LAND_REQUESTED: None,
        MissionEvent.COMMAND_FAILED: EventKind.FAILSAFE,
        MissionEvent.MISSION_ABORTED: EventKind.FAILSAFE,
        MissionEvent.LAND_TIMEOUT: EventKind.FAILSAFE,
        MissionEvent.INTERRUPTED: EventKind.FAILSAFE,
        MissionEvent.SAFETY_FALLBACK: EventKind.FAILSAFE,
        MissionEvent.SAFETY_BREACH: EventKind.FAILSAFE,
    }
    assert set(expected) == set(MissionEvent)  # a new mission event is mapped deliberately
    for event, kind in expected.items():
        assert EventKind.of_mission(event) is kind, event
        assert (kind is EventKind.FAILSAFE) == event.is_failsafe


def test_a_large_swarm_status_with_a_vehicle_past_a_wall_goes_on_the_wire():
    """The swarm-wide status of 2000 vehicles (slots, allocation, lists) is over the 64 KiB of
    a per-vehicle message but within its own limit; distances past a surface are negative."""
    ids = tuple(f"uav{k}" for k in range(1, 2001))
    status = MissionStatus(
        mission="swarm2000", phase=Phase.GOALS, connected=ids, active=ids,
        allocation={v: k for k, v in enumerate(ids)},
        slots={v: (12.345 + k, 23.456, 1.0) for k, v in enumerate(ids)},
        wall_distance_m=-0.02, lowest_wall_distance_m=-0.05, obstacle_distance_m=-0.01,
    )
    raw = encode(SwarmStatus.from_status(status, sent_s=1.7e9))
    assert MAX_PAYLOAD_BYTES < len(raw) < SwarmStatus.MAX_BYTES
    back = decode(raw, SwarmStatus).to_status()
    assert back.lowest_wall_distance_m == -0.05 and len(back.slots) == 2000
    with pytest.raises(PayloadError) as e:  # the per-vehicle limit still holds for the rest
        decode(raw.replace(b'"swarm_status"', b'"vehicle_state"'), VehicleState)
    assert e.value.kind is PayloadErrorKind.TOO_LARGE
