"""Telemetry in -> set point out, through the real MAVLink link and simulated PX4 vehicles.

    .venv/bin/python bench/bench_latency.py [--sizes 7,50] [--seconds 15]

For every set point the supervisor sends, two intervals from the arrival (link receive time) of
the newest telemetry sample it was computed from:
- "wait": until the control step that used it began (the sample waits for the next tick; at
  20 Hz up to 50 ms, by design);
- "total": until the set point was handed to the link's socket.
"excess" = total - wait is the service's own latency (estimator, planner, encoding, send), which
the target bounds: p99 within 5 ms beyond the wait. One process runs the simulated vehicles, the
links and the planner, so the figures include their competition for the same core.
"""

from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np

from gcs.clock import LoopClock
from gcs.mission import parse_mission
from gcs.service import open_links
from gcs.supervisor import Supervisor
from links.base import VehicleHandle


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


def mission(n: int, seconds: float) -> dict:
    side = max(6.0, 0.8 * np.ceil(np.sqrt(n)) + 4.0)
    return {
        "name": f"latency{n}",
        "vehicles": {"count": n, "origin": [1.0, 1.0], "spacing": 0.7},
        "arena": {"size": [side * 2, side * 2, 3.0], "wall_influence": 0.4},
        "formation": {"shape": "arrow" if n <= 50 else "grid", "spacing": 0.6, "altitude": 1.0},
        "goals": {"points": [[side * 1.5, side, 1.0], [side * 0.5, side, 1.0]],
                  "tolerance": 0.3, "timeout_s": seconds},
        "control": {"rate_hz": 20},
        "timeouts": {"connect_s": 30, "takeoff_s": 30, "vehicle_lost_s": 2.0},
    }


async def measure(n: int, seconds: float) -> np.ndarray:
    m = parse_mission(mission(n, seconds))
    records: list[tuple[float, ...]] = []
    tick = [0.0]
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
    args = ap.parse_args()
    print(f"{'N':>4} {'set points':>10} {'wait p50':>9} {'total p50':>10} {'total p99':>10} "
          f"{'excess p50':>11} {'excess p99':>11}")
    for n in (int(s) for s in args.sizes.split(",")):
        r = asyncio.run(measure(n, args.seconds))
        wait = (r[:, 1] - r[:, 0]) * 1e3
        total = (r[:, 2] - r[:, 0]) * 1e3
        excess = total - wait
        print(f"{n:4d} {len(r):10d} {np.median(wait):7.2f}ms {np.median(total):8.2f}ms "
              f"{np.percentile(total, 99):8.2f}ms {np.median(excess):9.2f}ms "
              f"{np.percentile(excess, 99):9.2f}ms", flush=True)


if __name__ == "__main__":
    main()
