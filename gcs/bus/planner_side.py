"""The planner's own bus endpoints: status out, goals and land requests in, events out.

- :class:`StatusService` publishes :class:`~gcs.bus.schema.SwarmStatus` on ``P/status`` and
  answers ``P/status/query`` with the current status (from a provider called on the loop).
- :class:`MessageSubscriber` delivers each valid message of one type, in order, to a callback on
  the loop; the callback may be a coroutine function. :func:`goal_subscriber` and
  :func:`land_subscriber` build the two the planner needs.
- :class:`EventPublisher` publishes :class:`~gcs.bus.schema.BusEvent` (failsafes, vehicle lost).
- :class:`PlannerBus` bundles these with a :class:`~gcs.bus.remote.BusFleet` for the service.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Generic, TypeVar

import zenoh

from gcs.bus.handoff import BusCounters, Inbox, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace
from gcs.bus.remote import BusFleet
from gcs.bus.schema import (
    BusEvent,
    BusMessage,
    EventKind,
    Goal,
    LandRequest,
    SwarmStatus,
    encode,
)
from gcs.bus.session import QOS_COMMAND

__all__ = [
    "EventPublisher",
    "MessageSubscriber",
    "PlannerBus",
    "StatusService",
    "goal_subscriber",
    "land_subscriber",
]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BusMessage)
StatusProvider = Callable[[], SwarmStatus | None]


class StatusService:
    """Publishes the swarm status and serves it on request.

    ``provider`` is called on the loop for each query; by default the service answers with the
    status it last published. With no status yet, the query gets an error reply.
    """

    def __init__(
        self, session: zenoh.Session, keys: KeySpace, provider: StatusProvider | None = None
    ) -> None:
        self._session = session
        self.keys = keys
        self._provider = provider
        self.latest: SwarmStatus | None = None
        self.counters = BusCounters()
        self._log = RateLimitedLog(log)
        self._pub: zenoh.Publisher | None = None
        self._queryable: zenoh.Queryable | None = None
        self._handoff: LoopHandoff | None = None

    async def start(self) -> None:
        self._handoff = LoopHandoff(asyncio.get_running_loop(), self.counters)
        self._pub = QOS_COMMAND.publisher(self._session, self.keys.status)
        self._queryable = self._session.declare_queryable(self.keys.status_query, self._on_query)

    async def close(self) -> None:
        for e in (self._queryable, self._pub):
            if e is not None:
                try:
                    e.undeclare()
                except Exception as err:
                    log.debug("undeclare: %s", err)
        self._queryable = self._pub = None

    def publish(self, status: SwarmStatus) -> None:
        self.latest = status
        if self._pub is None:
            return
        try:
            self._pub.put(encode(status))
            self.counters.count_published()
        except Exception as e:
            self.counters.count_publish_error()
            self._log.warning("status-put", "status publish failed: %s", e)

    def _on_query(self, query: zenoh.Query) -> None:
        # Any payload or parameters are ignored: the answer is always the current status.
        self.counters.count_received()
        if self._handoff is None or not self._handoff.call(self._answer, query):
            _reply_err(query, "planner is shutting down")

    def _answer(self, query: zenoh.Query) -> None:
        try:
            status = self._provider() if self._provider is not None else self.latest
        except Exception as e:
            self.counters.count_drop("handler_error")
            _reply_err(query, f"status provider failed: {type(e).__name__}: {e}")
            return
        if status is None:
            _reply_err(query, "no status yet")
            return
        try:
            query.reply(
                self.keys.status_query, encode(status), encoding=zenoh.Encoding.APPLICATION_JSON
            )
        except Exception as e:
            log.debug("status reply not sent: %s", e)
        finally:
            _drop(query)


class MessageSubscriber(Generic[M]):
    """Each valid ``model`` message on ``key``, in arrival order, to ``callback`` on the loop.

    Invalid payloads are counted in :attr:`counters` and dropped. A callback that raises (or a
    coroutine that fails) is logged and counted; the subscriber carries on.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[M],
        callback: Callable[[M], Awaitable[None] | None],
    ) -> None:
        self._session = session
        self.key = key
        self.model = model
        self._callback = callback
        self.counters = BusCounters()
        self._log = RateLimitedLog(log)
        self._inbox = Inbox(model, self.counters, self._log, f"subscriber {model.TYPE}")
        self._handoff: LoopHandoff | None = None
        self._sub: zenoh.Subscriber | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self.delivered = 0

    async def start(self) -> None:
        self._handoff = LoopHandoff(asyncio.get_running_loop(), self.counters)
        self._sub = self._session.declare_subscriber(self.key, self._on_sample)

    async def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception as e:
                log.debug("undeclare: %s", e)
            self._sub = None
        for t in list(self._tasks):
            t.cancel()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = self._inbox.decode(str(sample.key_expr), sample.payload.to_bytes())
            if msg is not None and self._handoff is not None:
                self._handoff.call(self._deliver, msg)
        except Exception as e:
            self.counters.count_drop("internal")
            self._log.warning("cb", "subscriber %s: callback: %r", self.key, e)

    def _deliver(self, msg: M) -> None:
        self.delivered += 1
        try:
            result = self._callback(msg)
        except Exception as e:
            self._failed(e)
            return
        if inspect.isawaitable(result):
            task = asyncio.ensure_future(result)
            self._tasks.add(task)
            task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            self._failed(task.exception())  # type: ignore[arg-type]

    def _failed(self, e: BaseException) -> None:
        self.counters.count_drop("handler_error")
        self._log.warning("handler", "subscriber %s: handler raised %r", self.key, e)


def goal_subscriber(
    session: zenoh.Session, keys: KeySpace, callback: Callable[[Goal], Awaitable[None] | None]
) -> MessageSubscriber[Goal]:
    return MessageSubscriber(session, keys.goal, Goal, callback)


def land_subscriber(
    session: zenoh.Session,
    keys: KeySpace,
    callback: Callable[[LandRequest], Awaitable[None] | None],
) -> MessageSubscriber[LandRequest]:
    return MessageSubscriber(session, keys.land, LandRequest, callback)


class EventPublisher:
    """Publishes events on ``P/events`` as ``source`` (reliable)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        source: str = "planner",
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._session = session
        self.keys = keys
        self.source = source[:64]
        self._wall = wall
        self.counters = BusCounters()
        self._pub: zenoh.Publisher | None = None

    async def start(self) -> None:
        self._pub = QOS_COMMAND.publisher(self._session, self.keys.events)

    async def close(self) -> None:
        if self._pub is not None:
            try:
                self._pub.undeclare()
            except Exception as e:
                log.debug("undeclare: %s", e)
            self._pub = None

    def publish(self, event: EventKind, vehicle_id: str | None = None, detail: str = "") -> None:
        if self._pub is None:
            return
        try:
            ev = BusEvent(
                event=event,
                vehicle_id=vehicle_id,
                detail=detail[:1024],
                source=self.source,
                sent_s=self._wall(),
            )
            self._pub.put(encode(ev))
            self.counters.count_published()
        except Exception as e:
            self.counters.count_publish_error()
            log.warning("event publish failed: %s", e)


class PlannerBus:
    """Everything the planner holds on the bus, started and closed together.

    Args:
        vehicle_ids: the mission's vehicles (one :class:`BusVehicleHandle` each in ``fleet``).
        on_goal / on_land: called on the loop for each goal / land request (may be async).
        status_provider: answers status queries; default: the last published status.
        fleet_options: passed to :class:`BusFleet` (loss_timeout_s, command_timeout_s, clocks).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        vehicle_ids: Iterable[str],
        *,
        on_goal: Callable[[Goal], Awaitable[None] | None],
        on_land: Callable[[LandRequest], Awaitable[None] | None],
        status_provider: StatusProvider | None = None,
        **fleet_options: object,
    ) -> None:
        self.fleet = BusFleet(session, keys, vehicle_ids, **fleet_options)  # type: ignore[arg-type]
        self.status = StatusService(session, keys, status_provider)
        self.goals = goal_subscriber(session, keys, on_goal)
        self.land = land_subscriber(session, keys, on_land)
        self.events = EventPublisher(session, keys)
        self._parts = (self.fleet, self.status, self.goals, self.land, self.events)

    async def start(self) -> None:
        for p in self._parts:
            await p.start()

    async def close(self) -> None:
        for p in reversed(self._parts):
            await p.close()

    async def __aenter__(self) -> PlannerBus:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


def _reply_err(query: zenoh.Query, message: str) -> None:
    try:
        query.reply_err(message.encode())
    except Exception as e:
        log.debug("error reply not sent: %s", e)
    finally:
        _drop(query)


def _drop(query: zenoh.Query) -> None:
    with contextlib.suppress(Exception):
        query.drop()
