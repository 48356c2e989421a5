"""The simulator's fast MAVLink framing (sim.mavlink.fastframe, codec fast paths) against
pymavlink, byte for byte: every message of the dialect with random field values (zeros often, so
MAVLink 2's trailing-zero truncation is exercised), and decoding of what pymavlink packs."""

from __future__ import annotations

import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc_slow

from links.mavlink.signing import SigningKey
from sim.mavlink.codec import DatagramParser, VehicleEncoder
from sim.mavlink.fastframe import decode_unsigned, frame_v2, payload_of, x25crc
from sim.mavlink.signing import VehicleSigning

CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
    "uint8_t_mavlink_version": (0, 255),
}


def _scalar(ftype: str, rng: random.Random, zeros: float) -> float | int:
    if rng.random() < zeros:
        return 0.0 if ftype in ("float", "double") else 0
    if ftype == "float":
        return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]
    if ftype == "double":
        return rng.uniform(-1e9, 1e9)
    lo, hi = INT_RANGES[ftype]
    return rng.randint(lo, hi)


def random_message(cls: type, rng: random.Random, zeros: float) -> mavlink.MAVLink_message:
    values = []
    for name, ftype, length in zip(cls.fieldnames, cls.fieldtypes,
                                   [cls.array_lengths[cls.ordered_fieldnames.index(f)]
                                    for f in cls.fieldnames], strict=True):
        del name
        if ftype == "char":
            size = max(length, 1)
            n = 0 if rng.random() < zeros else rng.randint(1, size)
            values.append(bytes(rng.randint(33, 126) for _ in range(n)))
        elif length:
            values.append([_scalar(ftype, rng, zeros) for _ in range(length)])
        else:
            values.append(_scalar(ftype, rng, zeros))
    return cls(*values)


def test_crc_matches_pymavlink() -> None:
    rng = random.Random(1)
    for n in (0, 1, 2, 9, 40, 280):
        for _ in range(20):
            data = bytes(rng.randint(0, 255) for _ in range(n))
            assert x25crc(data) == x25crc_slow(data).crc


@pytest.mark.parametrize("zeros", [0.0, 0.5, 1.0])
def test_every_message_frames_like_pymavlink(zeros: float) -> None:
    rng = random.Random(int(zeros * 10) + 7)
    for cls in CLASSES:
        for _ in range(3):
            sysid, compid, seq = rng.randint(1, 254), rng.randint(0, 255), rng.randint(0, 255)
            msg = random_message(cls, rng, zeros)
            mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            mav.seq = seq
            want = bytes(msg.pack(mav))
            enc = VehicleEncoder(sysid, compid)
            enc._mav.seq = seq
            got = enc.encode(msg)
            assert got == want, cls.msgname
            payload = payload_of(msg)
            assert len(payload) == cls.unpacker.size
            assert frame_v2(cls.id, cls.crc_extra, payload, seq, sysid, compid) == want


def test_encoder_sequence_and_signing_fall_back_to_pymavlink() -> None:
    rng = random.Random(3)
    key = SigningKey(bytes(range(32)), "test")
    fast = VehicleEncoder(7, signing=VehicleSigning(None, wall_clock=lambda: 1.7e9))
    slow = VehicleEncoder(7, signing=VehicleSigning(None, wall_clock=lambda: 1.7e9), fast=False)
    for k in range(600):
        msg = random_message(CLASSES[k % len(CLASSES)], rng, 0.3)
        if k == 300:  # a key arrives: both sign (pymavlink's signer), sequence goes on
            for enc in (fast, slow):
                assert enc.signing is not None
                enc.signing.set_key(key, timestamp=5)
        a, b = fast.encode(msg), slow.encode(msg)
        if k < 300:
            assert a == b
        else:
            assert a == b and a[2] & 1


def test_encode_payload_signed_is_pymavlink_signed() -> None:
    rng = random.Random(4)
    key = SigningKey(bytes(range(1, 33)), "test")
    a = VehicleEncoder(3, signing=VehicleSigning(key, wall_clock=lambda: 1.7e9))
    b = VehicleEncoder(3, signing=VehicleSigning(key, wall_clock=lambda: 1.7e9), fast=False)
    for cls in CLASSES[:80]:
        msg = random_message(cls, rng, 0.3)
        got = a.encode_payload(cls.id, cls.crc_extra, payload_of(msg))
        assert got == b.encode(msg), cls.msgname


def _same(fast: mavlink.MAVLink_message, slow: mavlink.MAVLink_message) -> None:
    assert type(fast) is type(slow)
    assert fast.to_dict() == slow.to_dict()
    assert fast.get_msgbuf() == slow.get_msgbuf()
    assert fast.get_payload() == slow.get_payload()
    assert fast.get_crc() == slow.get_crc()
    h1, h2 = fast.get_header(), slow.get_header()
    assert vars(h1) == vars(h2)
    assert fast.get_signed() == slow.get_signed() is False
    for name in slow.get_fieldnames():
        assert type(getattr(fast, name)) is type(getattr(slow, name))


def _pymavlink_parse(data: bytes) -> list[mavlink.MAVLink_message]:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
    mav.robust_parsing = True
    return mav.parse_buffer(data) or []


@pytest.mark.parametrize("zeros", [0.0, 0.5, 1.0])
def test_decoder_matches_pymavlink(zeros: float) -> None:
    rng = random.Random(11 + int(zeros * 10))
    for cls in CLASSES:
        for _ in range(3):
            mav = mavlink.MAVLink(None, srcSystem=rng.randint(1, 255),
                                  srcComponent=rng.randint(0, 255))
            mav.seq = rng.randint(0, 255)
            frame = bytes(random_message(cls, rng, zeros).pack(mav))
            got = decode_unsigned(frame)
            want = _pymavlink_parse(frame)
            assert got is not None and len(got) == len(want) == 1, cls.msgname
            _same(got[0], want[0])


def test_decoder_several_frames_per_datagram() -> None:
    rng = random.Random(5)
    for _ in range(50):
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        data = b"".join(bytes(random_message(rng.choice(CLASSES), rng, 0.3).pack(mav))
                        for _ in range(rng.randint(1, 8)))
        got, want = decode_unsigned(data), _pymavlink_parse(data)
        assert got is not None and len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            _same(a, b)


def test_decoder_refuses_what_pymavlink_must_judge() -> None:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    good = bytes(mav.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav))
    bad_crc = good[:-1] + bytes([good[-1] ^ 1])
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")
    signed_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signed_mav.signing.secret_key = bytes(32)
    signed_mav.signing.sign_outgoing = True
    signed = bytes(signed_mav.heartbeat_encode(1, 2, 3, 4, 5).pack(signed_mav))
    v1 = bytes(mavlink.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(
        mavlink.MAVLink(None), force_mavlink1=True))
    for data in (bad_crc, bytes(unknown), signed, v1, good[:-3], good + b"\x00", b"\x01" + good,
                 b"", good + bad_crc):
        assert decode_unsigned(data) is None
        fast, slow = DatagramParser(), DatagramParser(fast=False)
        got, want = fast.feed(data), slow.feed(data)
        assert [m.to_dict() for m in got] == [m.to_dict() for m in want]
        assert vars(fast.counters) == vars(slow.counters)
