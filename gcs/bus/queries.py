"""Answering zenoh queries: how the link side serves one vehicle command (run the handle's
coroutine on a clock with a deadline, answer with a :class:`~gcs.bus.schema.CommandResult`), and
the error reply and release every queryable of the bus uses. None of them raises."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Coroutine
from typing import Any

import zenoh

from gcs.bus.schema import Command, CommandName, CommandResult, CommandStatus, encode
from links.base import VehicleHandle
from links.clock import Clock

__all__ = ["ask", "drop_query", "invoke", "reply", "reply_err", "result", "wait_queryable",
           "within"]

log = logging.getLogger(__name__)


async def invoke(handle: VehicleHandle, cmd: Command) -> None:
    name = cmd.command
    if name is CommandName.ARM:
        await handle.arm()
    elif name is CommandName.DISARM:
        await handle.disarm()
    elif name is CommandName.TAKEOFF:
        await handle.takeoff(float(cmd.altitude_m))  # type: ignore[arg-type]
    elif name is CommandName.START_VELOCITY_CONTROL:
        await handle.start_velocity_control()
    elif name is CommandName.HOLD:
        await handle.hold()
    elif name is CommandName.LAND:
        await handle.land()
    elif name is CommandName.EMERGENCY_STOP:
        await handle.emergency_stop()


async def within(clock: Clock, timeout_s: float, coro: Coroutine[Any, Any, None]) -> None:
    """``asyncio.wait_for`` on an injected clock: await ``coro``; once ``timeout_s`` has passed
    on ``clock``, cancel it and raise TimeoutError."""
    work = asyncio.ensure_future(coro)
    deadline = asyncio.ensure_future(clock.sleep_until(clock.now() + timeout_s))
    timed_out = False
    try:
        await asyncio.wait((work, deadline), return_when=asyncio.FIRST_COMPLETED)
        timed_out = not work.done()
    finally:  # also when this task is cancelled: nothing is left running
        deadline.cancel()
        if not work.done():
            work.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await work
    if timed_out:
        raise TimeoutError
    work.result()


def result(
    vid: str,
    status: CommandStatus,
    *,
    command: str = "unknown",
    request_id: str = "",
    detail: str = "",
) -> CommandResult:
    return CommandResult(
        vehicle_id=vid,
        command=command[:64],
        request_id=request_id[:64],
        status=status,
        detail=detail[:1024],
    )


def reply(query: zenoh.Query, key: str, result: CommandResult) -> None:
    try:
        query.reply(key, encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)
    except Exception as e:  # the querier gave up (timeout) or the session closed
        log.debug("command reply on %s not sent: %s", key, e)
    finally:
        drop_query(query)


def reply_err(query: zenoh.Query, message: str) -> None:
    """Answer ``query`` with an error reply (the querier may have given up: not raised)."""
    try:
        query.reply_err(message.encode())
    except Exception as e:
        log.debug("error reply not sent: %s", e)
    finally:
        drop_query(query)


def drop_query(query: zenoh.Query) -> None:
    """Release ``query`` now (zenoh answers the querier's "final" once every holder dropped it)."""
    with contextlib.suppress(Exception):
        query.drop()


async def wait_queryable(querier: zenoh.Querier, wait_s: float) -> None:
    """Wait up to ``wait_s`` (s) for a queryable to match ``querier`` (declarations reach a
    new session shortly after it connects); on timeout the caller queries all the same, and
    the answer (none) says what happened."""
    loop = asyncio.get_running_loop()
    matched = asyncio.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            loop.call_soon_threadsafe(matched.set)

    listener = querier.declare_matching_listener(on_status)
    try:
        if not querier.matching_status.matching:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(matched.wait(), wait_s)
    finally:
        listener.undeclare()


async def ask(session: zenoh.Session, key: str, timeout_s: float) -> list[zenoh.Reply]:
    """Every reply to one query on ``key`` (a key expression) within ``timeout_s`` (s), once a
    queryable matches it (or the wait is over): the client side of a queryable."""
    querier = session.declare_querier(key, timeout=timeout_s)
    try:
        await wait_queryable(querier, timeout_s)
        return await asyncio.to_thread(lambda: list(querier.get()))
    finally:
        querier.undeclare()
