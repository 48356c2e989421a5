"""CPU per vehicle of the PX4-like simulator flying a swarm: the fast paths against the old ones.

The simulator runs as its own process (``sim.mavlink.cli``, the real entry point, in one shared
UDP port as a ``gcs sim`` shard does) with N vehicles at ``--telemetry-hz`` (default 10 Hz) and
``--physics-hz`` (default 50 Hz). This script is the ground station: one UDP socket that reads
the telemetry (MAVLink headers, HEARTBEAT and LOCAL_POSITION_NED decoded by hand, nothing else)
and sends every vehicle a SET_POSITION_TARGET_LOCAL_NED at ``--setpoint-hz`` (10 Hz, one frame
per datagram, all vehicles at once per control tick, as ``gcs link`` does; ``--packed``: in
datagrams of at most 1000 bytes, as a link batching per address sends them), switches them to
OFFBOARD and arms them through COMMAND_LONG; the set points climb to 3 m and fly a 2 m circle.
Once every vehicle is armed, in OFFBOARD and above 1 m, the simulator's CPU time (user+system
from /proc) is counted over a window.

Each invocation measures the same flight three times: ``baseline``, the simulator's fast paths
disabled (``SimSwarm(fast=False, drain=False)``: pymavlink packing and parsing, per-vehicle truth
and asyncio's datagram transport, as before); ``fast-asyncio``, the fast paths with asyncio's
datagram transport (``drain=False``: one datagram per event-loop turn); and ``fast``, the fast
paths with the draining receive path (every waiting datagram read in one wake-up), and prints
them and their ratios. ``--only LABEL`` runs one.
A run whose simulator could not keep up (a machine too busy: fewer telemetry frames than asked
or vehicles not flying) is flagged: its CPU figure is then not comparable.

``--receive-only`` isolates the receive path: the same set points, but the vehicles stay on the
ground, telemetry runs at 1 Hz and physics at 20 Hz, so reading and handling the datagrams is
(nearly) all the simulator does.

``--inprocess`` measures the same work without sockets or a second process, immune to a busy
machine: the swarm core, the encoders and the datagram parser of one process, driven through
10 s of simulated flight (every vehicle's set point at 10 Hz as frames, all telemetry encoded),
CPU time by ``time.process_time``; the old and the new paths alike. ``--packed`` also measures
it with each step's set points packed into datagrams of at most 1000 bytes (as a link
batching per shared-port address sends them), and reports both feeds.

    .venv/bin/python -m bench.bench_sim_cpu                      # N=250, both paths
    .venv/bin/python -m bench.bench_sim_cpu --vehicles 100 --window 5
    .venv/bin/python -m bench.bench_sim_cpu --inprocess
    .venv/bin/python -m bench.bench_sim_cpu --inprocess --packed   # also set points packed
    .venv/bin/python -m bench.bench_sim_cpu --only fast --packed   # live, set points packed
    .venv/bin/python -m bench.bench_sim_cpu --receive-only --only fast-asyncio   # then --only fast
"""

from __future__ import annotations

import argparse
import math
import os
import selectors
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from links.mavlink.packing import PACKED_DATAGRAM_BYTES

ROOT = Path(__file__).resolve().parents[1]
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
HEARTBEAT, LOCAL_POSITION_NED = 0, 32
ARMED_FLAG = 128
OFFBOARD_MAIN_MODE = 6
CLIMB_M = 3.0
RADIUS_M = 2.0
OMEGA = 0.3  # rad/s around the circle
TYPE_MASK = 64 | 128 | 256 | 2048  # position + velocity + yaw; no acceleration, no yaw rate
PACKED_DATAGRAM = PACKED_DATAGRAM_BYTES  # what a link packs a step's set points into


@dataclass(frozen=True)
class Result:
    label: str
    n: int
    cpu_percent: float
    frames_per_s: float
    lpn_hz_median: float
    setpoints_per_s: float
    armed: int
    flying: int


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


class Ground:
    """The bench's ground station: telemetry bookkeeping and the set points it sends."""

    def __init__(self, n: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.n = n
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.armed: dict[int, bool] = {}
        self.offboard: dict[int, bool] = {}
        self.z_ned: dict[int, float] = {}
        self.frames = 0
        self.lpn: Counter = Counter()

    def read(self, data: bytes) -> None:
        i, size = 0, len(data)
        while i + 12 <= size and data[i] == 0xFD:
            length, incompat, sysid = data[i + 1], data[i + 2], data[i + 5]
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            payload = data[i + 10 : i + 10 + length] + bytes(64)  # undo zero truncation
            self.frames += 1
            if msgid == HEARTBEAT:
                custom, base = struct.unpack_from("<I", payload)[0], payload[6]
                self.armed[sysid] = bool(base & ARMED_FLAG)
                self.offboard[sysid] = (custom >> 16) & 0xFF == OFFBOARD_MAIN_MODE
            elif msgid == LOCAL_POSITION_NED:
                self.z_ned[sysid] = struct.unpack_from("<f", payload, 12)[0]
                self.lpn[sysid] += 1
            i += 12 + length + (13 if incompat & 1 else 0)

    def setpoints(self, t: float) -> list[bytes]:
        """One SET_POSITION_TARGET_LOCAL_NED per vehicle at time ``t`` (s since start)."""
        out = []
        c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
        for sysid in range(1, self.n + 1):
            msg = self.mav.set_position_target_local_ned_encode(
                0, sysid, 1, 1, TYPE_MASK, RADIUS_M * (c - 1.0), RADIUS_M * s, -CLIMB_M,
                -RADIUS_M * OMEGA * s, RADIUS_M * OMEGA * c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            out.append(msg.pack(self.mav))
        return out

    def commands(self) -> list[bytes]:
        """OFFBOARD, then arm, for every vehicle not yet there."""
        out = []
        for sysid in range(1, self.n + 1):
            if not self.offboard.get(sysid):
                out.append(self.mav.command_long_encode(
                    sysid, 1, 176, 0, 1.0, OFFBOARD_MAIN_MODE, 0, 0, 0, 0, 0).pack(self.mav))
            elif not self.armed.get(sysid):
                out.append(self.mav.command_long_encode(
                    sysid, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(self.mav))
        return out

    def flying(self) -> int:
        return sum(1 for k in range(1, self.n + 1)
                   if self.armed.get(k) and self.offboard.get(k) and self.z_ned.get(k, 0.0) < -1.0)


LABELS = ("baseline", "fast-asyncio", "fast")


def measure(args: argparse.Namespace, label: str) -> Result:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    port = sock.getsockname()[1]
    cmd = [sys.executable, "-m", "bench.bench_sim_cpu", "--child"]
    if label == "baseline":
        cmd.append("--baseline")
    elif label == "fast-asyncio":
        cmd.append("--no-drain")
    cmd += ["--", "--vehicles", str(args.vehicles), "--shared-port", "--local-port", "0",
            "--gcs-port", str(port), "--telemetry-hz", str(args.telemetry_hz),
            "--physics-hz", str(args.physics_hz), "--param", "COM_DISARM_PRFLT=60",
            "--spacing", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    ground = Ground(args.vehicles)
    sim_addr = None
    try:
        deadline = time.monotonic() + 60.0
        t0 = None
        next_sp = next_cmd = 0.0
        window_start = window_end = None
        cpu0 = 0.0
        sent = 0
        while True:
            now = time.monotonic()
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read().decode() if proc.stderr else "sim died")
            if now > deadline:
                raise RuntimeError(f"the swarm did not take off within 60 s "
                                   f"({ground.flying()} of {args.vehicles} flying)")
            for _ in sel.select(0.005):
                while True:
                    try:
                        data, addr = sock.recvfrom(65536)
                    except BlockingIOError:
                        break
                    sim_addr = addr
                    ground.read(data)
            if sim_addr is None:
                continue
            if t0 is None:
                t0 = now
            if now >= next_sp:
                frames = ground.setpoints(now - t0)
                sent += len(frames)
                for data in pack_datagrams(frames) if args.packed else frames:
                    sock.sendto(data, sim_addr)
                next_sp += 1.0 / args.setpoint_hz
                if next_sp < now:
                    next_sp = now + 1.0 / args.setpoint_hz
            if window_start is None and args.receive_only:
                if ground.frames:
                    window_start = now + args.warmup
            elif window_start is None:
                if now - t0 > 1.5 and now >= next_cmd:
                    for frame in ground.commands():
                        sock.sendto(frame, sim_addr)
                    next_cmd = now + 1.0
                if ground.flying() == args.vehicles:
                    window_start = now + args.warmup
            elif window_end is None and now >= window_start:
                cpu0 = cpu_seconds(proc.pid)
                window_end = now + args.window
                ground.frames, sent = 0, 0
                ground.lpn.clear()
            elif window_end is not None and now >= window_end:
                cpu = cpu_seconds(proc.pid) - cpu0
                break
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sel.close()
        sock.close()
    rates = sorted(ground.lpn.get(k, 0) / args.window for k in range(1, args.vehicles + 1))
    return Result(label, args.vehicles, 100.0 * cpu / args.window,
                  ground.frames / args.window, rates[len(rates) // 2], sent / args.window,
                  sum(ground.armed.values()), ground.flying())


def child(argv: list[str], baseline: bool, drain: bool = True) -> int:
    """Run the simulator's CLI, with the fast paths (and draining) off for ``baseline``, and
    asyncio's datagram transport instead of draining for ``drain=False``."""
    import gc

    from sim.mavlink import cli
    from sim.mavlink.swarm import SimSwarm

    class BaselineSwarm(SimSwarm):
        def __init__(self, *a: object, **k: object) -> None:
            super().__init__(*a, fast=False, drain=False, **k)  # type: ignore[arg-type]

    class AsyncioSwarm(SimSwarm):
        def __init__(self, *a: object, **k: object) -> None:
            super().__init__(*a, drain=False, **k)  # type: ignore[arg-type]

    if baseline:
        cli.SimSwarm = BaselineSwarm  # type: ignore[misc]
    elif not drain:
        cli.SimSwarm = AsyncioSwarm  # type: ignore[misc]
    gc.collect()
    return cli.main(argv)


def pack_datagrams(frames: list[bytes], limit: int = PACKED_DATAGRAM) -> list[bytes]:
    """``frames`` concatenated into datagrams of at most ``limit`` bytes (a frame never split),
    as a link packs one step's set points for one shared-port address."""
    out: list[bytes] = []
    chunk = bytearray()
    for frame in frames:
        if chunk and len(chunk) + len(frame) > limit:
            out.append(bytes(chunk))
            chunk.clear()
        chunk += frame
    if chunk:
        out.append(bytes(chunk))
    return out


def inprocess(n: int, fast: bool, telemetry_hz: float, physics_hz: float,
              setpoint_hz: float, seconds: float = 10.0, packed: bool = False) -> float:
    """CPU % of one core to simulate ``n`` flying vehicles for ``seconds`` of simulated time:
    set points in (as frames, through the datagram parser), telemetry out (encoded).

    ``packed``: a step's set points arrive packed into datagrams of at most 1000 bytes (many frames
    each, as a link that batches per address sends them), else one frame per datagram."""
    import numpy as np

    from sim.mavlink.codec import DatagramParser, VehicleEncoder
    from sim.mavlink.core import SwarmCore

    side = math.ceil(math.sqrt(n))
    pos = np.column_stack([np.arange(n) % side * 2.0, np.arange(n) // side * 2.0, np.zeros(n)])
    core = SwarmCore(pos, physics_hz=physics_hz, telemetry_hz=telemetry_hz, logic_hz=physics_hz,
                     params={"COM_DISARM_PRFLT": 60.0}, fast=fast)
    encoders = [VehicleEncoder(s, fast=fast) for s in core.system_ids]
    parser = DatagramParser(fast=fast)
    ground = Ground(n)
    dt = 1.0 / physics_hz
    every = max(1, round(physics_hz / setpoint_hz))

    def feed(data: bytes, now: float) -> None:
        for msg in parser.feed(data):
            i = core.index_of(msg.target_system)
            for reply in core.receive(i, msg, now):
                encoders[i].encode(reply)

    def tick(now: float) -> None:
        for i, msg in core.advance(now, packed=fast):
            encoders[i].encode(msg)

    def fly(first: int, steps: int, prepared: list[list[bytes]] | None = None) -> None:
        for step in range(first, first + steps):
            now = step * dt
            if step % every == 0 and now > 1.2:
                if prepared:
                    frames = prepared[(step - first) // every]
                else:
                    frames = ground.setpoints(now)
                    frames = pack_datagrams(frames) if packed else frames
                for frame in frames:
                    feed(frame, now)
            if step == round(1.6 / dt):
                for sysid in range(1, n + 1):
                    ground.offboard[sysid] = False
                for frame in ground.commands():
                    feed(frame, now)
                for sysid in range(1, n + 1):
                    ground.offboard[sysid] = True
                for frame in ground.commands():
                    feed(frame, now)
            tick(now)

    warm = round(8.0 / dt)
    fly(0, warm)  # take off and settle
    if int((core.positions[:, 2] > 1.0).sum()) != n:
        raise RuntimeError("the in-process swarm did not take off")
    steps = round(seconds / dt)
    prepared = [ground.setpoints((warm + k) * dt) for k in range(0, steps, every)]
    if packed:
        prepared = [pack_datagrams(frames) for frames in prepared]
    c0 = time.process_time()
    fly(warm, steps, prepared)
    return 100.0 * (time.process_time() - c0) / seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=250)
    parser.add_argument("--telemetry-hz", type=float, default=10.0)
    parser.add_argument("--physics-hz", type=float, default=50.0)
    parser.add_argument("--setpoint-hz", type=float, default=10.0)
    parser.add_argument("--warmup", type=float, default=2.0, help="s flying before counting")
    parser.add_argument("--window", type=float, default=10.0, help="s counted")
    parser.add_argument("--only", choices=LABELS, default=None)
    parser.add_argument("--inprocess", action="store_true",
                        help="measure the same work in this process, without sockets")
    parser.add_argument("--packed", action="store_true",
                        help="each step's set points packed into "
                             f"~{PACKED_DATAGRAM}-byte datagrams (many frames each); with "
                             "--inprocess both feeds are measured and reported")
    parser.add_argument("--receive-only", action="store_true",
                        help="vehicles on the ground, 1 Hz telemetry, 20 Hz physics: the set "
                             "points coming in are (nearly) all the simulator does")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--no-drain", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return child(args.rest, args.baseline, drain=not args.no_drain)
    if args.receive_only:
        args.telemetry_hz, args.physics_hz = 1.0, 20.0  # the CLI's slowest physics
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"N={args.vehicles}, telemetry {args.telemetry_hz:g} Hz, physics {args.physics_hz:g} Hz, "
          f"set points {args.setpoint_hz:g} Hz per vehicle")
    if args.inprocess:
        return main_inprocess(args)
    print(f"{'path':12s} {'N':>4s} {'sim CPU %':>9s} {'per vehicle %':>13s} {'frames/s':>9s} "
          f"{'LPN Hz':>7s} {'setpoints/s':>11s} {'armed':>5s} {'flying':>6s}")
    labels = [args.only] if args.only else list(LABELS)
    results = {}
    for label in labels:
        r = measure(args, label)
        results[label] = r
        print(f"{r.label:12s} {r.n:4d} {r.cpu_percent:9.1f} {r.cpu_percent / r.n:13.3f} "
              f"{r.frames_per_s:9.0f} {r.lpn_hz_median:7.1f} {r.setpoints_per_s:11.0f} "
              f"{r.armed:5d} {r.flying:6d}{starved(r, args)}", flush=True)
    for old in ("baseline", "fast-asyncio"):
        if old in results and "fast" in results:
            ratio = results[old].cpu_percent / max(results["fast"].cpu_percent, 1e-9)
            print(f"CPU: {old} / fast = {ratio:.2f}x")
    return 0


def starved(r: Result, args: argparse.Namespace) -> str:
    """A warning if the simulator did not keep up (its CPU figure is then not comparable)."""
    if args.receive_only:
        return "" if r.setpoints_per_s > 0 else "  (no set points sent)"
    if r.lpn_hz_median < 0.95 * args.telemetry_hz or r.flying < r.n:
        return "  (simulator starved of CPU: not comparable)"
    return ""


def main_inprocess(args: argparse.Namespace) -> int:
    if args.only == "fast-asyncio":
        raise SystemExit("--inprocess has no sockets: use --only baseline or --only fast")
    labels = [args.only] if args.only else ["baseline", "fast"]
    feeds = [False, True] if args.packed else [False]
    for packed in feeds:
        feed = f"packed <= {PACKED_DATAGRAM} B datagrams" if packed else "one frame per datagram"
        results = {}
        for label in labels:
            cpu = inprocess(args.vehicles, label == "fast", args.telemetry_hz, args.physics_hz,
                            args.setpoint_hz, args.window, packed=packed)
            results[label] = cpu
            print(f"in-process {label:9s} N={args.vehicles} set points {feed}: {cpu:5.1f} % "
                  f"of one core ({cpu / args.vehicles:.3f} % per vehicle)", flush=True)
        if len(results) == 2:
            ratio = results["baseline"] / max(results["fast"], 1e-9)
            print(f"CPU ({feed}): baseline / fast = {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
