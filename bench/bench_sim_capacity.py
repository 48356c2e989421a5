"""How many simulated PX4 vehicles one process serves at 50 Hz telemetry.

For each swarm size N the simulator runs as its own process (``python -m sim.mavlink``, the real
entry point) and a plain UDP reader here counts LOCAL_POSITION_NED frames per system id (MAVLink
headers only, no decoding) over a fixed window after a warm-up. Reported per N: per-vehicle
LOCAL_POSITION_NED rate (median and minimum over vehicles), all frames per second, and the
simulator's CPU use (user+system, % of one core), the reader's own CPU use and the datagrams the
kernel dropped (receive buffers full) during the window. Capacity is the largest N whose median
per-vehicle rate stays at or above 45 Hz; since a shared machine can hold even one vehicle below
that, the first (smallest) N is also the baseline of the same run, and the largest N within 95 %
of it is reported too.

    .venv/bin/python -m bench.bench_sim_capacity                 # both port modes
    .venv/bin/python -m bench.bench_sim_capacity --mode shared --counts 10,50,100,200
"""

from __future__ import annotations

import argparse
import os
import random
import selectors
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCAL_POSITION_NED = 32
THRESHOLD_HZ = 45.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Result:
    n: int
    mode: str
    median_hz: float
    min_hz: float
    frames_per_s: float
    cpu_percent: float
    reader_cpu_percent: float
    kernel_drops: int


def count_frames(data: bytes, lpn: Counter, total: list[int]) -> None:
    """Count MAVLink frames in one datagram by header; LOCAL_POSITION_NED per system id."""
    i, n = 0, len(data)
    while i + 8 <= n:
        magic = data[i]
        if magic == 0xFD:
            length, incompat, sysid = data[i + 1], data[i + 2], data[i + 5]
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            size = 12 + length + (13 if incompat & 1 else 0)
        elif magic == 0xFE:
            length, sysid, msgid = data[i + 1], data[i + 3], data[i + 5]
            size = 8 + length
        else:
            return
        total[0] += 1
        if msgid == LOCAL_POSITION_NED:
            lpn[sysid] += 1
        i += size


def bind_consecutive(count: int) -> tuple[int, list[socket.socket]]:
    """``count`` UDP sockets on consecutive 127.0.0.1 ports (PX4's gcs_base + i layout)."""
    for _ in range(50):
        base = random.randint(20000, 60000 - count)
        socks: list[socket.socket] = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
                s.bind(("127.0.0.1", base + k))
                s.setblocking(False)
            return base, socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError(f"could not bind {count} consecutive UDP ports")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def udp_receive_buffer_errors() -> int:
    """Datagrams the kernel dropped because a receive buffer was full (all sockets)."""
    lines = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines()
             if ln.startswith("Udp:")]
    return int(lines[1][lines[0].index("RcvbufErrors")])


def measure(n: int, shared: bool, warmup_s: float, window_s: float) -> Result:
    base, socks = bind_consecutive(1 if shared else n)
    cmd = [sys.executable, "-m", "sim.mavlink", "--vehicles", str(n), "--local-port", "0",
           "--gcs-port", str(base), "--telemetry-hz", "50"]
    if shared:
        cmd.append("--shared-port")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sel = selectors.DefaultSelector()
    for s in socks:
        sel.register(s, selectors.EVENT_READ)
    lpn: Counter = Counter()
    total = [0]
    try:
        started = None
        deadline = time.monotonic() + 30.0
        while True:  # wait for the first telemetry (the simulator imports numpy, scipy...)
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read().decode() if proc.stderr else "sim died")
            if time.monotonic() > deadline:
                raise RuntimeError("no telemetry within 30 s")
            if sel.select(0.1):
                started = time.monotonic()
                break
        window_start = started + warmup_s
        window_end = window_start + window_s
        cpu0 = None
        own0 = 0.0
        drops0 = 0
        while True:
            now = time.monotonic()
            if now >= window_end:
                break
            counting = now >= window_start
            if counting and cpu0 is None:
                cpu0 = cpu_seconds(proc.pid)
                own0 = time.process_time()
                drops0 = udp_receive_buffer_errors()
                lpn.clear()
                total[0] = 0
            for key, _ in sel.select(0.05):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                while True:
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        break
                    if counting:
                        count_frames(data, lpn, total)
        cpu = cpu_seconds(proc.pid) - (cpu0 or 0.0)
        own = time.process_time() - own0
        drops = udp_receive_buffer_errors() - drops0
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sel.close()
        for s in socks:
            s.close()
    rates = [lpn.get(sysid, 0) / window_s for sysid in range(1, n + 1)]
    return Result(n, "shared" if shared else "per-vehicle", statistics.median(rates), min(rates),
                  total[0] / window_s, 100.0 * cpu / window_s, 100.0 * own / window_s, drops)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--counts", default="1,10,25,50,100,150,200,250",
                        help="swarm sizes, comma-separated, at most 250 (MAVLink system ids);"
                        " stops after the first miss")
    parser.add_argument("--mode", choices=("per-vehicle", "shared", "both"), default="both")
    parser.add_argument("--warmup", type=float, default=2.0, help="seconds before counting")
    parser.add_argument("--window", type=float, default=4.0, help="seconds counted")
    parser.add_argument("--stop-early", action="store_true",
                        help="stop a mode's sweep at the first size below 45 Hz")
    args = parser.parse_args(argv)
    counts = [int(c) for c in args.counts.split(",")]
    modes = {"per-vehicle": [False], "shared": [True], "both": [False, True]}[args.mode]
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'mode':12s} {'N':>5s} {'median Hz':>10s} {'min Hz':>8s} {'frames/s':>9s} "
          f"{'sim CPU %':>9s} {'reader CPU %':>12s} {'rx drops':>8s}")
    for shared in modes:
        results = []
        for n in counts:
            r = measure(n, shared, args.warmup, args.window)
            results.append(r)
            flag = "" if r.median_hz >= THRESHOLD_HZ else "  < 45 Hz"
            print(f"{r.mode:12s} {r.n:5d} {r.median_hz:10.1f} {r.min_hz:8.1f} "
                  f"{r.frames_per_s:9.0f} {r.cpu_percent:9.0f} {r.reader_cpu_percent:12.0f} "
                  f"{r.kernel_drops:8d}{flag}", flush=True)
            if args.stop_early and r.median_hz < THRESHOLD_HZ and len(results) > 1:
                break
        summarize(results)
    return 0


def summarize(results: list[Result]) -> None:
    """Capacity against 45 Hz, and against 95 % of the smallest run (the same-run baseline)."""
    base = results[0]
    absolute = [r.n for r in results if r.median_hz >= THRESHOLD_HZ]
    relative = [r.n for r in results if r.median_hz >= 0.95 * base.median_hz]
    below = next((r.n for r in results if r.median_hz < THRESHOLD_HZ), None)
    print(f"{base.mode}: baseline N={base.n}: {base.median_hz:.1f} Hz; "
          f"largest N >= {THRESHOLD_HZ:.0f} Hz: {max(absolute) if absolute else 'none'}; "
          f"first N below: {below if below is not None else 'none tried'}; "
          f"largest N >= 95 % of baseline: {max(relative) if relative else 'none'}")


if __name__ == "__main__":
    raise SystemExit(main())
