"""The planner's own bus endpoints: status out, goals and land requests in, events out.

- :class:`StatusService` publishes the mission's status on ``P/status`` and answers
  ``P/status/query`` with the current one (from a provider called on the loop). It takes a
  :class:`~gcs.mission.status.MissionStatus` and sends its wire form,
  :class:`~gcs.bus.schema.SwarmStatus`.
- :class:`MessageSubscriber` delivers each valid message of one type, in order, to a callback on
  the loop; the callback may be a coroutine function. :func:`land_subscriber` builds the one for
  land requests; live goals have their own acknowledged service
  (:class:`gcs.bus.goals.GoalService`).
- :class:`EventPublisher` publishes :class:`~gcs.bus.schema.BusEvent` (failsafes, vehicle lost).
- :class:`PlannerBus` bundles these with a :class:`~gcs.bus.remote.BusFleet` for the service;
  it is where the supervisor's :class:`~gcs.mission.status.MissionEvent` becomes a wire event.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Any, Generic, TypeVar

import zenoh

from gcs.bus.goals import GoalCallback, GoalService
from gcs.bus.handoff import BusCounters, Inbox, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace
from gcs.bus.mission_info import MissionInfo, MissionInfoService
from gcs.bus.queries import drop_query, reply_err
from gcs.bus.remote import BusFleet
from gcs.bus.schema import (
    BusEvent,
    BusMessage,
    EventKind,
    LandRequest,
    SwarmStatus,
    encode,
)
from gcs.bus.session import QOS_COMMAND, undeclare
from gcs.mission.status import MissionEvent, MissionStatus

__all__ = [
    "EventPublisher",
    "MessageSubscriber",
    "PlannerBus",
    "StatusService",
    "land_subscriber",
]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BusMessage)
# A wire-form status is sent as it is (a relay, a test); a MissionStatus is converted.
AnyStatus = MissionStatus | SwarmStatus
StatusProvider = Callable[[], AnyStatus | None]


class StatusService:
    """Publishes the mission's status and serves it on request.

    ``provider`` is called on the loop for each query; by default the service answers with the
    status it last published. With no status yet, the query gets an error reply. ``wall`` (UNIX
    time, s) stamps ``sent_s`` when a :class:`MissionStatus` is converted for the wire.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        provider: StatusProvider | None = None,
        *,
        wall: Callable[[], float] = time.time,
        shards: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self._session = session
        self.keys = keys
        self._provider = provider
        self._shards = shards
        self._wall = wall
        self.latest: SwarmStatus | None = None  # the last one published, wire form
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
        undeclare(self._queryable)
        undeclare(self._pub)
        self._queryable = self._pub = None

    def wire(self, status: AnyStatus) -> SwarmStatus:
        """``status`` as sent: stamped now if it is a :class:`MissionStatus`.

        Raises pydantic's ValidationError for values the wire cannot carry.
        """
        if isinstance(status, SwarmStatus):
            return status
        return SwarmStatus.from_status(
            status, self._wall(), None if self._shards is None else self._shards())

    def publish(self, status: AnyStatus) -> None:
        """Publish ``status`` on ``P/status``; one the wire cannot carry is counted and logged."""
        try:
            wire = self.wire(status)
        except Exception as e:
            self.counters.count_drop("invalid_status")
            self._log.warning("status-invalid", "status not published: %s", str(e)[:200])
            return
        self.latest = wire
        if self._pub is None:
            return
        try:
            self._pub.put(encode(wire))
            self.counters.count_published()
        except Exception as e:
            self.counters.count_publish_error()
            self._log.warning("status-put", "status publish failed: %s", e)

    def _on_query(self, query: zenoh.Query) -> None:
        # Any payload or parameters are ignored: the answer is always the current status.
        self.counters.count_received()
        if self._handoff is None or not self._handoff.call(self._answer, query):
            reply_err(query, "planner is shutting down")

    def _answer(self, query: zenoh.Query) -> None:
        try:
            status = self._provider() if self._provider is not None else self.latest
        except Exception as e:
            self.counters.count_drop("handler_error")
            reply_err(query, f"status provider failed: {type(e).__name__}: {e}")
            return
        if status is None:
            reply_err(query, "no status yet")
            return
        try:
            payload = encode(self.wire(status))
        except Exception as e:
            self.counters.count_drop("invalid_status")
            reply_err(query, f"status cannot be sent: {str(e)[:200]}")
            return
        try:
            query.reply(self.keys.status_query, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as e:
            log.debug("status reply not sent: %s", e)
        finally:
            drop_query(query)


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
        undeclare(self._sub)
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
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            self._failed(exc)

    def _failed(self, e: BaseException) -> None:
        self.counters.count_drop("handler_error")
        self._log.warning("handler", "subscriber %s: handler raised %r", self.key, e)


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
        undeclare(self._pub)
        self._pub = None

    def publish(self, event: EventKind, vehicle_id: str | None = None, detail: str = "") -> None:
        """Publish one event (never raises: a failure is counted and logged)."""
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
        on_goal: called on the loop for each live goal (may be async): it returns to accept
            the goal and raises ValueError(reason) to refuse it; a query on ``P/goal`` gets the
            answer (:class:`~gcs.bus.goals.GoalService`).
        on_land: called on the loop for each land request (may be async).
        status_provider: answers status queries with the current :class:`MissionStatus`;
            default: the last published status.
        loss_timeout_s, command_timeout_s, monotonic, shard_behind_s: passed to
            :class:`BusFleet` (``shard_behind_s``: about three control periods).
        mission_info: the mission's geometry, served on ``P/mission/query``
            (:class:`~gcs.bus.mission_info.MissionInfoService`); None: not served.
        wall: wall clock, UNIX s (``sent_s`` of everything the planner sends).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        vehicle_ids: Iterable[str],
        *,
        on_goal: GoalCallback,
        on_land: Callable[[LandRequest], Awaitable[None] | None],
        status_provider: StatusProvider | None = None,
        loss_timeout_s: float = 1.0,
        command_timeout_s: float = 35.0,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        mission_info: MissionInfo | None = None,
        shard_behind_s: float = 0.3,
    ) -> None:
        self.fleet = BusFleet(
            session,
            keys,
            vehicle_ids,
            loss_timeout_s=loss_timeout_s,
            command_timeout_s=command_timeout_s,
            monotonic=monotonic,
            wall=wall,
            shard_behind_s=shard_behind_s,
        )
        self.status = StatusService(session, keys, status_provider, wall=wall,
                                    shards=self.fleet.shard_status)
        self.goals = GoalService(session, keys, on_goal, wall=wall)
        self.land = land_subscriber(session, keys, on_land)
        self.events = EventPublisher(session, keys, wall=wall)
        self.mission_info = (MissionInfoService(session, keys, mission_info)
                             if mission_info is not None else None)
        self._parts = (self.fleet, self.status, self.goals, self.land, self.events,
                       *((self.mission_info,) if self.mission_info is not None else ()))

    def publish_status(self, status: MissionStatus) -> None:
        """Publish the mission's status on ``P/status`` (never raises)."""
        self.status.publish(status)

    def publish_event(
        self, event: MissionEvent, vehicle_id: str | None = None, detail: str = ""
    ) -> None:
        """Publish a mission event on ``P/events`` if the operator sees it there.

        Failsafes go out as ``failsafe``, a vehicle leaving or rejoining the formation as
        ``vehicle_lost`` / ``vehicle_back`` (:meth:`EventKind.of_mission`), with the detail
        ``"<event>: <detail>"``; the others are not published. Never raises.
        """
        try:
            event = MissionEvent(event)  # also accepts the event's string value
        except ValueError:
            self.events.counters.count_drop("unknown_event")
            log.warning("not a mission event: %r", event)
            return
        kind = EventKind.of_mission(event)
        if kind is not None:
            self.events.publish(kind, vehicle_id, f"{event.value}: {detail}")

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
