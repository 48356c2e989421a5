"""MAVLink 2 signing in the link's ingest: 1,000,000 fuzzed and forged frames with signing on,
and the ingest rate with signing beside the rate without, measured in the same run.

Two parts, both through ``MavlinkLink.datagram_received`` (framing, CRC, signature check,
routing, decoding into ENU snapshots), on bytes made beforehand:

rate    The same telemetry mix as ``bench.bench_link_ingest`` (10 PX4-like vehicles, what is due
        in a 10 ms tick in one datagram), once unsigned into a link without a key and once
        signed (``sign_frame``; the tests check it against pymavlink's signer) into a link
        with the key; interleaved, median of
        ``--repeat``. The ratio is the price of signing.
attack  ``--frames`` frame candidates into a link with the key: genuine signed telemetry, in
        order, mixed with what an attacker on the network or on the path can send:
          forged     a wrong signature (random, far-future timestamp), another key, a tampered
                     payload with its CRC fixed, a genuine frame whose timestamp was moved on;
          replayed   copies of genuine frames already delivered;
          unsigned   frames without a signature;
          stale      validly signed frames of a stream the link never heard, 3 minutes old
                     (a recording of an earlier session);
          fuzz       random bytes, truncations, bit flips of genuine frames (a flip in the
                     signature block passes the CRC, so it is a forgery too);
          strangers  frames of system ids the link does not serve.
        Forged, unsigned and stale frames carry a marker position (z = 77 m) so that one
        accepted would show in the telemetry. Counted: every genuine frame accepted once, the
        rest refused by reason; memory (RSS) at 10 % and at the end. The same stream also goes
        through a link *without* a key, for contrast (there the forgeries are accepted).

    .venv/bin/python -m bench.bench_signing [--frames 1000000] [--vehicles 10] [--repeat 5]

Exit status 0 when nothing forged, replayed, unsigned or stale was accepted, every genuine frame
was, and memory stayed flat (growth under 50 MB after the first 10 %).
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bench.bench_link_ingest import NullTransport, telemetry_datagrams
from links.base import VehicleTelemetry
from links.mavlink.framing import FrameParser, mcrf4xx
from links.mavlink.link import MavlinkLink
from links.mavlink.messages import crc_extras
from links.mavlink.options import MavlinkOptions
from links.mavlink.signing import SigningKey, sign_frame, timestamp_at
from links.registry import LinkTarget

MARKER_Z = 77.0  # m up (ENU): where forged, unsigned and stale frames put the vehicle
YEAR = 365 * 24 * 3600 * 100_000  # timestamp units
Datagram = tuple[bytes, tuple[str, int], int]  # bytes, source address, frame candidates


def signed_telemetry(
    vehicles: int, seconds: float, key: SigningKey, ts0: int, last: dict[int, int] | None = None
) -> list[Datagram]:
    """``bench_link_ingest``'s telemetry, every frame signed: timestamps from ``ts0``, +1 per
    frame of each vehicle (``last``: each vehicle's last timestamp, carried on and updated)."""
    extras = crc_extras()
    parser = FrameParser(extras)
    last = {} if last is None else last
    out: list[Datagram] = []
    for data, addr, n in telemetry_datagrams(vehicles, seconds):
        parts = []
        for msgid, sysid, _comp, _seq, _payload, raw in parser.feed_datagram(data):
            ts = last[sysid] = last.get(sysid, ts0) + 1
            parts.append(sign_frame(raw, key.secret, 0, ts, extras[msgid], mcrf4xx))
        out.append((b"".join(parts), addr, n))
    return out


def _genuine(vehicles: int, key: SigningKey, ts0: int) -> Iterator[Datagram]:
    """Signed telemetry without end, in 10 s chunks."""
    last: dict[int, int] = {}
    while True:
        yield from signed_telemetry(vehicles, 10.0, key, ts0, last)


def _link(vehicles: int, key: SigningKey | None) -> MavlinkLink:
    targets = [LinkTarget(f"v{s}", s) for s in range(1, vehicles + 1)]
    return MavlinkLink(
        "udpin://127.0.0.1:0", targets, MavlinkOptions(signing_key=key), NullTransport()
    )


def feed(
    datagrams: list[Datagram],
    vehicles: int,
    key: SigningKey | None,
    on_state: Callable[[VehicleTelemetry], None] | None = None,
    checkpoint: Callable[[], None] | None = None,
) -> tuple[float, MavlinkLink]:
    """Feed every datagram to a fresh link; returns (seconds, link)."""
    link = _link(vehicles, key)
    link.on_state(on_state or (lambda _s: None))
    receive = link.datagram_received
    tenth = len(datagrams) // 10
    t0 = time.perf_counter()
    for k, (data, addr, _) in enumerate(datagrams):
        receive(data, addr)
        if k == tenth and checkpoint is not None:
            checkpoint()
    return time.perf_counter() - t0, link


# ---- the attack stream --------------------------------------------------------------------


@dataclass
class Attack:
    """The attack stream and what each part of it should come to."""

    datagrams: list[Datagram] = field(default_factory=list)
    candidates: int = 0
    genuine: int = 0  # genuine frames of served vehicles, each to be accepted once
    replayed: int = 0
    unsigned: int = 0
    stale: int = 0
    forged: int = 0  # wrong signatures, including bit flips in a signature block
    fuzz: int = 0  # random bytes, truncations, flips that break the CRC
    strangers: int = 0


class Forger:
    """Makes the attacker's frames for one vehicle (system id ``sysid``)."""

    def __init__(self, sysid: int, key: SigningKey, ts0: int, rng: random.Random) -> None:
        self.rng = rng
        self.key = key
        self.ts0 = ts0
        self.extras = crc_extras()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.other = SigningKey.generate()

    def marker(self) -> bytes:
        """An unsigned LOCAL_POSITION_NED at the marker, packed by pymavlink."""
        msg = self.mav.local_position_ned_encode(1, 0.5, 0.5, -MARKER_Z, 0.0, 0.0, 0.0)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(msg.pack(self.mav))

    def _sign(self, frame: bytes, secret: bytes, link_id: int, ts: int) -> bytes:
        msgid = frame[7] | (frame[8] << 8)
        return sign_frame(frame, secret, link_id, ts, self.extras[msgid], mcrf4xx)

    def forged(self, genuine: bytes) -> bytes:
        r = self.rng.randrange(4)
        if r == 0:  # a random signature with a far-future timestamp (the lock-out attempt)
            frame = self._sign(self.marker(), self.key.secret, 0, self.ts0 + 10 * YEAR)
            return frame[:-6] + self.rng.randbytes(6)
        if r == 1:  # signed with another key
            return self._sign(self.marker(), self.other.secret, 0, self.ts0 + 1)
        if r == 2:  # a genuine frame's payload changed, its CRC fixed, the signature kept
            return self._tamper(genuine)
        ts = int.from_bytes(genuine[-12:-6], "little") + YEAR  # the timestamp moved on
        return genuine[:-12] + ts.to_bytes(6, "little") + genuine[-6:]

    def _tamper(self, genuine: bytes) -> bytes:
        plen = genuine[1]
        body = bytearray(genuine[: 10 + plen])
        body[10 + self.rng.randrange(max(1, plen))] ^= 0x40
        msgid = body[7] | (body[8] << 8)
        crc = mcrf4xx(bytes((self.extras[msgid],)), mcrf4xx(bytes(body[1:]), 0xFFFF))
        return bytes(body) + crc.to_bytes(2, "little") + genuine[-13:]

    def stale(self) -> bytes:
        """Validly signed, on a link id the receiver never heard, 3 minutes older than ``ts0``."""
        return self._sign(self.marker(), self.key.secret, 7, self.ts0 - 180 * 100_000)


def attack_stream(frames: int, vehicles: int, key: SigningKey, ts0: int, seed: int = 1) -> Attack:
    """About ``frames`` frame candidates: the genuine telemetry (in order) mixed with attacks."""
    rng = random.Random(seed)
    a = Attack()
    parser = FrameParser(crc_extras())
    forgers = [Forger(s, key, ts0, rng) for s in range(1, vehicles + 1)]
    stranger = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    sent: list[bytes] = []
    attacker = ("10.6.6.6", 40000)
    for data, addr, _ in _genuine(vehicles, key, ts0):
        if a.candidates >= frames:
            break
        parts = [f[5] for f in parser.feed_datagram(data)]
        a.datagrams.append((data, addr, len(parts)))
        a.genuine += len(parts)
        a.candidates += len(parts)
        sent.extend(parts)
        for _ in range(rng.choice((0, 1, 1, 2))):  # the attacker's datagrams in between
            g = rng.choice(parts)
            sysid = g[5]
            f = forgers[sysid - 1]
            src = addr if rng.random() < 0.5 else attacker  # spoofed source, or its own
            kind = rng.randrange(100)
            if kind < 25:
                out, what = f.forged(g), "forged"
            elif kind < 45:
                out, what = sent[rng.randrange(max(0, len(sent) - 2000), len(sent))], "replayed"
            elif kind < 60:
                out, what = f.marker(), "unsigned"
            elif kind < 65:
                out, what = f.stale(), "stale"
            elif kind < 92:
                out, what = _fuzz(g, rng)
            else:
                msg = stranger.heartbeat_encode(2, 12, 0, 0, 4, 3)
                out, what = bytes(msg.pack(stranger)), "strangers"
            setattr(a, what, getattr(a, what) + 1)
            a.candidates += 1
            a.datagrams.append((out, src, 1))
    return a


def _fuzz(genuine: bytes, rng: random.Random) -> tuple[bytes, str]:
    r = rng.randrange(3)
    if r == 0:
        return rng.randbytes(rng.randrange(1, 300)), "fuzz"
    if r == 1:
        return genuine[: rng.randrange(1, len(genuine))], "fuzz"
    pos = rng.randrange(len(genuine))
    flipped = bytearray(genuine)
    flipped[pos] ^= 1 << rng.randrange(8)
    # The CRC does not cover the 13-byte signature block: a flip there is a forgery.
    return bytes(flipped), ("forged" if pos >= len(genuine) - 13 else "fuzz")


# ---- running and reporting ----------------------------------------------------------------


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@dataclass
class Outcome:
    seconds: float
    counters: dict[str, int]
    accepted: int  # signed frames accepted (or every frame of a served vehicle without a key)
    marker_snapshots: int
    rss_tenth_mb: float
    rss_end_mb: float


def run_attack(a: Attack, vehicles: int, key: SigningKey | None) -> Outcome:
    marked = [0]
    rss: list[float] = []

    def on_state(s: VehicleTelemetry) -> None:
        if s.position is not None and abs(s.position[2] - MARKER_Z) < 1e-3:
            marked[0] += 1

    dt, link = feed(a.datagrams, vehicles, key, on_state, lambda: rss.append(rss_mb()))
    c = link.counters()
    counts = {
        "bad_crc": c.bad_crc,
        "bad_frames": c.bad_frames,
        "messages_in": c.messages_in,
        "dropped_unknown_source": c.dropped_unknown_source,
        **c.extra,
    }
    accepted = counts.get("signed_ok", c.messages_in - c.dropped_unknown_source)
    return Outcome(dt, counts, accepted, marked[0], rss[0] if rss else rss_mb(), rss_mb())


def verdict(a: Attack, o: Outcome) -> list[str]:
    """What went wrong with a signing run (empty: nothing). Refusals may exceed what was sent
    as such: a random blob passes the CRC about once in 65,536 candidates, and is then refused
    as unsigned or badly signed; only a key holder can make a replayed or stale one."""
    c = o.counters
    wrong = []
    if o.accepted != a.genuine:
        wrong.append(f"accepted {o.accepted} signed frames, {a.genuine} genuine ones were sent")
    if o.marker_snapshots:
        wrong.append(f"{o.marker_snapshots} snapshots at the forged marker position")
    for name, want in (("replayed", a.replayed), ("stale_timestamp", a.stale)):
        if c.get(name, 0) != want:
            wrong.append(f"{name}: {c.get(name, 0)}, expected {want}")
    for name, want in (("unsigned_refused", a.unsigned), ("bad_signature", a.forged)):
        if c.get(name, 0) < want:
            wrong.append(f"{name}: {c.get(name, 0)}, expected at least {want}")
    return wrong


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=60.0, help="telemetry time of the rate part")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    # The link warns once per refused (system id, address, reason): thousands of lines here.
    logging.getLogger("links").setLevel(logging.ERROR)
    key = SigningKey.generate()
    # A minute ahead of the wall clock: runs of a few minutes stay inside the new-stream window.
    ts0 = timestamp_at(time.time()) + 60 * 100_000

    plain = telemetry_datagrams(args.vehicles, args.seconds)
    signed = signed_telemetry(args.vehicles, args.seconds, key, ts0)
    total = sum(n for _, _, n in plain)
    rates: dict[str, list[float]] = {"unsigned": [], "signed": []}
    for _ in range(args.repeat):  # interleaved, so both see the same machine load
        for name, data, k in (("unsigned", plain, None), ("signed", signed, key)):
            dt, link = feed(data, args.vehicles, k)
            c = link.counters()
            if c.messages_in != total or c.bad_crc or c.extra.get("bad_signature"):
                raise SystemExit(f"{name}: clean input not taken whole: {c}")
            rates[name].append(total / dt)
    plain_rate, signed_rate = (statistics.median(rates[n]) for n in ("unsigned", "signed"))
    print(f"rate: {args.vehicles} vehicles' telemetry, {total} messages, median of {args.repeat}")
    print(f"  without signing {plain_rate:10,.0f} msg/s")
    print(f"  with signing    {signed_rate:10,.0f} msg/s   ratio {signed_rate / plain_rate:.2f}")

    t0 = time.perf_counter()
    a = attack_stream(args.frames, args.vehicles, key, ts0, args.seed)
    made = time.perf_counter() - t0
    print(
        f"attack: {a.candidates:,} frame candidates in {len(a.datagrams):,} datagrams "
        f"(made in {made:.1f} s): genuine {a.genuine:,}, forged {a.forged:,}, replayed "
        f"{a.replayed:,}, unsigned {a.unsigned:,}, stale {a.stale:,}, fuzz {a.fuzz:,}, "
        f"strangers {a.strangers:,}"
    )
    on = run_attack(a, args.vehicles, key)
    off = run_attack(a, args.vehicles, None)
    c = on.counters
    print(
        f"  with signing:    {a.candidates / on.seconds:10,.0f} frames/s; accepted "
        f"{on.accepted:,} (genuine sent {a.genuine:,}); refused: bad signature "
        f"{c['bad_signature']:,}, replayed {c['replayed']:,}, unsigned {c['unsigned_refused']:,}"
        f", stale {c['stale_timestamp']:,}; bad CRC {c['bad_crc']:,}, other junk "
        f"{c['bad_frames']:,}; marker snapshots {on.marker_snapshots}"
    )
    print(
        f"  without signing: {a.candidates / off.seconds:10,.0f} frames/s; accepted "
        f"{off.accepted:,} frames of served vehicles; marker snapshots {off.marker_snapshots}"
        f" (what signing keeps out)"
    )
    growth = on.rss_end_mb - on.rss_tenth_mb
    print(
        f"  memory: RSS {on.rss_tenth_mb:.0f} MB at 10 %, {on.rss_end_mb:.0f} MB at the end "
        f"(+{growth:.1f} MB)"
    )
    wrong = verdict(a, on)
    if growth > 50:
        wrong.append(f"memory grew {growth:.0f} MB")
    for line in wrong:
        print(f"FAIL: {line}")
    print("PASS: no forged, replayed, unsigned or stale frame accepted" if not wrong else "FAIL")
    return 0 if not wrong else 1


if __name__ == "__main__":
    sys.exit(main())
