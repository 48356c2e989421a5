"""Helpers shared by the bus tests: real zenoh sessions on 127.0.0.1, and a fast-polling wait.

Every session has multicast scouting off and explicit endpoints. A listening session binds
``tcp/127.0.0.1:0`` and its real port is read back from its admin space.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import zenoh

from gcs.bus.session import SessionOptions, listen_locators, open_session
from tests.support.aio import until

__all__ = ["ADMIN", "connecting_session", "listening_session", "session_pair", "wait_until"]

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
    """A session connected to ``endpoint`` (no listening socket of its own)."""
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


async def wait_until(predicate: Callable[[], object], timeout_s: float = 15.0) -> None:
    """:func:`tests.support.aio.until`, polling fast (bus round trips are milliseconds)."""
    await until(predicate, timeout_s, every_s=0.005)
