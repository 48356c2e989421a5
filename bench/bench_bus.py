"""Bench: telemetry-to-set-point latency across the zenoh bus, two processes, beside bare zenoh.

    .venv/bin/python -m bench.bench_bus                 # N = 7 and N = 50, 50 Hz, 5 s each
    .venv/bin/python -m bench.bench_bus --n 7 --duration-s 10

Two paths are measured in the same run, each between this process and a child process joined
by TCP on 127.0.0.1:

bus   The child is a link process: a MemoryLink with N vehicles reporting at --rate-hz, behind a
      LinkBridge. This process is the planner: a BusFleet whose state callback answers each
      sample at once with set_velocity. The child measures, in its own clock, from the moment a
      vehicle reported (the state's stamp_s) to the moment the LinkBridge applied the set point
      computed from it (the set point carries that stamp back): link -> bridge -> JSON ->
      zenoh -> fleet -> asyncio -> set point -> zenoh -> bridge -> asyncio -> vehicle.
bare  The child echoes: a subscriber on bench/ping/* whose callback puts the payload back on
      bench/pong/<i>. This process publishes N pings of the same size per tick at the same rate
      and measures the round trip in its callback. Same QoS as telemetry (express, drop).

Prints a table of p50 / p99 / max in ms. Numbers depend on the machine and its load; compare
the two rows of one run, not runs across machines.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.bus.keys import KeySpace  # noqa: E402
from gcs.bus.link_bridge import LinkBridge  # noqa: E402
from gcs.bus.remote import BusFleet  # noqa: E402
from gcs.bus.schema import Setpoint, VehicleState, encode  # noqa: E402
from gcs.bus.session import (  # noqa: E402
    QOS_TELEMETRY,
    SessionOptions,
    listen_locators,
    open_session,
)
from links.base import LandedState  # noqa: E402
from links.memory import MemoryLink  # noqa: E402

KEYS = KeySpace.for_mission("bench")
PAYLOAD_BYTES = len(
    encode(
        VehicleState(
            vehicle_id="v00",
            seq=123456,
            stamp_s=1234.5678,
            sent_s=time.time(),
            position=(1.2345, -2.3456, 3.4567),
            velocity=(0.1234, 0.2345, -0.3456),
            battery_v=12.34,
            battery_remaining=0.87,
            armed=True,
            mode="OFFBOARD",
            landed=LandedState.IN_AIR,
            link_quality=0.99,
            autopilot="px4",
        )
    )
)


def vehicle_ids(n: int) -> list[str]:
    return [f"v{i:02d}" for i in range(n)]


async def tick(rate_hz: float, seconds: float, body: Callable[[], None]) -> None:
    """Call ``body()`` every 1/rate_hz s (no drift) for ``seconds``."""
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    start = loop.time()
    k = 0
    while loop.time() - start < seconds:
        body()
        k += 1
        await asyncio.sleep(max(0.0, start + k * period - loop.time()))


# child processes


async def child_bus(endpoint: str, n: int, rate_hz: float, warmup_s: float, run_s: float) -> dict:
    session = open_session(SessionOptions(connect=(endpoint,)))
    link = MemoryLink(vehicle_ids(n))
    lat: list[float] = []
    t_record = time.monotonic() + warmup_s

    def on_setpoint(_vid: str, sp: Setpoint) -> None:
        now = time.monotonic()
        if now >= t_record and sp.state_stamp_s is not None:
            lat.append(now - sp.state_stamp_s)

    # Cap at twice the report rate, so that report jitter does not meet the rate limit.
    bridge = LinkBridge(session, link, KEYS, max_rate_hz=2 * rate_hz, on_setpoint=on_setpoint)
    await bridge.start()
    vs = [link.vehicle(v) for v in vehicle_ids(n)]
    pos, vel = [1.2345, -2.3456, 3.4567], [0.1234, 0.2345, -0.3456]

    def report_all() -> None:
        for v in vs:
            v.report(
                pos,
                vel,
                stamp_s=time.monotonic(),
                battery_v=12.34,
                battery_remaining=0.87,
                armed=True,
                mode="OFFBOARD",
                landed=LandedState.IN_AIR,
                autopilot="px4",
            )

    await tick(rate_hz, warmup_s + run_s, report_all)
    await bridge.close()
    session.close()
    return {"latencies_s": lat, "sent": (warmup_s + run_s) * rate_hz * n}


def child_bare(endpoint: str, seconds: float) -> dict:
    session = open_session(SessionOptions(connect=(endpoint,)))
    pubs: dict[str, zenoh.Publisher] = {}
    lock = threading.Lock()

    def echo(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr).replace("bench/ping/", "bench/pong/")
        with lock:
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = QOS_TELEMETRY.publisher(session, key)
        pub.put(sample.payload.to_bytes())

    sub = session.declare_subscriber("bench/ping/*", echo)
    time.sleep(seconds)  # a bench child, not service logic: it only has to stay up
    sub.undeclare()
    session.close()
    return {}


# this process


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--child", *args],
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        text=True,
    )


async def run_bus(n: int, rate_hz: float, warmup_s: float, run_s: float) -> np.ndarray:
    session = open_session(
        SessionOptions(listen=("tcp/127.0.0.1:0",), overrides=(("adminspace/enabled", "true"),))
    )
    ep = listen_locators(session)[0]
    fleet = BusFleet(session, KEYS, vehicle_ids(n))
    fleet.on_state(lambda t: fleet.handles[t.vehicle_id].set_velocity(np.array([0.1, 0.2, 0.3])))
    await fleet.start()
    proc = spawn("bus", ep, str(n), str(rate_hz), str(warmup_s), str(run_s))
    out, _ = await asyncio.to_thread(proc.communicate)
    await fleet.close()
    session.close()
    if proc.returncode != 0:
        raise RuntimeError(f"bus child failed with {proc.returncode}")
    res = json.loads(out.strip().splitlines()[-1])
    return np.array(res["latencies_s"])


async def run_bare(n: int, rate_hz: float, warmup_s: float, run_s: float) -> np.ndarray:
    session = open_session(
        SessionOptions(listen=("tcp/127.0.0.1:0",), overrides=(("adminspace/enabled", "true"),))
    )
    ep = listen_locators(session)[0]
    lat: list[float] = []
    t_record = [float("inf")]

    def on_pong(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        (t0,) = struct.unpack_from("<d", sample.payload.to_bytes())
        if t0 >= t_record[0]:
            lat.append(now - t0)

    sub = session.declare_subscriber("bench/pong/*", on_pong)
    pubs = [QOS_TELEMETRY.publisher(session, f"bench/ping/{v}") for v in vehicle_ids(n)]
    proc = spawn("bare", ep, str(warmup_s + run_s + 3.0))
    pad = b"x" * (PAYLOAD_BYTES - 8)
    loop = asyncio.get_running_loop()
    end_wait = loop.time() + 30.0
    while not pubs[0].matching_status.matching and loop.time() < end_wait:
        await asyncio.sleep(0.01)
    t_record[0] = time.monotonic() + warmup_s

    def ping_all() -> None:
        for p in pubs:
            p.put(struct.pack("<d", time.monotonic()) + pad)

    await tick(rate_hz, warmup_s + run_s, ping_all)
    await asyncio.to_thread(proc.wait)
    sub.undeclare()
    session.close()
    return np.array(lat)


def row(name: str, n: int, lat_s: np.ndarray, expected: float) -> str:
    if lat_s.size == 0:
        return f"{name:<28} {n:>3} {0:>8} {'-':>8} {'-':>8} {'-':>8}"
    ms = lat_s * 1e3
    return (
        f"{name:<28} {n:>3} {lat_s.size:>8} {np.percentile(ms, 50):>8.3f} "
        f"{np.percentile(ms, 99):>8.3f} {ms.max():>8.3f}   ({lat_s.size / expected:.0%} of sent)"
    )


async def parent(ns: list[int], rate_hz: float, warmup_s: float, run_s: float) -> None:
    print(
        f"eclipse-zenoh {metadata.version('eclipse-zenoh')}, payload "
        f"~{PAYLOAD_BYTES} B, {rate_hz:g} Hz per vehicle, {run_s:g} s measured after "
        f"{warmup_s:g} s warm-up, 2 processes over tcp/127.0.0.1"
    )
    print(f"{'path':<28} {'N':>3} {'samples':>8} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for n in ns:
        expected = n * rate_hz * run_s
        bare = await run_bare(n, rate_hz, warmup_s, run_s)
        print(row("bare zenoh put->sub->put", n, bare, expected), flush=True)
        bus = await run_bus(n, rate_hz, warmup_s, run_s)
        print(row("telemetry->setpoint (bus)", n, bus, expected), flush=True)


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        kind, *rest = sys.argv[2:]
        if kind == "bus":
            ep, n, rate, warm, run_s = rest
            res = asyncio.run(child_bus(ep, int(n), float(rate), float(warm), float(run_s)))
        else:
            res = child_bare(rest[0], float(rest[1]))
        print(json.dumps(res), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[7, 50])
    p.add_argument("--rate-hz", type=float, default=50.0)
    p.add_argument("--warmup-s", type=float, default=1.5)
    p.add_argument("--duration-s", type=float, default=5.0)
    a = p.parse_args()
    asyncio.run(parent(a.n, a.rate_hz, a.warmup_s, a.duration_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
