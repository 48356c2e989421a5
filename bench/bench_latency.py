"""Telemetry in -> set point out, through the real MAVLink link and simulated PX4 vehicles.

    .venv/bin/python -m bench.bench_latency [--sizes 7,50] [--seconds 15] [--sim-process]

For every set point the supervisor sends, two intervals from the arrival (link receive time) of
the newest telemetry sample it was computed from:
- "wait": until the control step that used it began (the sample waits for the next tick; at
  20 Hz up to 50 ms, by design);
- "total": until the set point was handed to the link's socket.
"excess" = total - wait is the service's own latency (estimator, planner, encoding, send), which
the target bounds: p99 within 5 ms beyond the wait. By default one process runs the simulated
vehicles, the links and the planner, so the figures include their competition for the same
core; with ``--sim-process`` the vehicles run in a ``gcs sim`` process of their own, as real
vehicles would be elsewhere.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gcs.app.service import open_links
from gcs.flight.supervisor import Supervisor
from gcs.mission import parse_mission
from links.base import VehicleHandle
from links.clock import LoopClock
from tests.support.net import free_udp_range


class Timed(VehicleHandle):
    """A handle that records, per set point, the newest telemetry's arrival and the send time."""

    def __init__(self, inner: VehicleHandle, tick: list[float], out: list[tuple[float, ...]]):
        self.inner = inner
        self.vehicle_id = inner.vehicle_id
        self.tick = tick
        self.out = out

    def telemetry(self):
        return self.inner.telemetry()

    def connected(self) -> bool:
        return self.inner.connected()

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        tel = self.inner.telemetry()
        self.inner.set_velocity(velocity_enu)
        sent = time.monotonic()
        if tel is not None:
            self.out.append((tel.received_s, self.tick[0], sent))

    async def arm(self) -> None:
        await self.inner.arm()

    async def disarm(self) -> None:
        await self.inner.disarm()

    async def takeoff(self, altitude_m: float) -> None:
        await self.inner.takeoff(altitude_m)

    async def start_velocity_control(self) -> None:
        await self.inner.start_velocity_control()

    async def hold(self) -> None:
        await self.inner.hold()

    async def land(self) -> None:
        await self.inner.land()

    async def emergency_stop(self) -> None:
        await self.inner.emergency_stop()


class TickClock(LoopClock):
    """The loop clock, noting when each control step wakes up."""

    def __init__(self, tick: list[float]):
        self.tick = tick

    async def sleep_until(self, t: float) -> None:
        await super().sleep_until(t)
        self.tick[0] = time.monotonic()


def mission(n: int, seconds: float, base_port: int | None = None) -> dict:
    side = float(max(6.0, 0.8 * np.ceil(np.sqrt(n)) + 4.0))
    vehicles: dict | list = {"count": n, "origin": [1.0, 1.0], "spacing": 0.7}
    if base_port is not None:  # real MAVLink URIs: the vehicles are in another process
        cols = int(np.ceil(np.sqrt(n)))
        vehicles = [{"id": f"uav{k + 1}", "link": f"udpin://127.0.0.1:{base_port + k}",
                     "system_id": k + 1,
                     "start": [1.0 + 0.7 * (k % cols), 1.0 + 0.7 * (k // cols), 0.0]}
                    for k in range(n)]
    return {
        "name": f"latency{n}",
        "vehicles": vehicles,
        "arena": {"size": [side * 2, side * 2, 3.0], "wall_influence": 0.4},
        "formation": {"shape": "arrow" if n <= 50 else "grid", "spacing": 0.6, "altitude": 1.0},
        "goals": {"points": [[side * 1.5, side, 1.0], [side * 0.5, side, 1.0]],
                  "tolerance": 0.3, "timeout_s": seconds},
        "control": {"rate_hz": 20},
        "timeouts": {"connect_s": 30, "takeoff_s": 30, "vehicle_lost_s": 2.0},
    }


@contextlib.contextmanager
def sim_process(spec: dict, base_port: int):
    """A `gcs sim` process serving the mission's vehicles on PX4's port plan from base_port."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.yaml"
        path.write_text(yaml.safe_dump(spec))
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", "sim", "--mission", str(path), "--gcs-port",
             str(base_port), "--local-port", "0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            yield proc
        finally:
            proc.terminate()
            proc.wait(20)


async def measure(n: int, seconds: float, separate: bool) -> np.ndarray:
    base = free_udp_range(n)[0] if separate else None
    spec = mission(n, seconds, base)
    m = parse_mission(spec)
    records: list[tuple[float, ...]] = []
    tick = [0.0]
    with contextlib.ExitStack() as stack:
        if separate:
            stack.enter_context(sim_process(spec, base))
        return await _fly(m, seconds, records, tick)


async def _fly(m, seconds: float, records: list, tick: list) -> np.ndarray:
    async with open_links(m) as (handles, _):
        timed = {k: Timed(h, tick, records) for k, h in handles.items()}
        sup = Supervisor(m, timed, TickClock(tick))
        await sup.connect()
        await sup.arm_and_takeoff()
        fly = asyncio.ensure_future(sup.fly_goals())
        await asyncio.sleep(seconds)
        fly.cancel()
        await asyncio.gather(fly, return_exceptions=True)
        await sup.land_all()
    return np.array(records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="7,50")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--sim-process", action="store_true",
                    help="simulated vehicles in a `gcs sim` process of their own")
    args = ap.parse_args()
    print(f"{'N':>4} {'set points':>10} {'wait p50':>9} {'total p50':>10} {'total p99':>10} "
          f"{'excess p50':>11} {'excess p99':>11}")
    for n in (int(s) for s in args.sizes.split(",")):
        r = asyncio.run(measure(n, args.seconds, args.sim_process))
        wait = (r[:, 1] - r[:, 0]) * 1e3
        total = (r[:, 2] - r[:, 0]) * 1e3
        excess = total - wait
        print(f"{n:4d} {len(r):10d} {np.median(wait):7.2f}ms {np.median(total):8.2f}ms "
              f"{np.percentile(total, 99):8.2f}ms {np.median(excess):9.2f}ms "
              f"{np.percentile(excess, 99):9.2f}ms", flush=True)


if __name__ == "__main__":
    main()
