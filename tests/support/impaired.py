"""A whole mission flown through the impairment proxy, in one process, on real loopback sockets.

The PX4-like simulator (:class:`sim.mavlink.swarm.SimSwarm`) sends each vehicle's datagrams to
a route of :class:`sim.impair.ImpairProxy`, which forwards them, impaired, to the service's own
MAVLink link (``udpin://127.0.0.1:<port>``, one per vehicle, as the mission says), and the
answers back the same way. The service is :func:`gcs.app.service.run_service`: links, bus,
supervisor, exactly as ``gcs start`` runs them. What is measured on the way:

- the summary (completed, safe, min separation on the planner's belief);
- the *true* closest approach, from the simulator's own positions sampled every 20 ms;
- the link's command resends, telemetry confirmations and refusals counted as "already" (from
  the log records of :mod:`links.mavlink.commands`);
- what the proxy dropped, reordered and passed in each direction.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.app.service import ServiceOptions, run_service
from gcs.mission import Mission, load_mission, parse_mission
from sim.impair import DirectionStats, Impairment, ImpairProxy, Route
from sim.mavlink.swarm import SimSwarm
from tests.support.net import free_udp_port

__all__ = ["ImpairedRun", "fly_impaired"]

SAMPLE_S = 0.02


@dataclass
class ImpairedRun:
    """What one impaired mission gave."""

    summary: dict
    true_min_separation_m: float
    resends: int
    confirmed: int
    already: int
    proxy: dict[str, DirectionStats]
    messages: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        s = self.summary
        return bool(s["completed"] and s["safe"] and self.true_min_separation_m >= 0.2)

    def line(self) -> str:
        s, fwd, rev = self.summary, self.proxy["fwd"], self.proxy["rev"]
        return (
            f"completed={s['completed']} safe={s['safe']} "
            f"min_sep={_metres(s['min_separation_m'])} "
            f"true_min_sep={_metres(self.true_min_separation_m)} "
            f"resends={self.resends} confirmed_by_telemetry={self.confirmed} "
            f"already={self.already} dropped={fwd.dropped}/{fwd.received} up "
            f"{rev.dropped}/{rev.received} down failure={s.get('failure')!r}"
        )


def _metres(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.3f} m"


class _Counter(logging.Handler):
    """Counts the command tracker's log records by what they say."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.resends = self.confirmed = self.already = 0
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if " resent (attempt " in text:
            self.resends += 1
        elif "confirmed by telemetry" in text:
            self.confirmed += 1
            self.messages.append(text)
        elif "counted as accepted" in text:
            self.already += 1
            self.messages.append(text)


def _with_ports(mission: Mission, ports: list[int]) -> Mission:
    data = mission.model_dump()
    for v, port in zip(data["vehicles"], ports, strict=True):
        v["link"] = f"udpin://127.0.0.1:{port}"
    return parse_mission(data)


def _min_pair_distance(p: np.ndarray) -> float:
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    d[np.diag_indices(len(p))] = math.inf
    return float(d.min())


async def _fly(mission: Mission, impairment: Impairment, seed: int, workdir: Path) -> ImpairedRun:
    n = len(mission.vehicle_list())
    ports = [free_udp_port() for _ in range(n)]
    mission = _with_ports(mission, ports)
    sysids = [v.system_id or k + 1 for k, v in enumerate(mission.vehicle_list())]
    routes = [Route(("127.0.0.1", 0), ("127.0.0.1", p)) for p in ports]
    closest = [math.inf]
    counter = _Counter()
    logger = logging.getLogger("links.mavlink.commands")
    level = logger.level
    logger.addHandler(counter)
    logger.setLevel(logging.DEBUG)
    try:
        async with ImpairProxy(routes, impairment, seed=seed) as proxy:
            listen = [port for _, port in proxy.listen_addresses]
            swarm = SimSwarm(
                mission.start_positions(),
                sysids,
                gcs_ports=listen,
                local_base_port=0,
                floor_z=float(mission.arena.lo[2]),
            )
            async with swarm:

                async def watch() -> None:
                    while True:
                        closest[0] = min(closest[0], _min_pair_distance(swarm.true_positions()))
                        await asyncio.sleep(SAMPLE_S)

                watcher = asyncio.ensure_future(watch())
                try:
                    summary = await run_service(
                        mission, ServiceOptions(summary_path=workdir / f"summary-{seed}.json")
                    )
                finally:
                    watcher.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await watcher
            stats = proxy.stats()
    finally:
        logger.removeHandler(counter)
        logger.setLevel(level)
    return ImpairedRun(
        summary.as_dict(),
        closest[0],
        counter.resends,
        counter.confirmed,
        counter.already,
        stats,
        counter.messages,
    )


def fly_impaired(
    mission_path: Path, impairment: Impairment, seed: int, workdir: Path, timeout_s: float = 240.0
) -> ImpairedRun:
    """Fly ``mission_path`` through the proxy with ``impairment`` both ways and ``seed``."""
    mission = load_mission(mission_path)
    return asyncio.run(asyncio.wait_for(_fly(mission, impairment, seed, workdir), timeout_s))
