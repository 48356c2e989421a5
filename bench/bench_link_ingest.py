"""MAVLink link ingest rate, messages/s in one process, beside bare pymavlink on the same bytes.

The bytes: several PX4-like vehicles streaming a realistic telemetry mix (positions, attitude,
GPS, IMU, status, ...) packed with pymavlink and grouped into datagrams the way an autopilot
sends them (what is due in one 10 ms tick goes out together). Both sides get the same datagrams:

- link: ``MavlinkLink.datagram_received`` for each datagram: framing, CRC, routing by system
  id, decoding the messages the link uses into ``VehicleTelemetry`` snapshots (ENU), handed to
  a state callback, as the bus adapter would receive them.
- bare: one pymavlink ``MAVLink`` parser (``robust_parsing``) ``parse_buffer`` per datagram,
  which CRC-checks and builds a message object for every message and decodes nothing further.

Targets: link >= 50,000 messages/s and >= half the bare rate. Run:

    .venv/bin/python -m bench.bench_link_ingest [--vehicles 10] [--seconds 20] [--repeat 5]
                                                [--single]  (one message per datagram)
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.mavlink.link import MavlinkLink
from links.mavlink.options import MavlinkOptions
from links.mavlink.transports import Transport
from links.registry import LinkTarget

# Message -> rate (Hz) per vehicle: roughly PX4's default UDP stream set, trimmed.
MIX_HZ = {
    "LOCAL_POSITION_NED": 30,
    "ATTITUDE": 30,
    "HIGHRES_IMU": 20,
    "ATTITUDE_QUATERNION": 10,
    "GLOBAL_POSITION_INT": 10,
    "ALTITUDE": 10,
    "GPS_RAW_INT": 5,
    "VFR_HUD": 4,
    "SYS_STATUS": 2,
    "EXTENDED_SYS_STATE": 2,
    "BATTERY_STATUS": 1,
    "HEARTBEAT": 1,
}
TICK_S = 0.01


def message(mav: mavlink.MAVLink, name: str, t: float, k: int):
    ms = int(t * 1000)
    x, y = math.cos(t + k), math.sin(t + k)
    if name == "LOCAL_POSITION_NED":
        return mav.local_position_ned_encode(ms, x, y, -2.0, -y, x, 0.0)
    if name == "ATTITUDE":
        return mav.attitude_encode(ms, 0.01, -0.02, t % 3.0, 0.1, 0.2, 0.3)
    if name == "HIGHRES_IMU":
        return mav.highres_imu_encode(
            int(t * 1e6),
            0.1,
            0.2,
            -9.8,
            0.01,
            0.02,
            0.03,
            0.2,
            0.0,
            0.4,
            1013.0,
            0.1,
            10.0,
            25.0,
            0x1FFF,
        )
    if name == "ATTITUDE_QUATERNION":
        return mav.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)
    if name == "GLOBAL_POSITION_INT":
        return mav.global_position_int_encode(ms, 473977420, 85455940, 490000, 2000, 1, 2, 0, 9000)
    if name == "ALTITUDE":
        return mav.altitude_encode(int(t * 1e6), 490.0, 490.0, 2.0, 2.0, 2.0, 2.0)
    if name == "GPS_RAW_INT":
        return mav.gps_raw_int_encode(
            int(t * 1e6), 3, 473977420, 85455940, 490000, 80, 120, 150, 9000, 12
        )
    if name == "VFR_HUD":
        return mav.vfr_hud_encode(0.0, 1.0, 90, 50, 490.0, 0.0)
    if name == "SYS_STATUS":
        return mav.sys_status_encode(0, 0, 0, 400, 11900, 500, 80, 0, 0, 0, 0, 0, 0)
    if name == "EXTENDED_SYS_STATE":
        return mav.extended_sys_state_encode(0, 2)
    if name == "BATTERY_STATUS":
        return mav.battery_status_encode(
            0, 0, 0, 2500, [3970, 3980, 3975] + [65535] * 7, 500, -1, -1, 80
        )
    if name == "HEARTBEAT":
        return mav.heartbeat_encode(2, 12, 129, 6 << 16, 4, 3)
    raise KeyError(name)


def telemetry_datagrams(
    vehicles: int, seconds: float, single: bool = False
) -> list[tuple[bytes, tuple, int]]:
    """(datagram, source address, messages in it) in arrival order, every vehicle interleaved;
    ``single``: one message per datagram."""
    packers = [mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, vehicles + 1)]
    out: list[tuple[bytes, tuple, int]] = []
    ticks = int(seconds / TICK_S)
    for tick in range(ticks):
        t = tick * TICK_S
        for k, mav in enumerate(packers):
            due = [
                name
                for name, hz in MIX_HZ.items()
                if tick % max(1, round(1.0 / (hz * TICK_S))) == (k % 3)
                or (tick == 0 and name == "HEARTBEAT")
            ]
            if not due:
                continue
            parts = []
            for name in due:
                parts.append(bytes(message(mav, name, t, k).pack(mav)))
                mav.seq = (mav.seq + 1) % 256
            addr = ("10.0.0.1", 14540 + k)
            if single:
                out.extend((p, addr, 1) for p in parts)
            else:
                out.append((b"".join(parts), addr, len(parts)))
    return out


class NullTransport(Transport):
    """Accepts and forgets everything the link sends (nothing is sent in this bench anyway)."""

    async def open(self, receiver) -> None:  # pragma: no cover - never started
        return None

    def send(self, data: bytes, addr) -> bool:
        return True

    async def close(self) -> None:  # pragma: no cover
        return None


def run_link(datagrams, vehicles: int) -> tuple[float, int, int]:
    targets = [LinkTarget(f"v{s}", s) for s in range(1, vehicles + 1)]
    link = MavlinkLink("udpin://127.0.0.1:0", targets, MavlinkOptions(), NullTransport())
    snapshots = [0]

    def on_state(_snap) -> None:
        snapshots[0] += 1

    link.on_state(on_state)
    feed = link.datagram_received
    t0 = time.perf_counter()
    for data, addr, _ in datagrams:
        feed(data, addr)
    dt = time.perf_counter() - t0
    c = link.counters()
    if c.bad_crc or c.bad_frames or c.dropped_unknown_source:
        raise SystemExit(f"link rejected clean input: {c}")
    for v in link.vehicles().values():
        if v.telemetry() is None or v.telemetry().position is None:
            raise SystemExit(f"{v.vehicle_id}: no telemetry decoded")
    return dt, c.messages_in, snapshots[0]


def run_bare(datagrams) -> tuple[float, int]:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    parse = mav.parse_buffer
    n = 0
    t0 = time.perf_counter()
    for data, _, _ in datagrams:
        msgs = parse(data)
        if msgs:
            n += len(msgs)
    return time.perf_counter() - t0, n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated telemetry time")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--single", action="store_true", help="one message per datagram")
    args = ap.parse_args(argv)

    datagrams = telemetry_datagrams(args.vehicles, args.seconds, args.single)
    total = sum(n for _, _, n in datagrams)
    size = sum(len(d) for d, _, _ in datagrams)
    print(
        f"input: {args.vehicles} vehicles x {args.seconds:.0f} s: {total} messages in "
        f"{len(datagrams)} datagrams ({total / len(datagrams):.2f} msg/datagram, "
        f"{size / total:.1f} B/msg)"
    )
    link_rates, bare_rates = [], []
    for _ in range(args.repeat):  # interleaved so both see the same machine load
        dt, n, snaps = run_link(datagrams, args.vehicles)
        assert n == total, (n, total)
        link_rates.append(n / dt)
        dt, n = run_bare(datagrams)
        assert n == total, (n, total)
        bare_rates.append(n / dt)
    link = statistics.median(link_rates)
    bare = statistics.median(bare_rates)
    ratio = link / bare
    print(
        f"link ingest (frame+CRC+route+decode to ENU telemetry, {snaps} snapshots): "
        f"{link:,.0f} msg/s (median of {args.repeat}; best {max(link_rates):,.0f})"
    )
    print(
        f"bare pymavlink parse_buffer:                          "
        f"{bare:,.0f} msg/s (median of {args.repeat}; best {max(bare_rates):,.0f})"
    )
    print(f"ratio link/bare: {ratio:.2f}")
    ok = link >= 50_000 and ratio >= 0.5
    print(f"targets (>= 50,000 msg/s and >= 0.5 x bare): {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
