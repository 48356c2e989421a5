"""Helpers shared by the bus tests: real zenoh sessions on 127.0.0.1, waiting on conditions.

Every session has multicast scouting off and explicit endpoints. A listening session binds
``tcp/127.0.0.1:0`` and its real port is read back from its admin space.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Coroutine, Iterator
from typing import Any, TypeVar

import zenoh

from gcs.bus.session import SessionOptions, listen_locators, open_session

T = TypeVar("T")

ADMIN = (("adminspace/enabled", "true"),)


def listening_session(
    mode: str | None = None,
    overrides: tuple[tuple[str, str], ...] = (),
    proto: str = "tcp",
    connect: tuple[str, ...] = (),
) -> tuple[zenoh.Session, str]:
    """A session listening on an OS-chosen loopback port (and connecting to ``connect``), and
    its endpoint."""
    s = open_session(
        SessionOptions(
            listen=(f"{proto}/127.0.0.1:0",),
            connect=connect,
            mode=mode,
            overrides=ADMIN + overrides,
        )
    )
    locs = [x for x in listen_locators(s) if x.startswith(f"{proto}/")]
    if not locs:
        s.close()
        raise RuntimeError("listening session reports no locator")
    return s, locs[0]


def connecting_session(
    endpoint: str, mode: str | None = None, overrides: tuple[tuple[str, str], ...] = ()
) -> zenoh.Session:
    return open_session(SessionOptions(connect=(endpoint,), mode=mode, overrides=overrides))


@contextlib.contextmanager
def session_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session, str]]:
    """(listening session, connected session, endpoint); both closed afterwards."""
    a, ep = listening_session()
    b = None
    try:
        b = connecting_session(ep)
        yield a, b, ep
    finally:
        if b is not None and not b.is_closed():
            b.close()
        if not a.is_closed():
            a.close()


async def wait_until(
    predicate: Callable[[], object], timeout_s: float = 15.0, every_s: float = 0.005
) -> None:
    """Poll ``predicate`` until it is truthy; fail the test after ``timeout_s``.

    ``timeout_s`` is a safety net against hangs, not an assertion about speed.
    """
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not predicate():
        if loop.time() > end:
            raise AssertionError(f"condition not met within {timeout_s} s: {predicate}")
        await asyncio.sleep(every_s)


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 60.0) -> T:
    async def guarded() -> T:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(guarded())
