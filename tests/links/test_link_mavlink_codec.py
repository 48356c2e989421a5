"""MAVLink link, codec side: framing and CRC, payload decoders, NED/ENU, tlog, options.

No sockets here; the link over real UDP/TCP/serial is in test_link_mavlink_link.py.
"""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavlink import MavlinkLink, framing, register
from links.mavlink.autopilots import PX4, ArduPilotCopter, px4_custom_mode, strategy_for
from links.mavlink.coordinates import LocalFrame, enu_to_ned, ned_to_enu, ned_to_enu_xyz
from links.mavlink.framing import FrameParser
from links.mavlink.messages import VELOCITY_ONLY_MASK, Encoder, Inbound, crc_extras
from links.mavlink.options import MavlinkOptions, parse_endpoint
from links.mavlink.telemetry import INBOUND_IDS, RateMeter
from links.mavlink.tlog import TlogWriter
from links.registry import LinkRegistry, LinkTarget

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def packer(sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def pack(mav: mavlink.MAVLink, msg, v1: bool = False) -> bytes:
    buf = bytes(msg.pack(mav, force_mavlink1=v1))
    mav.seq = (mav.seq + 1) % 256
    return buf


def sample_messages(mav: mavlink.MAVLink) -> list:
    return [
        mav.heartbeat_encode(2, 12, 129, px4_custom_mode(4, 3), 4, 3),
        mav.local_position_ned_encode(1234, 1.5, -2.25, -3.0, 0.1, 0.2, -0.3),
        mav.sys_status_encode(1, 2, 3, 500, 12150, -1, 87, 0, 0, 0, 0, 0, 0),
        mav.attitude_encode(99, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03),
        mav.extended_sys_state_encode(0, 2),
        mav.command_ack_encode(400, 0, 0, 0, 255, 190),
        mav.statustext_encode(6, b"hello from the sky"),
        mav.battery_status_encode(0, 0, 0, 2500, [4100, 4050, 4000] + [65535] * 7, -1, -1, -1, 64),
    ]


def parser() -> FrameParser:
    return FrameParser(crc_extras())


# ---- CRC ---------------------------------------------------------------------------------------


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
@settings(max_examples=200, deadline=None)
def test_crc_fallback_matches_pymavlink(data: bytes, init: int) -> None:
    slow = mavlink._x25crc_slow()
    slow.crc = init
    slow.accumulate(data)
    assert framing._mcrf4xx_binascii(data, init) == slow.crc
    assert framing.mcrf4xx(data, init) == slow.crc


def test_crc_check_value() -> None:
    assert framing.mcrf4xx(b"123456789", 0xFFFF) == 0x6F91  # CRC-16/MCRF4XX check value


# ---- framing -----------------------------------------------------------------------------------


@pytest.mark.parametrize("v1", [False, True])
def test_frames_match_pymavlink(v1: bool) -> None:
    mav = packer(7, 1)
    msgs = sample_messages(mav)
    blob = b"".join(pack(mav, m, v1) for m in msgs)
    frames = parser().feed_datagram(blob)
    assert [f[0] for f in frames] == [m.get_msgId() for m in msgs]
    ref = packer()
    ref.robust_parsing = True
    decoded = ref.parse_buffer(blob)
    for f, m in zip(frames, decoded, strict=True):
        msgid, sysid, compid, seq, payload, raw = f
        assert msgid == m.get_msgId()
        assert (sysid, compid, seq) == (7, 1, m.get_seq())
        assert bytes(raw) == bytes(m.get_msgbuf())
        # (pymavlink's own get_payload() slices MAVLink 2 frames at 6, a quirk; use the header)
        assert bytes(payload) == bytes(raw[6 if v1 else 10 : -2])


def test_garbage_prefix_cannot_corrupt_next_datagram() -> None:
    mav = packer()
    good = pack(mav, mav.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0, 0, 0))
    # A start marker claiming 200 payload bytes: pymavlink would wait for them and eat `good`.
    evil = b"\xfd\xc8\x00\x00\x00\x01\x01\x20\x00\x00" + bytes(20)
    ref = packer()
    ref.robust_parsing = True
    assert ref.parse_buffer(evil) is None
    assert ref.parse_buffer(good) is None  # pymavlink's stream state swallowed the good frame

    p = parser()
    assert p.feed_datagram(evil) == []
    frames = p.feed_datagram(good)
    assert [f[0] for f in frames] == [mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
    assert p.counters.bad_frames == 1 and p.counters.truncated >= 1


def test_resync_inside_one_datagram() -> None:
    mav = packer()
    good = pack(mav, mav.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0, 0, 0))
    flipped = bytearray(good)
    flipped[15] ^= 0x10
    junk = bytes([0x00, 0x13, 0xFE, 0x05, 0xFD, 0x01])  # stray start markers
    p = parser()
    frames = p.feed_datagram(junk + bytes(flipped) + good + b"\xfd\x1c")
    assert len(frames) == 1 and bytes(frames[0][5]) == good
    c = p.counters
    assert c.bad_crc == 1  # the flipped frame (its span includes the junk before it)
    assert c.bad_frames == 1  # the truncated tail after the good frame
    assert c.frames == 1


def test_bit_flips_never_yield_a_frame() -> None:
    mav = packer()
    good = pack(mav, mav.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0.5, 0.5, 0.5))
    p = parser()
    rng = random.Random(1)
    for _ in range(2000):
        bad = bytearray(good)
        bad[rng.randrange(1, len(bad))] ^= 1 << rng.randrange(8)
        for f in p.feed_datagram(bytes(bad)):
            # A flip in the header can change sysid/compid/seq only if CRC still matches:
            # impossible for a single-bit error (CRC-16 detects all of them).
            pytest.fail(f"bit flip produced frame {f}")
    assert p.counters.bad_crc + p.counters.bad_frames == 2000


@given(st.binary(max_size=600))
@settings(max_examples=400, deadline=None)
def test_random_bytes_never_raise(data: bytes) -> None:
    p = parser()
    for f in p.feed_datagram(data):
        assert f[0] in mavlink.mavlink_map
    s = parser()
    for k in range(0, len(data), 7):
        s.feed_stream(data[k : k + 7])


def test_stream_reassembles_split_frames() -> None:
    mav = packer()
    blob = b"".join(pack(mav, m) for m in sample_messages(mav))
    p = parser()
    got = []
    for k in range(len(blob)):
        got += p.feed_stream(blob[k : k + 1])
    assert [f[0] for f in got] == [m.get_msgId() for m in sample_messages(packer())]
    assert p.counters.bad_crc == 0 and p.counters.bad_frames == 0


def test_stream_resyncs_after_garbage() -> None:
    mav = packer()
    good = pack(mav, mav.heartbeat_encode(2, 12, 0, 0, 3, 3))
    p = parser()
    frames = p.feed_stream(b"\xfd\xff\x00garbage" + good[:5])
    frames += p.feed_stream(good[5:] + good)
    # The fake header claims 255 bytes; once they are there, its CRC fails and the scan restarts.
    frames += p.feed_stream(bytes(300) + good)
    assert len(frames) >= 2
    assert all(bytes(f[5]) == good for f in frames)


def test_unknown_msgid_skipped_whole() -> None:
    mav = packer()
    good = pack(mav, mav.heartbeat_encode(2, 12, 0, 0, 3, 3))
    unknown = bytearray(good)
    unknown[7:10] = (0xAB, 0xCD, 0x0F)  # msgid nobody defines
    p = parser()
    frames = p.feed_datagram(bytes(unknown) + good)
    assert [bytes(f[5]) for f in frames] == [good]
    assert p.counters.unknown_msgid == 1 and p.counters.bad_frames == 1


def test_signed_frame_accepted_unverified() -> None:
    mav = packer()
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 0
    signed = pack(mav, mav.heartbeat_encode(2, 12, 0, 0, 3, 3))
    assert signed[2] & 0x01
    p = parser()
    frames = p.feed_datagram(signed)
    assert len(frames) == 1 and bytes(frames[0][5]) == signed
    assert p.counters.signed_unverified == 1


# ---- payload decoders --------------------------------------------------------------------------


@pytest.mark.parametrize("v1", [False, True])
def test_inbound_decoders_agree_with_pymavlink(v1: bool) -> None:
    mav = packer()
    table = Inbound.table(INBOUND_IDS)
    ref = packer()
    for msg in sample_messages(mav):
        if msg.get_msgId() not in table:
            continue
        frame = parser().feed_datagram(pack(mav, msg, v1))[0]
        values = table[msg.get_msgId()].decode(frame[4])
        expected = ref.decode(bytearray(frame[5]))
        for name, slot in table[msg.get_msgId()].slots.items():
            want = getattr(expected, name)
            got = values[slot]
            if isinstance(want, list):
                got = list(values[slot : slot + len(want)])
            if isinstance(want, (bytes, str)):
                got = got.rstrip(b"\0")
                want = want.encode() if isinstance(want, str) else want
            assert got == pytest.approx(want), name


def test_local_position_wire_order() -> None:
    # TelemetryState.on_local_position unpacks positionally; pin the order it assumes.
    assert mavlink.MAVLink_local_position_ned_message.ordered_fieldnames == [
        "time_boot_ms",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
    ]


def test_encoder_velocity_setpoint_fields() -> None:
    enc = Encoder(255, 190)
    raw = enc.velocity_setpoint(1000, 3, 1, 1.0, -2.0, 0.5)
    msg = packer().decode(bytearray(raw))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.target_system, msg.target_component) == (3, 1)
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert msg.type_mask == VELOCITY_ONLY_MASK == 3527
    assert (msg.vx, msg.vy, msg.vz) == (1.0, -2.0, 0.5)
    assert msg.get_srcSystem() == 255 and msg.get_srcComponent() == 190
    hb = packer().decode(bytearray(enc.heartbeat()))
    assert hb.type == mavlink.MAV_TYPE_GCS and hb.get_seq() == 1


# ---- frames ------------------------------------------------------------------------------------


def test_ned_enu_axes() -> None:
    assert ned_to_enu_xyz(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    v = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    assert np.array_equal(ned_to_enu(v), [[2.0, 1.0, -3.0], [5.0, -4.0, 6.0]])
    assert np.array_equal(enu_to_ned(ned_to_enu(v)), v)
    f = LocalFrame(np.array([10.0, 20.0, 0.5]))
    # 1 m north, 2 m east, 3 m up (down = -3) of an origin at (10, 20, 0.5) ENU:
    assert np.allclose(f.position_to_world(1.0, 2.0, -3.0), [12.0, 21.0, 3.5])
    assert np.allclose(f.position_to_local(f.position_to_world(1.0, 2.0, -3.0)), (1, 2, -3))
    assert f.velocity_to_local(np.array([1.0, 2.0, 3.0])) == (2.0, 1.0, -3.0)
    with pytest.raises(ValueError):
        LocalFrame(np.array([np.nan, 0, 0]))


# ---- strategies --------------------------------------------------------------------------------


def test_mode_names() -> None:
    px4 = strategy_for(mavlink.MAV_AUTOPILOT_PX4)
    assert isinstance(px4, PX4)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert px4.mode_name(custom, px4_custom_mode(6)) == "OFFBOARD"
    assert px4.mode_name(custom, px4_custom_mode(4, 3)) == "HOLD"
    assert px4.mode_name(custom, px4_custom_mode(4, 6)) == "LAND"
    assert px4.mode_name(custom, px4_custom_mode(4, 2)) == "TAKEOFF"
    assert px4.mode_name(custom, px4_custom_mode(3)) == "POSCTL"
    ap = strategy_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert isinstance(ap, ArduPilotCopter)
    assert ap.mode_name(custom, 4) == "GUIDED"
    assert ap.mode_name(custom, 9) == "LAND"
    assert ap.mode_name(custom, 200) == "AP_MODE_200"
    assert strategy_for(0).name == "unknown"


# ---- rate meter --------------------------------------------------------------------------------


def test_rate_meter() -> None:
    m = RateMeter()
    assert m.rate(0.0) is None
    t = 100.0
    while t < 103.0:
        m.add(t)
        t += 0.02  # 50 Hz
    assert m.rate(103.0) == pytest.approx(50.0, rel=0.05)
    assert m.rate(103.6) == pytest.approx(25.0, rel=0.1)  # window half past the last sample
    assert m.rate(105.0) == 0.0


# ---- tlog --------------------------------------------------------------------------------------


def test_tlog_readable_by_mavlogdump(tmp_path: Path) -> None:
    mav = packer(3, 1)
    path = tmp_path / "t.tlog"
    stamps = iter(1_700_000_000.0 + k * 0.01 for k in range(100))
    with TlogWriter(path, wall_clock=lambda: next(stamps)) as w:
        for m in sample_messages(mav):
            w.write(pack(mav, m))
    out = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), "--show-types", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    for name in ("HEARTBEAT", "LOCAL_POSITION_NED", "SYS_STATUS", "STATUSTEXT"):
        assert name in out


# ---- options and URIs ----------------------------------------------------------------------------


def test_endpoints() -> None:
    assert parse_endpoint("udpin://0.0.0.0:14550").port == 14550
    e = parse_endpoint("serial:///dev/ttyACM0?baud=921600")
    assert (e.path, e.baud) == ("/dev/ttyACM0", 921600)
    assert parse_endpoint("tcp://localhost:5760").host == "localhost"
    for bad in (
        "udpin://:14550",
        "tcp://host",
        "udpout://h:0",
        "serial://",
        "serial:///x?baud=z",
        "serial:///x?speed=3",
        "udpin://h:99999",
        "udp://h:1",
    ):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


def test_options_validation() -> None:
    with pytest.raises(ValueError, match="control_rate_hz"):
        MavlinkOptions(control_rate_hz=2)
    with pytest.raises(ValueError, match="unknown MAVLink link option"):
        MavlinkOptions.from_options({"los_timeout_s": 1})
    with pytest.raises(ValueError, match="gcs_system_id"):
        MavlinkOptions(gcs_system_id=0)
    with pytest.raises(ValueError, match="tlog"):
        MavlinkOptions(tlog=object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="option clock"):
        MavlinkOptions(clock=lambda: 0.0)  # type: ignore[arg-type]
    # One name for the link-loss timeout in both links: the old MAVLink spelling is gone.
    with pytest.raises(ValueError, match=r"unknown MAVLink link option.*link_loss_timeout_s"):
        MavlinkOptions.from_options({"link_loss_timeout_s": 1.0})
    assert MavlinkOptions.from_options({"loss_timeout_s": 1.5}).loss_timeout_s == 1.5


def test_registry_factory() -> None:
    reg = LinkRegistry()
    register(reg)
    assert set(reg.factories) == {"udpin", "udpout", "tcp", "serial"}
    link = reg.open("udpin://127.0.0.1:0", [LinkTarget("a", 1)], loss_timeout_s=0.5)
    assert isinstance(link, MavlinkLink) and link.options.loss_timeout_s == 0.5
    with pytest.raises(ValueError, match="system_id"):
        reg.open("udpin://127.0.0.1:0", [LinkTarget("a")])
    with pytest.raises(ValueError, match="share system id"):
        reg.open("udpin://127.0.0.1:0", [LinkTarget("a", 1), LinkTarget("b", 1)])
