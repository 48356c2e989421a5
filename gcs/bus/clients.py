"""One-shot bus clients behind the CLI: ``gcs goal``, ``gcs land``, ``gcs status``, ``gcs watch``.

Each takes the parsed session options and the mission's key space. A function given a
``session`` uses it and leaves it open; otherwise it opens one from the options and closes it
(closing flushes what was published).

The status comes back in its wire form (:func:`query_status`, what ``gcs status`` prints as JSON)
or as the service's own :class:`~gcs.mission.status.MissionStatus` (:func:`query_mission_status`).

A live goal is a query (:func:`submit_goal`, what ``gcs goal`` does): the planner checks it as it
checked the mission's goals and answers accepted or refused with the reason. Land requests (and
goals sent with :func:`send_goal`, the unacknowledged put of the bus's first version) are
published reliably once a subscriber (the planner) is known to be there: publishing into an empty
bus would silently go nowhere, so the call raises :class:`NoListener` instead.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from gcs.bus.keys import KeySpace
from gcs.bus.queries import ask, wait_queryable
from gcs.bus.schema import (
    BusMessage,
    Goal,
    GoalReply,
    LandRequest,
    PayloadError,
    SwarmStatus,
    decode,
    encode,
)
from gcs.bus.session import QOS_COMMAND, SessionOptions, open_session_async
from gcs.bus.watch import WatchModel, watch
from gcs.mission.status import MissionStatus

M = TypeVar("M", bound=BusMessage)

__all__ = [
    "GoalUnanswered",
    "NoListener",
    "StatusUnavailable",
    "WatchModel",
    "discover_prefixes",
    "query_mission_status",
    "query_status",
    "request_land",
    "send_goal",
    "submit_goal",
    "watch",
]


class NoListener(RuntimeError):
    """Nobody subscribes to the key: the planner is not running or not reachable."""


class StatusUnavailable(RuntimeError):
    """The status query got no usable answer; the message says why."""


class GoalUnanswered(RuntimeError):
    """A planner heard the goal but gave no decision (an error reply); the message says why."""


async def _with_session(
    options: SessionOptions, session: zenoh.Session | None
) -> tuple[zenoh.Session, bool]:
    if session is not None:
        return session, False
    return await open_session_async(options), True


async def _close(session: zenoh.Session, own: bool) -> None:
    if own:
        await asyncio.to_thread(session.close)


async def _wait_matching(pub: zenoh.Publisher, wait_s: float) -> bool:
    """True once a subscriber matches ``pub`` (declarations arrive shortly after connecting)."""
    loop = asyncio.get_running_loop()
    matched = asyncio.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            loop.call_soon_threadsafe(matched.set)

    listener = pub.declare_matching_listener(on_status)
    try:
        if pub.matching_status.matching:
            return True
        try:
            await asyncio.wait_for(matched.wait(), wait_s)
        except TimeoutError:
            return pub.matching_status.matching
        return True
    finally:
        listener.undeclare()


async def _publish_once(
    options: SessionOptions,
    key: str,
    msg: BusMessage,
    wait_s: float,
    session: zenoh.Session | None,
) -> None:
    s, own = await _with_session(options, session)
    try:
        pub = QOS_COMMAND.publisher(s, key)
        try:
            if not await _wait_matching(pub, wait_s):
                raise NoListener(f"no subscriber on {key} after {wait_s:g} s: is the planner up?")
            pub.put(encode(msg))
        finally:
            pub.undeclare()
    finally:
        await _close(s, own)


async def send_goal(
    options: SessionOptions,
    keys: KeySpace,
    x: float,
    y: float,
    z: float,
    *,
    wait_s: float = 3.0,
    source: str = "cli",
    wall: Callable[[], float] = time.time,
    session: zenoh.Session | None = None,
) -> Goal:
    """Publish a new live goal (x, y, z m world ENU) on ``P/goal``, unacknowledged (prefer
    :func:`submit_goal`); raises :class:`NoListener` or pydantic's ValidationError for a
    non-finite or absurd position."""
    goal = Goal(position=(x, y, z), sent_s=wall(), source=source[:64])
    await _publish_once(options, keys.goal, goal, wait_s, session)
    return goal


async def submit_goal(
    options: SessionOptions,
    keys: KeySpace,
    x: float,
    y: float,
    z: float,
    *,
    sender: str = "",
    timeout_s: float = 5.0,
    wall: Callable[[], float] = time.time,
    session: zenoh.Session | None = None,
) -> GoalReply:
    """Ask the planner to fly the live goal (x, y, z m world ENU), as ``sender``; returns its
    answer, accepted or refused (``reason``).

    Raises :class:`NoListener` when no planner answers on ``P/goal`` within ``timeout_s`` (s),
    :class:`GoalUnanswered` for an error reply, pydantic's ValidationError for a non-finite or
    absurd position.
    """
    goal = Goal(position=(x, y, z), sent_s=wall(), source=sender[:64])
    s, own = await _with_session(options, session)
    try:
        querier = s.declare_querier(keys.goal, timeout=timeout_s)
        try:
            await wait_queryable(querier, timeout_s)
            if not querier.matching_status.matching:
                raise NoListener(
                    f"no planner answers on {keys.goal} after {timeout_s:g} s "
                    "(is gcs start running for this mission? --mission or "
                    "--prefix choose the key)"
                )
            payload = encode(goal)
            replies = await asyncio.to_thread(lambda: list(querier.get(payload=payload)))
        finally:
            querier.undeclare()
    finally:
        await _close(s, own)
    answer, errors = _first_answer(replies, GoalReply, "answer")
    if answer is not None:
        return answer
    if not replies:
        raise NoListener(f"no planner answered on {keys.goal} within {timeout_s:g} s")
    raise GoalUnanswered("; ".join(errors))


async def request_land(
    options: SessionOptions,
    keys: KeySpace,
    *,
    reason: str = "operator request",
    wait_s: float = 3.0,
    source: str = "cli",
    wall: Callable[[], float] = time.time,
    session: zenoh.Session | None = None,
) -> LandRequest:
    """Ask the planner to land every vehicle (``P/land``); raises :class:`NoListener`."""
    req = LandRequest(reason=reason[:1024], sent_s=wall(), source=source[:64])
    await _publish_once(options, keys.land, req, wait_s, session)
    return req


async def query_status(
    options: SessionOptions,
    keys: KeySpace,
    *,
    timeout_s: float = 3.0,
    session: zenoh.Session | None = None,
) -> SwarmStatus:
    """The planner's current status from ``P/status/query``; raises :class:`StatusUnavailable`."""
    s, own = await _with_session(options, session)
    try:
        replies = await ask(s, keys.status_query, timeout_s)
    finally:
        await _close(s, own)
    status, errors = _first_answer(replies, SwarmStatus, "status")
    if status is not None:
        return status
    if not replies:
        raise StatusUnavailable(f"no planner answered on {keys.status_query}")
    raise StatusUnavailable("; ".join(errors))


async def query_mission_status(
    options: SessionOptions,
    keys: KeySpace,
    *,
    timeout_s: float = 3.0,
    session: zenoh.Session | None = None,
) -> MissionStatus:
    """:func:`query_status`, as a :class:`MissionStatus`; raises :class:`StatusUnavailable`
    (also for a status this reader cannot represent, such as an unknown phase)."""
    wire = await query_status(options, keys, timeout_s=timeout_s, session=session)
    try:
        return wire.to_status()
    except PayloadError as e:
        raise StatusUnavailable(f"unreadable status: {e}") from None


# Every planner serves its mission's geometry on ``P/mission/query`` from its start on.
_ANY_MISSION_QUERY = "**/mission/query"


async def discover_prefixes(
    options: SessionOptions, *, timeout_s: float = 2.0, session: zenoh.Session | None = None
) -> list[str]:
    """The key prefixes of the planners this bus reaches within ``timeout_s`` (s), sorted: what
    a tool given no ``--mission`` or ``--prefix`` talks to. Empty when none answered."""
    s, own = await _with_session(options, session)
    try:
        replies = await ask(s, _ANY_MISSION_QUERY, timeout_s)
    finally:
        await _close(s, own)
    tail = "/mission/query"
    found = {str(r.ok.key_expr)[: -len(tail)] for r in replies
             if r.ok is not None and str(r.ok.key_expr).endswith(tail)}
    return sorted(p for p in found if p)


def _first_answer(
    replies: list[zenoh.Reply], model: type[M], what: str
) -> tuple[M | None, list[str]]:
    """The first reply that decodes as ``model``, and why the others did not."""
    errors: list[str] = []
    for r in replies:
        if r.ok is not None:
            try:
                return decode(r.ok.payload.to_bytes(), model), errors
            except PayloadError as e:
                errors.append(f"unreadable {what}: {e}")
        else:
            errors.append(r.err.payload.to_string()[:200])  # type: ignore[union-attr]
    return None, errors
