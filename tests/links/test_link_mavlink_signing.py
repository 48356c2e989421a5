"""MAVLink 2 signing in the link: the rules of links.mavlink.signing, the link core's ownership
with and without a key, key files, the URI option, and 20,000 fuzzed and forged frames.

No sockets here (the link against the simulator is test_link_mavlink_signing_sim.py): frames are
packed by pymavlink (signed by its own signer where a vehicle would sign) and fed to the code at
made-up times; the wall clock of the signing state is injected.
"""

from __future__ import annotations

import os
import pickle
import stat
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bench.bench_signing import attack_stream, run_attack, verdict
from gcs.cli.commands.missions import keys_beside, load_mission_file
from gcs.cli.main import main as gcs_main
from gcs.mission import parse_mission
from links.base import LinkEvent, LinkTarget
from links.mavlink import open_mavlink_link
from links.mavlink.core import LinkCore, LinkNotice, Transmit
from links.mavlink.framing import FrameParser, mcrf4xx
from links.mavlink.messages import crc_extras
from links.mavlink.options import MavlinkOptions, parse_endpoint
from links.mavlink.signing import (
    BAD_SIGNATURE,
    REPLAYED,
    STALE,
    UNSIGNED,
    KeyFileError,
    SigningKey,
    SigningState,
    load_key_file,
    sign_frame,
    strip_signature,
    timestamp_at,
    write_key_file,
)
from links.mavlink.tlog import TlogWriter

WALL = 1_700_000_000.0  # Unix s: the injected wall clock
NOW_TS = timestamp_at(WALL)
MINUTE = 6_000_000
YEAR = 365 * 24 * 3600 * 100_000
HOME = ("10.0.0.1", 14540)
ELSEWHERE = ("10.0.0.2", 14541)
EXTRAS = crc_extras()


class Vehicle:
    """Packs what one autopilot sends; signed by pymavlink when it has a key."""

    def __init__(
        self, sysid: int = 1, key: SigningKey | None = None, ts: int = NOW_TS, link_id: int = 0
    ) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        if key is not None:
            self.mav.signing.secret_key = key.secret
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = ts

    def pack(self, msg) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(2, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3))

    def position(self, ned=(1.0, 2.0, -3.0)) -> bytes:
        return self.pack(self.mav.local_position_ned_encode(0, *ned, 0.0, 0.0, 0.0))


def state(key: SigningKey, wall: float = WALL) -> SigningState:
    return SigningState(key, wall_clock=lambda: wall)


def verify(s: SigningState, frame: bytes) -> str | None:
    msgid, sysid, compid, _seq, _payload, raw = FrameParser(EXTRAS).feed_datagram(frame)[0]
    return s.verify(raw, msgid, sysid, compid)


def forge(frame: bytes, ts: int, sig: bytes = b"\x00" * 6) -> bytes:
    """A signed frame's timestamp and signature replaced (the CRC does not cover them)."""
    return frame[:-12] + ts.to_bytes(6, "little") + sig


# ---- the rules -------------------------------------------------------------------------------


def test_signatures_agree_with_pymavlink() -> None:
    key = SigningKey.generate()
    theirs = Vehicle(1, key).heartbeat()  # pymavlink's signer
    assert verify(state(key), theirs) is None
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    plain = bytes(mav.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(mav))
    ours = sign_frame(plain, key.secret, 3, NOW_TS, EXTRAS[0], mcrf4xx)
    reader = mavlink.MAVLink(None)
    reader.signing.secret_key = key.secret
    (msg,) = reader.parse_buffer(ours)
    assert msg.get_signed() and msg.get_link_id() == 3 and reader.signing.goodsig_count == 1
    # And pymavlink refuses it under another key: the signature covers the key.
    other = mavlink.MAVLink(None)
    other.signing.secret_key = SigningKey.generate().secret
    other.robust_parsing = True
    assert isinstance(other.parse_buffer(ours)[0], mavlink.MAVLink_bad_data)


def test_forged_frames_are_refused_and_change_nothing() -> None:
    key = SigningKey.generate()
    s = state(key)
    genuine = Vehicle(1, key).position()
    forgeries = [
        Vehicle(1, SigningKey.generate()).position(),  # another key
        forge(genuine, NOW_TS + 5),  # the timestamp moved on, the signature kept
        genuine[:-1] + bytes([genuine[-1] ^ 1]),  # one bit of the signature
    ]
    for f in forgeries:
        assert verify(s, f) == BAD_SIGNATURE
    assert s.streams == 0 and s.local_timestamp() == NOW_TS
    assert verify(s, genuine) is None and s.streams == 1


def test_far_future_forgery_does_not_lock_out_the_genuine_stream() -> None:
    """pymavlink 2.4's check_signature records a new stream's timestamp before checking the
    signature, so this forged frame would lock the genuine stream out for years."""
    key = SigningKey.generate()
    s = state(key)
    v = Vehicle(1, key)
    first = v.heartbeat()
    # Before the stream exists, and after: a forged frame 10 years ahead, same stream.
    assert verify(s, forge(first, NOW_TS + 10 * YEAR)) == BAD_SIGNATURE
    assert verify(s, first) is None
    assert verify(s, forge(v.position(), NOW_TS + 10 * YEAR)) == BAD_SIGNATURE
    assert all(verify(s, v.position()) is None for _ in range(5))
    # Our own next timestamp was not dragged into the future either.
    assert s.next_timestamp() < NOW_TS + MINUTE


def test_replays_are_refused() -> None:
    key = SigningKey.generate()
    s = state(key)
    v = Vehicle(1, key)
    frames = [v.position() for _ in range(3)]
    assert [verify(s, f) for f in frames] == [None, None, None]
    assert verify(s, frames[2]) == REPLAYED  # the newest, again
    assert verify(s, frames[0]) == REPLAYED  # an older one
    # Another stream (link id) of the same vehicle has a window of its own.
    assert verify(s, Vehicle(1, key, ts=NOW_TS - 100, link_id=1).position()) is None


def test_new_stream_must_not_be_more_than_a_minute_old() -> None:
    key = SigningKey.generate()
    s = state(key)
    assert verify(s, Vehicle(1, key, ts=NOW_TS - 2 * MINUTE).heartbeat()) == STALE
    assert verify(s, Vehicle(2, key, ts=NOW_TS - MINUTE // 2).heartbeat()) is None
    # Ahead of our time is accepted (only a key holder can sign it), and becomes our time.
    assert verify(s, Vehicle(3, key, ts=NOW_TS + 10 * MINUTE).heartbeat()) is None
    assert verify(s, Vehicle(4, key, ts=NOW_TS + 8 * MINUTE).heartbeat()) == STALE
    assert s.next_timestamp() >= NOW_TS + 10 * MINUTE


def test_unsigned_frames_are_refused_but_radio_status() -> None:
    s = state(SigningKey.generate())
    v = Vehicle(1)
    assert verify(s, v.heartbeat()) == UNSIGNED
    v1 = v.mav.heartbeat_encode(2, 12, 0, 0, 4, 3).pack(v.mav, force_mavlink1=True)
    assert verify(s, bytes(v1)) == UNSIGNED
    radio = v.pack(v.mav.radio_status_encode(200, 190, 80, 20, 10, 0, 0))
    assert verify(s, radio) is None


def test_outgoing_timestamps_never_repeat_nor_go_back() -> None:
    wall = [WALL]
    s = SigningState(SigningKey.generate(), wall_clock=lambda: wall[0])
    stamps = [s.next_timestamp() for _ in range(1000)]
    assert stamps[0] == NOW_TS and np.all(np.diff(stamps) == 1)  # a burst: +1 each
    wall[0] -= 3600.0  # the wall clock steps back an hour
    later = s.next_timestamp()
    wall[0] += 7200.0
    assert later == stamps[-1] + 1 and s.next_timestamp() == timestamp_at(wall[0])


# ---- keys ------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602])
def test_key_file_open_to_group_or_others_is_refused(tmp_path: Path, mode: int) -> None:
    path = write_key_file(tmp_path / "k.key", SigningKey.generate())
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=rf"mode 0{mode:o}.*chmod 600") as e:
        load_key_file(path)
    assert "\n" not in str(e.value)


def test_key_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    key = SigningKey.generate()
    path = write_key_file(tmp_path / "swarm.key", key)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key_file(path) == key
    with pytest.raises(KeyFileError, match="exists"):
        write_key_file(path, SigningKey.generate())
    other = SigningKey.generate()
    write_key_file(path, other, force=True)
    assert load_key_file(path) == other and stat.S_IMODE(path.stat().st_mode) == 0o600
    monkeypatch.setenv("HOME", str(tmp_path))
    assert load_key_file("~/swarm.key") == other
    raw = tmp_path / "raw.key"  # 32 raw bytes are a key file too
    raw.write_bytes(key.secret)
    raw.chmod(0o600)
    assert load_key_file(raw) == key
    for name, content, message in (
        ("short.key", b"abc", "expected 32 raw bytes or 64 hex digits"),
        ("zero.key", bytes(32), "all zeros"),
        ("big.key", b"0" * 1000, "too large"),
    ):
        p = tmp_path / name
        p.write_bytes(content)
        p.chmod(0o600)
        with pytest.raises(KeyFileError, match=message):
            load_key_file(p)
    with pytest.raises(KeyFileError, match="no such key file"):
        load_key_file(tmp_path / "missing.key")
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_key_file(tmp_path)


def test_a_key_never_shows_its_secret() -> None:
    key = SigningKey.generate("keys/swarm.key")
    hex_secret = key.secret.hex()
    s = SigningState(key)
    for text in (repr(key), str(key), repr(s), repr(MavlinkOptions(signing_key=key))):
        assert hex_secret not in text and key.secret.hex()[:12] not in text
        assert key.fingerprint in text
    with pytest.raises(TypeError, match="not pickled"):
        pickle.dumps(key)


def test_logs_get_frames_without_signatures() -> None:
    key = SigningKey.generate()
    signed = Vehicle(1, key).position((4.0, 5.0, -6.0))
    plain = strip_signature(signed, EXTRAS[32], mcrf4xx)
    assert len(plain) == len(signed) - 13 and not plain[2] & 1
    (msg,) = mavlink.MAVLink(None).parse_buffer(plain)
    assert (msg.x, msg.y, msg.z) == (4.0, 5.0, -6.0) and not msg.get_signed()


# ---- the link core ---------------------------------------------------------------------------


def make_core(key: SigningKey | None, **options) -> LinkCore:
    opts = MavlinkOptions(signing_key=key, **options)
    signing = state(key) if key is not None else None
    return LinkCore([LinkTarget("a", 1)], opts, uri="test", signing=signing)


def drain(core: LinkCore) -> tuple[list[Transmit], list[LinkNotice]]:
    tx, notices = [], []
    for item in core.take():
        if isinstance(item, Transmit):
            tx.append(item)
            core.transmitted(item, True)
        elif isinstance(item, LinkNotice):
            notices.append(item)
    return tx, notices


def test_the_core_signs_everything_it_sends() -> None:
    key = SigningKey.generate()
    core = make_core(key)
    v = Vehicle(1, key)
    core.start(0.0)
    core.receive_datagram(v.heartbeat() + v.position(), HOME, 0.1)
    core.set_velocity("a", [0.1, 0.0, 0.0], 0.2)
    core.tick(1.5)
    tx, _ = drain(core)
    kinds = {t.kind.value for t in tx}
    assert kinds == {"heartbeat", "command", "setpoint"}
    vehicle_side = state(key)
    assert all(verify(vehicle_side, t.data) is None for t in tx)
    assert all(t.addrs == (HOME,) for t in tx if t.kind.value != "heartbeat")


def test_impostor_speaking_first_gets_nothing_and_is_reported_with_signing() -> None:
    key = SigningKey.generate()
    core = make_core(key)
    core.emit_snapshots = True
    core.start(0.0)
    impostor, forger, genuine = Vehicle(1), Vehicle(1, SigningKey.generate()), Vehicle(1, key)
    for t in (0.1, 0.2, 0.3):  # the impostors speak first, over and over
        core.receive_datagram(impostor.heartbeat() + impostor.position((9, 9, -9)), ELSEWHERE, t)
        core.receive_datagram(forger.heartbeat() + forger.position((9, 9, -9)), ELSEWHERE, t)
    assert core.vehicle("a").owner_addr is None and core.snapshot("a", 0.3) is None
    core.set_velocity("a", [0.5, 0.0, 0.0], 0.35)
    tx, notices = drain(core)
    assert not [t for t in tx if t.kind.value != "heartbeat"]  # nothing to send anyone yet
    details = [n.detail for n in notices if n.event is LinkEvent.DUPLICATE_ID]
    assert len(details) == 2  # once per (address, reason), not once per frame
    assert any("unsigned" in d for d in details) and any("wrong signature" in d for d in details)
    core.receive_datagram(genuine.heartbeat() + genuine.position(), HOME, 0.5)
    core.set_velocity("a", [0.5, 0.0, 0.0], 0.6)
    tx, notices = drain(core)
    assert [n.event for n in notices] == [LinkEvent.VEHICLE_SEEN]
    assert core.vehicle("a").owner_addr == HOME
    assert np.allclose(core.snapshot("a", 0.6).position, [2.0, 1.0, 3.0])
    setpoints = [t for t in tx if t.kind.value == "setpoint"]
    assert setpoints and all(t.addrs == (HOME,) for t in setpoints)
    c = core.counters().extra
    assert (c["unsigned_refused"], c["bad_signature"], c["signed_ok"]) == (6, 6, 2)


def test_impostor_speaking_first_without_signing_is_only_detected() -> None:
    """Without a key, the first source wins and the genuine vehicle is reported as the
    duplicate: a detection, not a protection (what signing is for)."""
    core = make_core(None)
    core.start(0.0)
    core.receive_datagram(Vehicle(1).heartbeat(), ELSEWHERE, 0.1)
    core.receive_datagram(Vehicle(1).heartbeat(), HOME, 0.2)
    _, notices = drain(core)
    assert [n.event for n in notices] == [LinkEvent.VEHICLE_SEEN, LinkEvent.DUPLICATE_ID]
    assert core.vehicle("a").owner_addr == ELSEWHERE


def test_ownership_with_signing_moves_only_to_a_signer_after_silence() -> None:
    key = SigningKey.generate()
    core = make_core(key, loss_timeout_s=1.0, owner_rebind_s=3.0)
    core.start(0.0)
    genuine = Vehicle(1, key)
    core.receive_datagram(genuine.heartbeat(), HOME, 0.0)
    # A key holder elsewhere while the owner is alive: refused and reported, validly signed.
    core.receive_datagram(Vehicle(1, key, link_id=2).heartbeat(), ELSEWHERE, 0.5)
    _, notices = drain(core)
    assert "validly signed" in notices[-1].detail and notices[-1].event is LinkEvent.DUPLICATE_ID
    for t in np.arange(0.6, 3.6, 0.1):
        core.tick(float(t))
    core.receive_datagram(Vehicle(1).heartbeat(), ELSEWHERE, 3.5)  # lost, but unsigned: no
    core.receive_datagram(genuine.heartbeat(), ELSEWHERE, 3.6)  # lost and signed: it moved
    _, notices = drain(core)
    assert [n.event for n in notices] == [
        LinkEvent.VEHICLE_LOST,
        LinkEvent.DUPLICATE_ID,
        LinkEvent.VEHICLE_BACK,
    ]
    assert "a new source" in notices[-1].detail and core.vehicle("a").owner_addr == ELSEWHERE
    assert core.counters().extra["owner_changed"] == 1


def test_tlog_gets_no_signatures_and_no_setup_signing(tmp_path: Path) -> None:
    key = SigningKey.generate()
    path = tmp_path / "run.tlog"
    tlog = TlogWriter(path)
    core = make_core(key, tlog=tlog)
    core.start(0.0)
    v = Vehicle(1, key)
    setup = v.pack(v.mav.setup_signing_encode(255, 190, list(key.secret), 5))
    core.receive_datagram(v.heartbeat() + v.position() + setup, HOME, 0.1)
    drain(core)
    tlog.close()
    data = path.read_bytes()
    assert key.secret not in data
    msgs = mavlink.MAVLink(None).parse_buffer(
        b"".join(data[k + 8 : k + 8 + 12 + data[k + 9]] for k in _tlog_offsets(data))
    )
    types = [m.get_type() for m in msgs]
    assert "SETUP_SIGNING" not in types and {"HEARTBEAT", "LOCAL_POSITION_NED"} <= set(types)
    assert not any(m.get_signed() for m in msgs)


def _tlog_offsets(data: bytes) -> list[int]:
    """Where each record of an unsigned-only .tlog starts (8-byte stamp, then a v2 frame)."""
    out, k = [], 0
    while k < len(data):
        out.append(k)
        k += 8 + 12 + data[k + 9]
    return out


# ---- URIs and mission files ------------------------------------------------------------------


def test_signing_uri_option(tmp_path: Path) -> None:
    key = SigningKey.generate()
    path = write_key_file(tmp_path / "swarm.key", key)
    assert parse_endpoint(f"udpin://127.0.0.1:14540?signing={path}").signing == str(path)
    assert parse_endpoint(f"serial:///dev/ttyACM0?baud=115200&signing={path}").signing == str(path)
    for bad, message in (
        ("udpin://127.0.0.1:14540?sign=k", "unknown option"),
        ("udpin://127.0.0.1:14540?signing=", "needs a value"),
        ("udpin://127.0.0.1:14540?signing=a&signing=b", "given 2 times"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_endpoint(bad)
    # A key written into the URI (a mission file) in place of its file's name: refused, unsaid.
    with pytest.raises(ValueError, match="not a key") as e:
        parse_endpoint(f"udpin://127.0.0.1:14540?signing={key.secret.hex()}")
    assert key.secret.hex() not in str(e.value)
    link = open_mavlink_link(f"udpin://127.0.0.1:0?signing={path}", [LinkTarget("a", 1)])
    assert link.options.signing_key == key and link.core.guard.on
    os.chmod(path, 0o644)
    with pytest.raises(ValueError, match="open to group or others") as e:
        open_mavlink_link(f"udpin://127.0.0.1:0?signing={path}", [LinkTarget("a", 1)])
    assert "\n" not in str(e.value) and key.secret.hex() not in str(e.value)


def test_mission_key_paths_are_relative_to_the_mission_file(tmp_path: Path) -> None:
    folder = tmp_path / "field"
    (folder / "keys").mkdir(parents=True)
    write_key_file(folder / "keys" / "swarm.key", SigningKey.generate())
    (folder / "m.yaml").write_text(
        "vehicles:\n"
        "  - {id: a, link: 'udpin://127.0.0.1:14540?signing=keys/swarm.key', system_id: 1}\n"
        "  - {id: b, link: 'udpin://127.0.0.1:14541', system_id: 2}\n"
        "goals: {points: [[2.0, 2.0, 1.0]]}\n"
    )
    mission = load_mission_file(folder / "m.yaml")
    a, b = mission.vehicle_list()
    assert parse_endpoint(a.link).signing == str((folder / "keys" / "swarm.key").absolute())
    assert b.link == "udpin://127.0.0.1:14541"
    grid = parse_mission(
        {
            "vehicles": {"count": 2, "link": "udpin://127.0.0.1:1?signing=k.key"},
            "goals": {"points": [[2.0, 2.0, 1.0]]},
        }
    )
    moved = keys_beside(grid, folder)
    assert all(
        parse_endpoint(v.link).signing == str(folder / "k.key") for v in moved.vehicle_list()
    )


# ---- fuzzed and forged frames (the bench, small) ---------------------------------------------


def test_twenty_thousand_fuzzed_and_forged_frames() -> None:
    key = SigningKey.generate()
    a = attack_stream(20_000, 4, key, timestamp_at(time.time()), seed=7)
    assert a.candidates >= 20_000 and min(a.forged, a.replayed, a.unsigned, a.stale) > 100
    on = run_attack(a, 4, key)
    assert verdict(a, on) == []
    assert on.accepted == a.genuine and on.marker_snapshots == 0
    assert on.counters["replayed"] == a.replayed and on.counters["stale_timestamp"] == a.stale
    # The same bytes without a key: the forgeries get through (so the test above can fail).
    off = run_attack(a, 4, None)
    assert off.marker_snapshots > 0 and verdict(a, off) != []


def test_gcs_keys_create_and_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "swarm.key"
    assert gcs_main(["keys", "create", str(path)]) == 0
    key = load_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert gcs_main(["keys", "create", str(path)]) == 2  # no overwrite without --force
    assert load_key_file(path) == key
    assert gcs_main(["keys", "show", str(path)]) == 0
    path.chmod(0o644)
    assert gcs_main(["keys", "show", str(path)]) == 2
    assert gcs_main(["keys", "create", str(path), "--force"]) == 0
    out, err = capsys.readouterr()
    assert key.fingerprint in out and key.secret.hex() not in out + err
    errors = err.strip().splitlines()
    assert len(errors) == 2 and "exists" in errors[0] and "chmod 600" in errors[1]
    assert load_key_file(path) != key
