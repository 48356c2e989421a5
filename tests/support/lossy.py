"""A lossy in-process peer for the MAVLink link: the PX4-like simulator's sans-IO core behind a
channel impaired by the proxy's own scheduler (:class:`sim.impair.Scheduler`), on a
:class:`~links.clock.ManualClock`. Deterministic for a seed: no sockets, no wall clock.

:class:`LossyWire` is the link's transport: what the link sends is admitted (or dropped,
delayed, reordered) on the way down and handed to the simulated vehicles at its departure
time; what the vehicles send comes back up the same way. :func:`drive` runs a coroutine that
uses the link while it advances the clock and the vehicles in small steps.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import random
from collections.abc import Coroutine
from typing import Any, TypeVar

import numpy as np

from links.clock import ManualClock
from links.mavlink.transports import Address, Receiver, Transport
from sim.impair import Impairment, Scheduler
from sim.mavlink.codec import DatagramParser, VehicleEncoder
from sim.mavlink.core import SwarmCore

__all__ = ["LossyWire", "drive"]

T = TypeVar("T")
STEP_S = 0.005  # the simulated vehicles' and the channel's time step, s


class LossyWire(Transport):
    """The link's transport to ``swarm`` through an impaired channel (each direction its own
    seeded scheduler). One MAVLink frame per datagram."""

    fixed_peer = True

    def __init__(
        self, clock: ManualClock, swarm: SwarmCore, impairment: Impairment, seed: int
    ) -> None:
        super().__init__()
        self.clock = clock
        self.swarm = swarm
        self.down = Scheduler(impairment, random.Random(f"{seed}:down"))
        self.up = Scheduler(impairment, random.Random(f"{seed}:up"))
        self._encoders = [VehicleEncoder(sid) for sid in swarm.system_ids]
        self._parser = DatagramParser()
        self._queue: list[tuple[float, int, bool, bytes]] = []  # (departure, seq, down?, data)
        self._seq = itertools.count()
        self._receiver: Receiver | None = None
        self.true_positions: list[np.ndarray] = []

    async def open(self, receiver: Receiver) -> None:
        self._receiver = receiver

    async def close(self) -> None:
        self._receiver = None

    def send(self, data: bytes, addr: Address | None) -> bool:
        self._admit(self.down, True, data)
        return True

    def _admit(self, scheduler: Scheduler, down: bool, data: bytes) -> None:
        for t, _ in scheduler.admit(self.clock.now()):
            heapq.heappush(self._queue, (t, next(self._seq), down, data))

    def step(self, now: float) -> None:
        """Deliver what is due at ``now`` both ways, then advance the vehicles to ``now``."""
        swarm = self.swarm
        while self._queue and self._queue[0][0] <= now:
            _, _, down, data = heapq.heappop(self._queue)
            if not down:
                if self._receiver is not None:
                    self._receiver.datagram_received(data, "vehicle")
                continue
            for msg in self._parser.feed(data):
                for i in range(swarm.n):
                    for reply in swarm.receive(i, msg, now):
                        self._admit(self.up, False, self._encoders[i].encode(reply))
        for i, msg in swarm.advance(now):
            self._admit(self.up, False, self._encoders[i].encode(msg))
        self.true_positions.append(swarm.positions)


def drive(
    clock: ManualClock,
    wire: LossyWire,
    coro: Coroutine[Any, Any, T],
    limit_s: float = 300.0,
) -> T:
    """Run ``coro`` (which uses a link on ``clock`` and ``wire``) to its end, advancing virtual
    time in steps of :data:`STEP_S`; fail if it takes more than ``limit_s`` s of virtual time."""

    async def main() -> T:
        task = asyncio.ensure_future(coro)
        end = clock.now() + limit_s
        while not task.done():
            if clock.now() > end:
                task.cancel()
                raise AssertionError(f"not done after {limit_s} s of virtual time")
            clock.advance(STEP_S)
            wire.step(clock.now())
            for _ in range(4):
                await asyncio.sleep(0)
        return task.result()

    return asyncio.run(main())
