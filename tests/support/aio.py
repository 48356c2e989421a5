"""Running coroutines in tests: a safety-net timeout, and waiting on a condition.

The timeouts are guards against hangs, never assertions about speed (the machines are shared).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["eventually", "run", "until"]


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 60.0) -> T:
    """``asyncio.run(coro)``, failing after ``timeout_s`` instead of hanging."""

    async def guarded() -> T:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(guarded())


async def until(predicate: Callable[[], object], timeout_s: float = 10.0, what: str = "",
                every_s: float = 0.01) -> None:
    """Poll ``predicate`` until it is truthy; fail after ``timeout_s`` of loop time."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or predicate}")
        await asyncio.sleep(every_s)


async def eventually(check: Callable[[], Awaitable[object]], timeout_s: float = 10.0,
                     what: str = "", every_s: float = 0.1) -> None:
    """:func:`until` for an asynchronous check (e.g. a MAVSDK query)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not await check():
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or check}")
        await asyncio.sleep(every_s)
