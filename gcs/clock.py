"""Time, injected: the live service reads the event loop's monotonic clock through this object
and tests can substitute their own. Seconds everywhere."""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

__all__ = ["Clock", "LoopClock"]


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic time, s (the same time base as ``VehicleTelemetry.received_s``)."""
        ...

    async def sleep_until(self, t: float) -> None: ...


class LoopClock:
    """The asyncio loop's clock (``time.monotonic`` on the default loop)."""

    def now(self) -> float:
        try:
            return asyncio.get_running_loop().time()
        except RuntimeError:
            return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)
