"""Live goals on the bus, planner side: ``P/goal`` answered (a query) or taken (a put).

An operator's goal (:class:`~gcs.bus.schema.Goal`) reaches the planner two ways on the same key:

- a **query** on ``P/goal`` with the goal as payload (``gcs goal``,
  :func:`gcs.bus.clients.submit_goal`): the planner decides and replies one
  :class:`~gcs.bus.schema.GoalReply`, accepted or refused with the reason. A payload that is not a
  goal gets an error reply saying why.
- a **put** on ``P/goal`` (the first version of the bus, kept for clients that only publish):
  decided the same way, but nobody hears the answer; a refusal is logged (rate-limited).

The decision is the callback's: it returns for a goal accepted, raises ValueError (the message is
the reason, one line) for one refused; it may be a coroutine function. Either way the callback
runs on the loop, one goal at a time in arrival order per path.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import time
from collections.abc import Awaitable, Callable

import zenoh

from gcs.bus.handoff import BusCounters, Inbox, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace
from gcs.bus.queries import drop_query, reply_err
from gcs.bus.schema import Goal, GoalReply, encode
from gcs.bus.session import undeclare

__all__ = ["GoalCallback", "GoalService"]

log = logging.getLogger(__name__)

# Accepts the goal by returning, refuses it by raising ValueError(reason).
GoalCallback = Callable[[Goal], Awaitable[None] | None]


class GoalService:
    """The planner's ``P/goal``: a queryable that answers each goal, and a subscriber for puts.

    ``counters`` counts both paths (malformed payloads by reason and key); ``answered`` the
    goals decided, ``refused`` those refused. ``wall`` is the UNIX clock, s (``received_s``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        callback: GoalCallback,
        *,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._session = session
        self.keys = keys
        self.key = keys.goal
        self._callback = callback
        self._wall = wall
        self.counters = BusCounters()
        self._log = RateLimitedLog(log)
        self._inbox = Inbox(Goal, self.counters, self._log, "goal service")
        self._handoff: LoopHandoff | None = None
        self._queryable: zenoh.Queryable | None = None
        self._sub: zenoh.Subscriber | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        # One decision at a time, in arrival order: a goal accepted replaces the one before.
        self._lock = asyncio.Lock()
        self.answered = 0
        self.refused = 0

    async def start(self) -> None:
        self._handoff = LoopHandoff(asyncio.get_running_loop(), self.counters)
        self._queryable = self._session.declare_queryable(self.key, self._on_query)
        self._sub = self._session.declare_subscriber(self.key, self._on_sample)

    async def close(self) -> None:
        undeclare(self._sub)
        undeclare(self._queryable)
        self._sub = self._queryable = None
        for t in list(self._tasks):
            t.cancel()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)

    # ----- zenoh threads: copy the bytes, hand over to the loop ---------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            raw = payload.to_bytes() if payload is not None else b""
        except Exception:
            raw = b""
        if self._handoff is None or not self._handoff.call(self._spawn, query, raw):
            reply_err(query, "the planner is shutting down")

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            raw = sample.payload.to_bytes()
        except Exception:
            raw = b""
        if self._handoff is not None:
            self._handoff.call(self._spawn, None, raw)

    # ----- the loop ------------------------------------------------------------------------------
    def _spawn(self, query: zenoh.Query | None, raw: bytes) -> None:
        task = asyncio.ensure_future(self._answer(query, raw))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _answer(self, query: zenoh.Query | None, raw: bytes) -> None:
        try:
            goal = self._inbox.decode(self.key, raw)
            if goal is None:  # counted and logged by the inbox
                if query is not None:
                    reply_err(query, "not a goal: expected a JSON goal message (docs/bus.md)")
                return
            async with self._lock:
                reason = await self._decide(goal)
            reply = GoalReply(
                accepted=reason is None,
                reason=(reason or "")[:1024],
                position=goal.position,
                source=goal.source,
                received_s=self._wall(),
            )
            if query is not None:
                _reply(query, self.key, reply)
            if reason is not None:  # the planner's operator hears of it too (rate-limited)
                self._log.warning(
                    "refused",
                    "goal %s from %s refused%s: %s",
                    list(goal.position),
                    goal.source or "an unnamed sender",
                    "" if query is not None else " (a put: nobody was told)",
                    reason,
                )
        except asyncio.CancelledError:
            if query is not None:
                reply_err(query, "the planner is shutting down")
            raise
        except Exception as e:  # never let one goal take the service down
            self.counters.count_drop("handler_error")
            self._log.warning("handler", "goal service: %r", e)
            if query is not None:
                reply_err(query, f"the planner failed to decide: {type(e).__name__}")

    async def _decide(self, goal: Goal) -> str | None:
        """None if the callback accepted ``goal``, else its reason."""
        self.answered += 1
        try:
            result = self._callback(goal)
            if inspect.isawaitable(result):
                await result
        except ValueError as e:
            self.refused += 1
            return str(e) or "refused"
        return None


def _reply(query: zenoh.Query, key: str, reply: GoalReply) -> None:
    try:
        query.reply(key, encode(reply), encoding=zenoh.Encoding.APPLICATION_JSON)
    except Exception as e:
        log.debug("goal reply not sent: %s", e)
    finally:
        drop_query(query)
