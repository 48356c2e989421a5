"""Bench: telemetry-to-set-point latency across the zenoh bus, two processes, beside bare zenoh.

    .venv/bin/python -m bench.bench_bus                      # N = 50, 250, 1000 at 20 Hz, 5 s
    .venv/bin/python -m bench.bench_bus --n 50 --rate-hz 10 --duration-s 10

Two paths are measured in the same run, each between this process (the planner) and a child
process (the link) joined by TCP on 127.0.0.1; latency is from a message's publication to its
answer's arrival:

bus   The child is a link process: a MemoryLink with N vehicles reporting at --rate-hz (the
      control rate), behind a LinkBridge that publishes one state batch per period
      (P/batch/<link>/state, gcs.bus.batch). This process is the planner: a BusFleet whose state
      callback answers each vehicle at once with set_velocity, which the fleet sends as one
      set-point batch per step (P/batch/<link>/setpoint). The child measures, per vehicle, in its
      own clock, from the state's publication in its batch to the moment the LinkBridge applied
      the set point computed from it (the bridge's guard keeps each state's publication time, by
      seq, to judge freshness: the same round trip).
bare  The same pattern with raw bytes of the same sizes and no decoding: the child publishes one
      message of a state batch's size per period, this process answers each with one message of
      a set-point batch's size; the child measures the round trip (each message stands for N
      vehicles). Same QoS as the bus.

The planner answers at once, so the numbers exclude the control step's own wait (a state waits
up to one control period for the next step in the service). Targets (issue 13): at N = 50 p99
at most 5 ms (beyond that wait); at N = 1000 p99 within one control period. CPU is each
process's time.process_time over the measured window divided by N and the window (bus CPU per
vehicle per second). Ctrl-C stops the run and its children.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.bus.batch import encode_setpoints, encode_states  # noqa: E402
from gcs.bus.guard import GuardSettings  # noqa: E402
from gcs.bus.keys import KeySpace  # noqa: E402
from gcs.bus.link_bridge import LinkBridge  # noqa: E402
from gcs.bus.remote import BusFleet  # noqa: E402
from gcs.bus.schema import Setpoint, VehicleState  # noqa: E402
from gcs.bus.session import (  # noqa: E402
    QOS_SETPOINT,
    QOS_TELEMETRY,
    SessionOptions,
    listen_locators,
    open_session,
)
from gcs.bus.tuning import settle_heap  # noqa: E402
from links.base import LandedState, VehicleTelemetry  # noqa: E402
from links.memory import MemoryLink  # noqa: E402

KEYS = KeySpace.for_mission("bench")
LINK = "bench-link"


def vehicle_ids(n: int) -> list[str]:
    return [f"v{i:04d}" for i in range(n)]


def batch_sizes(n: int) -> tuple[int, int]:
    """Bytes of a state batch and a set-point batch of ``n`` vehicles."""
    ids = vehicle_ids(n)
    states = [VehicleState(vehicle_id=v, seq=123456, stamp_s=1234.5, sent_s=time.time(),
                           position=(1.2, -2.3, 3.4), velocity=(0.1, 0.2, -0.3), battery_v=12.3,
                           battery_remaining=0.87, armed=True, mode="OFFBOARD",
                           landed=LandedState.IN_AIR, autopilot="px4", source=LINK) for v in ids]
    sps = [Setpoint(vehicle_id=v, seq=1, velocity=(0.1, 0.2, 0.3), sent_s=time.time(),
                    state_seq=123456, state_stamp_s=1234.5) for v in ids]
    return (len(encode_states(states, sent_s=time.time(), source=LINK)),
            len(encode_setpoints(sps, sent_s=time.time(), source="planner")))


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


async def orphan_guard() -> None:
    """End a child whose parent died (Ctrl-C, kill): no process is left behind."""
    parent = os.getppid()
    while os.getppid() == parent:
        await asyncio.sleep(0.2)
    os._exit(3)


# child processes (the link side)


async def child_bus(endpoint: str, n: int, rate_hz: float, warmup_s: float, run_s: float) -> dict:
    guard = asyncio.create_task(orphan_guard())
    session = open_session(SessionOptions(connect=(endpoint,)))
    link = MemoryLink(vehicle_ids(n))
    loop = asyncio.get_running_loop()
    lat: list[float] = []
    t_record = t_end = math.inf  # set once the bridge is up (its start-up is not measured)

    def on_setpoint(vid: str, sp: Setpoint) -> None:
        now = time.monotonic()
        if t_record <= now <= t_end + 0.5 and sp.state_stamp_s is not None \
                and sp.state_stamp_s >= t_record:
            # The guard's own round trip: from the state's publication (in its batch) to the
            # set point computed from it being applied, on this process's clock.
            age = bridge._vehicles[vid].guard.age(sp.state_seq, loop.time())
            if age is not None:
                lat.append(age)

    # Cap at twice the report rate, so that report jitter does not meet the rate limit.
    # The guard's bounds wide open: every set point is measured, none is held for lateness.
    bridge = LinkBridge(session, link, KEYS, name=LINK, max_rate_hz=2 * rate_hz,
                        on_setpoint=on_setpoint,
                        guard=GuardSettings(max_age_s=60.0, hold_after_s=60.0))
    await bridge.start()
    t_record = time.monotonic() + warmup_s
    t_end = t_record + run_s
    vs = [link.vehicle(v) for v in vehicle_ids(n)]
    pos, vel = [1.2345, -2.3456, 3.4567], [0.1234, 0.2345, -0.3456]

    def report_all() -> None:
        for v in vs:
            v.report(pos, vel, stamp_s=time.monotonic(), battery_v=12.34, battery_remaining=0.87,
                     armed=True, mode="OFFBOARD", landed=LandedState.IN_AIR, autopilot="px4")

    await tick(rate_hz, warmup_s, report_all)
    settle_heap(collect=False)  # what start-up built lives on: later collections skip it (p99)
    cpu0 = time.process_time()
    await tick(rate_hz, run_s, report_all)
    cpu = time.process_time() - cpu0
    await asyncio.sleep(0.5)  # the last answers
    await bridge.close()
    session.close()
    guard.cancel()
    return {"latencies_s": lat, "cpu_s": cpu, "sent": run_s * rate_hz * n}


async def child_bare(endpoint: str, n: int, rate_hz: float, warmup_s: float,
                     run_s: float) -> dict:
    guard = asyncio.create_task(orphan_guard())
    session = open_session(SessionOptions(connect=(endpoint,)))
    state_bytes, _ = batch_sizes(n)
    lat: list[float] = []
    t_record = time.monotonic() + warmup_s

    def on_pong(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        (t0,) = struct.unpack_from("<d", sample.payload.to_bytes())
        if t0 >= t_record:
            lat.append(now - t0)

    sub = session.declare_subscriber("bench/pong", on_pong)
    pub = QOS_TELEMETRY.publisher(session, "bench/ping")
    pad = b"x" * (state_bytes - 8)
    loop = asyncio.get_running_loop()
    end_wait = loop.time() + 30.0
    while not pub.matching_status.matching and loop.time() < end_wait:
        await asyncio.sleep(0.01)
    await tick(rate_hz, warmup_s, lambda: pub.put(struct.pack("<d", time.monotonic()) + pad))
    cpu0 = time.process_time()
    await tick(rate_hz, run_s, lambda: pub.put(struct.pack("<d", time.monotonic()) + pad))
    cpu = time.process_time() - cpu0
    await asyncio.sleep(0.5)
    sub.undeclare()
    pub.undeclare()
    session.close()
    guard.cancel()
    return {"latencies_s": lat, "cpu_s": cpu, "sent": run_s * rate_hz}


# this process (the planner side)


class Children:
    """Child processes of this run; all are ended on the way out, whatever happens."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def spawn(self, out: Path, *args: str) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--child", str(out), *args],
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            start_new_session=True,  # Ctrl-C reaches this process only; it ends the children
        )
        self.procs.append(p)
        return p

    def end_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()


async def wait_child(p: subprocess.Popen, out: Path, timeout_s: float) -> dict:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while p.poll() is None:
        if loop.time() > end:
            raise RuntimeError("child did not finish in time")
        await asyncio.sleep(0.05)
    if p.returncode != 0:
        raise RuntimeError(f"child failed with {p.returncode}")
    return json.loads(out.read_text())


def planner_session() -> tuple[zenoh.Session, str]:
    s = open_session(
        SessionOptions(listen=("tcp/127.0.0.1:0",), overrides=(("adminspace/enabled", "true"),))
    )
    return s, listen_locators(s)[0]


async def run_bus(children: Children, tmp: Path, n: int, rate_hz: float, warmup_s: float,
                  run_s: float) -> dict:
    session, ep = planner_session()
    fleet = BusFleet(session, KEYS, vehicle_ids(n), shard_behind_s=60.0)
    answer = np.array([0.1, 0.2, 0.3])
    first = asyncio.Event()

    def on_state(t: VehicleTelemetry) -> None:
        fleet.handles[t.vehicle_id].set_velocity(answer)
        first.set()

    fleet.on_state(on_state)
    await fleet.start()
    out = tmp / f"bus{n}.json"
    p = children.spawn(out, "bus", ep, str(n), str(rate_hz), str(warmup_s), str(run_s))
    try:
        # The child's start-up (a thousand vehicles' declarations) is not measured: the
        # window starts a warm-up after the first state, as the child's does.
        await asyncio.wait_for(first.wait(), 120.0)
        await asyncio.sleep(warmup_s)
        settle_heap(collect=False)
        cpu0 = time.process_time()
        await asyncio.sleep(run_s)
        cpu = time.process_time() - cpu0
        res = await wait_child(p, out, warmup_s + run_s + 60.0)
    finally:
        await fleet.close()
        session.close()
    res["planner_cpu_s"] = cpu
    return res


async def run_bare(children: Children, tmp: Path, n: int, rate_hz: float, warmup_s: float,
                   run_s: float) -> dict:
    session, ep = planner_session()
    _, sp_bytes = batch_sizes(n)
    pad = b"y" * (sp_bytes - 8)
    pong = QOS_SETPOINT.publisher(session, "bench/pong")

    def on_ping(sample: zenoh.Sample) -> None:
        pong.put(sample.payload.to_bytes()[:8] + pad)

    sub = session.declare_subscriber("bench/ping", on_ping)
    out = tmp / f"bare{n}.json"
    p = children.spawn(out, "bare", ep, str(n), str(rate_hz), str(warmup_s), str(run_s))
    try:
        await asyncio.sleep(warmup_s + 1.0)
        cpu0 = time.process_time()
        await asyncio.sleep(run_s)
        cpu = time.process_time() - cpu0
        res = await wait_child(p, out, warmup_s + run_s + 60.0)
    finally:
        sub.undeclare()
        pong.undeclare()
        session.close()
    res["planner_cpu_s"] = cpu
    return res


def row(name: str, n: int, res: dict, run_s: float) -> tuple[str, float]:
    lat = np.asarray(res["latencies_s"], dtype=float) * 1e3
    per_v = 1e6 / (n * run_s)  # CPU s -> us per vehicle per second
    cpu = f"{res['cpu_s'] * per_v:>9.1f} {res['planner_cpu_s'] * per_v:>9.1f}"
    if lat.size == 0:
        return f"{name:<22} {n:>5} {0:>8} {'-':>8} {'-':>8} {'-':>8} {cpu}", float("inf")
    p99 = float(np.percentile(lat, 99))
    return (f"{name:<22} {n:>5} {lat.size:>8} {np.percentile(lat, 50):>8.2f} {p99:>8.2f} "
            f"{lat.max():>8.2f} {cpu}   ({lat.size / res['sent']:.0%} of sent)"), p99


async def parent(ns: list[int], rate_hz: float, warmup_s: float, run_s: float) -> int:
    period_ms = 1e3 / rate_hz
    print(f"eclipse-zenoh {metadata.version('eclipse-zenoh')}, {rate_hz:g} Hz control rate, "
          f"{run_s:g} s measured after {warmup_s:g} s warm-up, 2 processes over tcp/127.0.0.1; "
          "cpu: us of CPU per vehicle per second (link, planner)")
    print(f"{'path':<22} {'N':>5} {'samples':>8} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'cpu link':>9} {'cpu plan':>9}")
    verdicts: list[str] = []
    ok = True
    children = Children()
    with tempfile.TemporaryDirectory(prefix="bench_bus_") as d:
        tmp = Path(d)
        try:
            for n in ns:
                sb, _ = batch_sizes(n)
                bare = await run_bare(children, tmp, n, rate_hz, warmup_s, run_s)
                line, bare_p99 = row(f"bare zenoh ({sb // 1024} KiB)", n, bare, run_s)
                print(line, flush=True)
                bus = await run_bus(children, tmp, n, rate_hz, warmup_s, run_s)
                line, p99 = row("batched bus", n, bus, run_s)
                print(line, flush=True)
                if n <= 50:
                    target, what = 5.0, "p99 <= 5 ms beyond the step wait"
                elif n >= 1000:
                    target, what = period_ms, f"p99 <= one control period ({period_ms:g} ms)"
                else:
                    continue
                passed = p99 <= target
                ok = ok and passed
                verdicts.append(f"N = {n}: {what}: {'PASS' if passed else 'FAIL'} "
                                f"(bus {p99:.2f} ms, bare {bare_p99:.2f} ms)")
        finally:
            children.end_all()
    for v in verdicts:
        print(v)
    return 0 if ok else 1


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        out, kind, ep, n, rate, warm, run_s = sys.argv[2:9]
        fn = child_bus if kind == "bus" else child_bare
        try:
            res = asyncio.run(fn(ep, int(n), float(rate), float(warm), float(run_s)))
        except KeyboardInterrupt:  # ended by the parent (SIGTERM) or Ctrl-C
            return 130
        Path(out).write_text(json.dumps(res))
        return 0
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[50, 250, 1000])
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--warmup-s", type=float, default=1.5)
    p.add_argument("--duration-s", type=float, default=5.0)
    a = p.parse_args()
    try:
        return asyncio.run(parent(a.n, a.rate_hz, a.warmup_s, a.duration_s))
    except KeyboardInterrupt:
        print("bench_bus: interrupted; child processes ended", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Ctrl-C and SIGTERM end the run (and its children) even where the shell started this
    # with SIGINT ignored (a background job).
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(AttributeError, ValueError):
            signal.signal(sig, signal.default_int_handler)
    sys.exit(main())
