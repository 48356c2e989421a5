"""The link's fast paths against what they replace (issue 13, scale-out).

- :class:`links.mavlink.messages.WirePacker` (the struct-based packer of the HEARTBEAT,
  COMMAND_LONG and velocity set point the link sends): byte for byte pymavlink's frames, for
  random field values, sequence numbers and ids (trailing-zero truncation included).
- :class:`links.mavlink.telemetry.RateMeter`'s cached rate: the same as computed afresh.
- The set point's ENU -> NED shortcut for arrays: the same numbers as ``LocalFrame``.
- :class:`links.mavlink.udpsock.DrainingUdp`: several datagrams waiting are read in one
  wake-up and handed over together, in order, from their real source address (real UDP
  sockets on 127.0.0.1).
"""

from __future__ import annotations

import asyncio
import random
import socket

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.base import LinkTarget
from links.mavlink.coordinates import LocalFrame
from links.mavlink.core import LinkCore, Transmit
from links.mavlink.messages import VELOCITY_ONLY_MASK, Encoder, WirePacker
from links.mavlink.options import MavlinkOptions
from links.mavlink.telemetry import RateMeter
from links.mavlink.udpsock import DrainingUdp
from tests.support.aio import run

M = mavlink


def _float(rng: random.Random) -> float:
    return rng.choice([0.0, -0.0, 1.0, rng.uniform(-1e3, 1e3), rng.uniform(-1e-3, 1e-3), 1e-40])


def _pymavlink(sysid: int, compid: int, seq: int, msg: M.MAVLink_message) -> bytes:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def test_the_encoders_frames_are_pymavlinks_byte_for_byte() -> None:
    rng = random.Random(13)
    for _ in range(600):
        sysid, compid = rng.randrange(1, 256), rng.randrange(0, 256)
        enc = Encoder(sysid, compid)
        enc._mav.seq = seq = rng.randrange(256)
        ms = rng.choice([0, rng.randrange(2**32), rng.randrange(2**40)])
        ts, tc = rng.randrange(256), rng.randrange(256)
        vn, ve, vd = (_float(rng) for _ in range(3))
        want = _pymavlink(sysid, compid, seq, M.MAVLink_set_position_target_local_ned_message(
            ms & 0xFFFFFFFF, ts, tc, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK,
            0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0))
        assert enc.velocity_setpoint(ms, ts, tc, vn, ve, vd) == want
        params = tuple(_float(rng) for _ in range(7))
        cmd, conf = rng.randrange(65536), rng.randrange(300)
        want = _pymavlink(sysid, compid, (seq + 1) % 256,
                          M.MAVLink_command_long_message(ts, tc, cmd, conf & 0xFF, *params))
        assert enc.command_long(ts, tc, cmd, conf, params) == want  # type: ignore[arg-type]
        want = _pymavlink(sysid, compid, (seq + 2) % 256, M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))
        assert enc.heartbeat() == want
        assert enc._mav.seq == (seq + 3) % 256


def test_the_wire_packer_matches_pymavlink_for_other_messages_too() -> None:
    """Random fields of messages with arrays, chars and every integer width."""
    rng = random.Random(7)
    for _ in range(300):
        sysid, compid, seq = rng.randrange(1, 256), rng.randrange(256), rng.randrange(256)
        name = bytes(rng.choice(b"ABCDEFGHIJ_") for _ in range(rng.randrange(1, 17)))
        wire, ptype = _float(rng), rng.randrange(1, 11)
        msg = M.MAVLink_param_set_message(rng.randrange(256), rng.randrange(256), name, wire,
                                          ptype)
        got = WirePacker(M.MAVLink_param_set_message).frame(
            seq, sysid, compid, wire, msg.target_system, msg.target_component, name, ptype)
        assert got == _pymavlink(sysid, compid, seq, msg)
        q = [_float(rng) for _ in range(4)]
        msg2 = M.MAVLink_set_attitude_target_message(
            rng.randrange(2**32), rng.randrange(256), rng.randrange(256), rng.randrange(256),
            q, _float(rng), _float(rng), _float(rng), _float(rng))
        got = WirePacker(M.MAVLink_set_attitude_target_message).frame(
            seq, sysid, compid, msg2.time_boot_ms, *q, msg2.body_roll_rate,
            msg2.body_pitch_rate, msg2.body_yaw_rate, msg2.thrust, msg2.target_system,
            msg2.target_component, msg2.type_mask)
        assert got == _pymavlink(sysid, compid, seq, msg2)


def test_the_cores_set_points_decode_as_sent() -> None:
    core = LinkCore([LinkTarget("a", 7)], MavlinkOptions(), uri="test", fixed_peer=True)
    core.start(0.0)
    core.take()
    rng = np.random.default_rng(3)
    frame = LocalFrame()
    for k in range(200):
        v = rng.uniform(-3, 3, 3)
        core.set_velocity("a", v, 0.01 * (k + 1))
        (tx,) = [o for o in core.take() if isinstance(o, Transmit)]
        (m,) = M.MAVLink(None).parse_buffer(tx.data)
        vn, ve, vd = frame.velocity_to_local(v)
        assert (m.target_system, m.coordinate_frame, m.type_mask) == (
            7, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK)
        assert np.allclose((m.vx, m.vy, m.vz), (vn, ve, vd), atol=1e-6)
    for bad in (np.array([1.0, np.nan, 0.0]), np.array(["a", "b", "c"]), [1.0, 2.0], "fast"):
        core.set_velocity("a", bad, 3.0)
        assert not [o for o in core.take() if isinstance(o, Transmit)]


def test_the_cached_rate_is_the_rate_computed_afresh() -> None:
    rng = random.Random(5)
    cached, fresh_times = RateMeter(), []
    t = 0.0
    for _ in range(3000):
        t += rng.choice([0.0, 0.01, 0.05, 0.1, 0.3, 1.2])
        if rng.random() < 0.6:
            cached.add(t)
            fresh_times.append(t)
        fresh = RateMeter()
        for s in fresh_times:
            fresh.add(s)
        assert cached.rate(t) == fresh.rate(t)
        assert cached.rate(t) == fresh.rate(t)  # asked twice: the cached answer
        if len(fresh_times) > 200:
            fresh_times = fresh_times[-50:]
            cached = RateMeter()
            for s in fresh_times:
                cached.add(s)


class _Collect:
    def __init__(self) -> None:
        self.batches: list[list[tuple[bytes, object]]] = []

    def datagrams_received(self, batch: list[tuple[bytes, object]]) -> None:
        self.batches.append(batch)


def test_waiting_datagrams_are_read_in_one_wake_up_in_order() -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        collect = _Collect()
        udp = DrainingUdp(loop, sock, collect)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peer_addr = peer.getsockname()
        try:
            sent = [bytes([k]) * (k + 1) for k in range(40)]
            for d in sent:  # all sent before the loop runs again: waiting together
                peer.sendto(d, sock.getsockname())
            for _ in range(200):
                await asyncio.sleep(0.01)
                if sum(len(b) for b in collect.batches) == len(sent):
                    break
            got = [item for b in collect.batches for item in b]
            assert [d for d, _ in got] == sent
            assert {a for _, a in got} == {peer.getsockname()}
            assert len(collect.batches) < len(sent)
            assert udp.sendto(b"back", peer.getsockname())
            peer.settimeout(5)
            assert peer.recvfrom(100)[0] == b"back"
        finally:
            udp.close()
            peer.close()
        assert not udp.sendto(b"late", peer_addr)

    run(scenario())


def test_a_snapshot_is_the_dataclass_built_the_ordinary_way() -> None:
    import dataclasses

    from links.base import VehicleTelemetry
    from links.mavlink.messages import Inbound
    from links.mavlink.telemetry import INBOUND_IDS, TelemetryState
    from links.mavlink.worldframe import WorldFrame

    t = TelemetryState("a", WorldFrame.local_is_world({}), Inbound.table(INBOUND_IDS), 0.5)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    t.on_local_position(mav.local_position_ned_encode(1500, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)
                        .pack(mav)[10:-2], 4.0)
    snap = t.snapshot(0.75)
    fields = {f.name: getattr(snap, f.name) for f in dataclasses.fields(VehicleTelemetry)}
    ordinary = VehicleTelemetry(**fields)
    assert snap == ordinary and repr(snap) == repr(ordinary)
    assert type(snap) is VehicleTelemetry and snap.link_quality == 0.75
    assert snap.stamp_s == 1.5 and snap.received_s == 4.0
    assert np.allclose(snap.position, (2.0, 1.0, 3.0))
    assert np.allclose(snap.velocity, (0.2, 0.1, 0.3))
    assert dataclasses.replace(snap, mode="HOLD").mode == "HOLD"
