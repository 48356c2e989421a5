"""The simulator's fast paths change no byte: a swarm core with them (vectorized truth, packed
telemetry, fast set-point parsing) and one without, driven alike through a flight (offboard set
points decoded from real frames, arming, takeoff, landing, RTL, a low battery, a lost position),
send frame-for-frame the same MAVLink; and the packed telemetry of extreme values (NaN, inf,
out of range) is what pymavlink packs of ``telemetry.build``'s messages."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.mavlink.codec import DatagramParser, VehicleEncoder
from sim.mavlink.core import SwarmCore
from sim.mavlink.fastframe import payload_of
from sim.mavlink.fasttelemetry import FAST_STREAMS, TickTelemetry
from sim.mavlink.telemetry import build

N = 10
M = mavlink


def _cores() -> tuple[SwarmCore, SwarmCore]:
    rng = np.random.default_rng(3)
    pos = np.column_stack([rng.uniform(-20, 20, N), rng.uniform(-20, 20, N), np.zeros(N)])
    options = dict(physics_hz=50.0, telemetry_hz=10.0, origin_noise_m=0.5, origin_seed=4,
                   params={"COM_DISARM_PRFLT": 60.0}, yaw=rng.uniform(-3, 3, N))
    return SwarmCore(pos, fast=True, **options), SwarmCore(pos, fast=False, **options)


class Ground:
    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def frame(self, msg: M.MAVLink_message) -> bytes:
        return bytes(msg.pack(self.mav))

    def setpoint(self, sysid: int, t: float, rng: random.Random) -> bytes:
        frame = rng.choice([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED])
        mask = rng.choice([0b110111111000, 0b110111000111, 0b100111000000, 0b010111000000,
                           0b111000111111, 0b111111111111, 0b101111000000 | 512])
        c, s = math.cos(0.4 * t), math.sin(0.4 * t)
        return self.frame(self.mav.set_position_target_local_ned_encode(
            int(t * 1000), sysid, 1, frame, mask, 3 * c, 3 * s, -2.5 - sysid * 0.1,
            -1.2 * s, 1.2 * c, rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), 0.2, 0.0,
            rng.uniform(-3, 3), rng.uniform(-0.5, 0.5)))

    def command(self, sysid: int, command: int, *params: float) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self.frame(self.mav.command_long_encode(sysid, 1, command, 0, *p))


def _encode(encoders: list[VehicleEncoder], out: list) -> list[tuple[int, bytes]]:
    return [(i, encoders[i].encode(m)) for i, m in out]


def test_fast_core_sends_the_same_bytes_through_a_flight() -> None:
    fast, slow = _cores()
    enc_f = [VehicleEncoder(s) for s in fast.system_ids]
    enc_s = [VehicleEncoder(s, fast=False) for s in slow.system_ids]
    parse_f, parse_s = DatagramParser(), DatagramParser(fast=False)
    ground = Ground()
    rng = random.Random(9)
    now = 0.0
    frames = 0
    for step in range(1500):  # 30 s at 50 Hz
        now = step * 0.02
        datagrams = []
        if step % 5 == 0 and now > 1.2:
            datagrams += [ground.setpoint(k + 1, now, rng) for k in range(N) if k % 4 != 3]
        if step == 80:
            datagrams += [ground.command(k + 1, M.MAV_CMD_DO_SET_MODE, 1, 6) for k in range(6)]
            datagrams += [ground.command(k + 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                          for k in range(N)]
        if step == 90:
            datagrams += [ground.command(k + 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan,
                                         math.nan, math.nan, 500.0) for k in range(6, N)]
        if step == 400:
            datagrams += [ground.command(7, M.MAV_CMD_NAV_LAND),
                          ground.command(8, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
                          ground.command(9, M.MAV_CMD_REQUEST_MESSAGE, 242)]
            for core in (fast, slow):
                core.set_battery(2, 0.1)
                core.set_position_lost(3, True)
        if step == 700:
            for core in (fast, slow):
                core.set_message_interval(1, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
                core.set_message_interval(2, M.MAVLINK_MSG_ID_ATTITUDE, -1)
                core.set_position_lost(3, False)
        for data in datagrams:
            msgs_f, msgs_s = parse_f.feed(data), parse_s.feed(data)
            assert [(m.get_type(), m.get_msgbuf()) for m in msgs_f] == [
                (m.get_type(), m.get_msgbuf()) for m in msgs_s]
            for mf, ms in zip(msgs_f, msgs_s, strict=True):
                i = fast.index_of(mf.target_system)
                got = _encode(enc_f, [(i, r) for r in fast.receive(i, mf, now)])
                want = _encode(enc_s, [(i, r) for r in slow.receive(i, ms, now)])
                assert got == want, (step, mf.get_type())
        got = _encode(enc_f, fast.advance(now, packed=True))
        want = _encode(enc_s, slow.advance(now))
        assert got == want, step
        frames += len(got)
        np.testing.assert_array_equal(fast.state.position, slow.state.position)
    assert frames > 10_000
    flying = fast.positions[:, 2] > 1.0
    assert flying.sum() >= 5  # the flight did fly


def _snapshot_with_extremes(core: SwarmCore, now: float):
    snap = core._snapshot(now)
    n = core.n
    rng = np.random.default_rng(1)
    specials = np.array([np.nan, np.inf, -np.inf, 3e9, -3e9, 1e300, 0.5, 1.5, -0.5, 2.5, 0.0])

    def spice(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        flat = a.reshape(-1)
        picks = rng.random(flat.size) < 0.5
        flat[picks] = rng.choice(specials, picks.sum()) * rng.choice([1.0, 1e-5, 1e5],
                                                                      picks.sum())
        return a

    return dataclasses.replace(
        snap, lat_e7=spice(snap.lat_e7), lon_e7=spice(snap.lon_e7), alt_mm=spice(snap.alt_mm),
        vel_ned=spice(snap.vel_ned) * 1e3, attitude=spice(snap.attitude * 40.0),
    ), n


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_packed_telemetry_equals_build_for_extreme_values() -> None:
    core, _ = _cores()
    enc_f = VehicleEncoder(1)
    enc_s = VehicleEncoder(1, fast=False)
    compared = 0
    for trial in range(30):
        now = 2.0 + trial
        snap, n = _snapshot_with_extremes(core, now)
        tick = TickTelemetry(snap, core.vehicles, now)
        rows = list(range(n))
        for msg_id in sorted(FAST_STREAMS):
            packed = tick.messages(msg_id, rows)
            for i, p in zip(rows, packed, strict=True):
                want = build(msg_id, core.vehicles[i], snap, i, now)
                assert (p is None) == (want is None)
                if want is None:
                    continue
                try:
                    want_frame = enc_s.encode(want)
                except (OverflowError, ValueError, TypeError) as exc:  # struct.error too
                    try:
                        enc_f.encode(p)
                    except type(exc):
                        continue
                    raise AssertionError(f"fast path packed what pymavlink cannot: {want}") from exc
                assert p is not None
                assert p.payload() == payload_of(want)
                assert enc_f.encode(p) == want_frame
                compared += 1
    assert compared > 500


def test_degrees_as_math_computes_them() -> None:
    x = np.random.default_rng(2).uniform(-1e4, 1e4, 100_000)
    assert (x * (180.0 / math.pi)).tolist() == [math.degrees(v) for v in x.tolist()]


def test_yaw_from_heading_on_floats_is_numpys() -> None:
    from sim.mavlink.coordinates import yaw_from_heading
    from sim.mavlink.setpoints import _yaw_from_heading

    rng = np.random.default_rng(5)
    values = np.concatenate([rng.uniform(-10, 10, 20_000), rng.uniform(-1e6, 1e6, 5_000),
                             np.array([0.0, -0.0, math.pi, -math.pi, math.pi / 2, -math.pi / 2,
                                       3 * math.pi / 2, -3 * math.pi / 2, 2 * math.pi])])
    for h in values.tolist():
        assert _yaw_from_heading(h) == float(yaw_from_heading(h)), h
