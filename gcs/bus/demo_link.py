"""A stand-alone link process with in-memory vehicles, for demos and process-level tests.

    python -m gcs.bus.demo_link --connect tcp/127.0.0.1:7447 --vehicles v1,v2,v3

Each vehicle integrates its newest velocity set point (position += velocity * dt, m and m/s world
ENU) and reports at ``--rate-hz``; a :class:`~gcs.bus.link_bridge.LinkBridge` puts them on the
bus. Prints ``READY <bridge name>`` on stdout once the bridge is declared. Stops on SIGINT or
SIGTERM, or after ``--duration-s``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from pathlib import Path

import numpy as np

from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.session import SessionOptions, endpoints_arg, open_session_async
from links.base import LandedState
from links.memory import MemoryLink

__all__ = ["main", "run_demo_link"]


async def run_demo_link(
    options: SessionOptions,
    keys: KeySpace,
    vehicle_ids: list[str],
    *,
    rate_hz: float = 20.0,
    duration_s: float | None = None,
    name: str | None = None,
) -> None:
    """Serve ``vehicle_ids`` from a :class:`MemoryLink` on the bus until SIGINT, SIGTERM or
    ``duration_s`` (s); each vehicle flies its newest set point and reports at ``rate_hz``."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    session = await open_session_async(options)
    link = MemoryLink(vehicle_ids)
    await link.start()
    bridge = LinkBridge(session, link, keys, name=name, max_rate_hz=max(rate_hz, 1.0))
    try:
        await bridge.start()
        print(f"READY {bridge.name}", flush=True)
        dt = 1.0 / rate_hz
        pos = {vid: np.array([2.0 * i, 0.0, 0.0]) for i, vid in enumerate(vehicle_ids)}
        end = None if duration_s is None else loop.time() + duration_s
        while not stop.is_set() and (end is None or loop.time() < end):
            for vid in vehicle_ids:
                v = link.vehicle(vid)
                vel = v.last_velocity if v.last_velocity is not None else np.zeros(3)
                pos[vid] = pos[vid] + vel * dt
                v.report(
                    pos[vid],
                    vel,
                    battery_v=12.4,
                    battery_remaining=0.9,
                    mode="OFFBOARD",
                    landed=LandedState.IN_AIR,
                    autopilot="memory",
                )
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), dt)
    finally:
        await bridge.close()
        await link.close()
        await asyncio.to_thread(session.close)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.bus.demo_link", description=__doc__)
    p.add_argument("--zenoh-config", type=Path)
    p.add_argument("--connect", action="append")
    p.add_argument("--listen", action="append")
    p.add_argument("--mode", choices=("peer", "client"))
    p.add_argument("--prefix", default="swarm/default")
    p.add_argument("--vehicles", default="v1,v2,v3")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--duration-s", type=float)
    p.add_argument("--name")
    a = p.parse_args(argv)
    options = SessionOptions(
        config_file=a.zenoh_config,
        connect=endpoints_arg(a.connect),
        listen=endpoints_arg(a.listen),
        mode=a.mode,
    )
    ids = [v.strip() for v in a.vehicles.split(",") if v.strip()]
    asyncio.run(
        run_demo_link(
            options,
            KeySpace(a.prefix),
            ids,
            rate_hz=a.rate_hz,
            duration_s=a.duration_s,
            name=a.name,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
