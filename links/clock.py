"""Time, injected: the one clock protocol of the project, and its two implementations.

Everything that waits or stamps (the supervisor, the links' protocol cores, the simulators, the
fast-time simulator) takes a :class:`Clock` instead of calling ``time`` or ``asyncio.sleep``:
:class:`LoopClock` in the live service, :class:`ManualClock` where a test or a simulation drives
time itself. Seconds everywhere; a leaf module (standard library only), so that ``gcs``,
``links`` and ``sim`` can all share it.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol

__all__ = ["Clock", "LoopClock", "ManualClock"]


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic time, s (the same time base as ``VehicleTelemetry.received_s``)."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once, after one yield to the loop, if it already is)."""
        ...


class LoopClock:
    """The real clock: the asyncio loop's (``time.monotonic`` on the default loop)."""

    def now(self) -> float:
        try:
            return asyncio.get_running_loop().time()
        except RuntimeError:
            return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        await asyncio.sleep(delay if delay > 0 else 0)


class ManualClock:
    """Virtual time that moves only when told to: tests and fast-time simulation.

    ``sleep_until`` parks the caller until :meth:`advance` (or :meth:`advance_to`) moves time
    past its deadline; sleepers wake in deadline order. Nothing here reads the wall clock, so a
    test can prove that something does *not* happen within 3 s without waiting 3 s.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()

    def now(self) -> float:
        return self._now

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (float(t), next(self._seq), fut))
        await fut

    def next_deadline(self) -> float | None:
        """The earliest deadline anyone is sleeping until, s (None when nobody sleeps)."""
        while self._sleepers and self._sleepers[0][2].done():  # cancelled sleepers
            heapq.heappop(self._sleepers)
        return self._sleepers[0][0] if self._sleepers else None

    def advance_to(self, t: float) -> None:
        """Move time to ``t`` (never backwards) and wake every sleeper whose deadline passed."""
        self._now = max(self._now, float(t))
        while self._sleepers and self._sleepers[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)

    def advance(self, dt: float) -> None:
        self.advance_to(self._now + dt)

    async def run_for(self, duration: float, step: float = 0.01) -> None:
        """Advance ``duration`` seconds in steps of ``step``, letting woken tasks run after
        each step (for tests of periodic behaviour)."""
        end = self._now + duration
        while self._now < end - 1e-12:
            self.advance_to(min(end, self._now + step))
            for _ in range(5):
                await asyncio.sleep(0)
