"""LinkBridge: puts the vehicles of one or more links on the bus.

For each vehicle the bridge

- publishes its telemetry on ``P/vehicle/<id>/state`` as it arrives, at most ``max_rate_hz``
  (the newest snapshot wins; a snapshot held back by the rate limit is sent when the period ends);
- subscribes to ``P/vehicle/<id>/setpoint`` and calls the handle's ``set_velocity`` with the
  newest set point (latest value: set points superseded before the loop runs are skipped);
- serves ``P/vehicle/<id>/cmd``: runs the handle's command coroutine and replies with a
  :class:`~gcs.bus.schema.CommandResult` (ok, error with the vehicle's answer, timeout, rejected);
- holds the liveliness token ``P/vehicle/<id>/alive``, so that the planner sees the vehicle
  lost the moment this process dies or its session closes.

Link events go out on ``P/events`` (mapped by :meth:`~gcs.bus.schema.EventKind.of_link`); the
bridge itself holds ``P/link/<name>``.

The bridge does not own the links: start them before :meth:`LinkBridge.start`, close them after
:meth:`LinkBridge.close`. Callbacks of the links run on the loop's thread; zenoh's run on zenoh's
threads and hand over with ``call_soon_threadsafe`` (see :mod:`gcs.bus.handoff`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from gcs.bus.handoff import BusCounters, Inbox, LatestSlots, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace, validate_ident
from gcs.bus.schema import (
    BusEvent,
    Command,
    CommandName,
    CommandResult,
    CommandStatus,
    EventKind,
    PayloadError,
    Setpoint,
    VehicleState,
    decode,
    encode,
)
from gcs.bus.session import QOS_COMMAND, QOS_TELEMETRY, undeclare
from links.base import (
    CommandError,
    CommandTimeout,
    Link,
    LinkEvent,
    VehicleHandle,
    VehicleTelemetry,
)
from links.clock import Clock, LoopClock

__all__ = ["LinkBridge"]

log = logging.getLogger(__name__)

SetpointObserver = Callable[[str, Setpoint], None]


@dataclass
class _Vehicle:
    vehicle_id: str
    handle: VehicleHandle
    state_pub: zenoh.Publisher
    setpoint_sub: zenoh.Subscriber
    cmd_queryable: zenoh.Queryable
    token: zenoh.LivelinessToken
    seq: int = 0
    last_pub: float = float("-inf")  # loop time of the last state publication, s
    pending: VehicleTelemetry | None = None  # newest snapshot not published yet
    timer: asyncio.TimerHandle | None = None
    commands: set[asyncio.Task[None]] = field(default_factory=set)


class LinkBridge:
    """Bridges ``links`` to the bus reached through ``session``.

    Args:
        session: an open zenoh session (not closed by the bridge).
        links: the links whose vehicles to serve; vehicle ids must be unique across them.
        keys: the mission's key space.
        name: this bridge's name on the bus (``P/link/<name>``); default from the session id.
        max_rate_hz: highest state publication rate per vehicle, Hz.
        command_timeout_s: longest a command coroutine may run before the reply says timeout, s.
        wall: wall clock for ``sent_s`` (UNIX time, s).
        on_setpoint: called with (vehicle_id, set point) after each applied set point (tracing).
        clock: times ``command_timeout_s`` (default: the loop's clock; tests drive a
            :class:`~links.clock.ManualClock`). The rate limit runs on the loop's own timers.
    """

    def __init__(
        self,
        session: zenoh.Session,
        links: Link | Sequence[Link],
        keys: KeySpace,
        *,
        name: str | None = None,
        max_rate_hz: float = 50.0,
        command_timeout_s: float = 30.0,
        wall: Callable[[], float] = time.time,
        on_setpoint: SetpointObserver | None = None,
        clock: Clock | None = None,
    ) -> None:
        if max_rate_hz <= 0:
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        self._session = session
        self._links = [links] if isinstance(links, Link) else list(links)
        self.keys = keys
        self.name = validate_ident(name or f"bridge-{str(session.zid())[:12]}", "bridge name")
        self._period_s = 1.0 / max_rate_hz
        self._command_timeout_s = command_timeout_s
        self._wall = wall
        self._on_setpoint = on_setpoint
        self._clock: Clock = clock or LoopClock()
        self.counters = BusCounters()
        self._log = RateLimitedLog(log)
        self._inbox = Inbox(Setpoint, self.counters, self._log, f"bridge {self.name}")
        self._vehicles: dict[str, _Vehicle] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handoff: LoopHandoff | None = None
        self._setpoints: LatestSlots[str, Setpoint] | None = None
        self._events_pub: zenoh.Publisher | None = None
        self._link_token: zenoh.LivelinessToken | None = None
        self._closed = False
        self.setpoints_applied = 0
        self.commands_served = 0

    # lifecycle

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._handoff = LoopHandoff(self._loop, self.counters)
        self._setpoints = LatestSlots(self._handoff, self._apply_setpoint, self._consumer_error)
        self._events_pub = QOS_COMMAND.publisher(self._session, self.keys.events)
        for link in self._links:
            link.on_state(self._on_state)
            link.on_event(self._on_event)
            for vid, handle in link.vehicles().items():
                self._add_vehicle(vid, handle, link.uri)
        self._link_token = self._session.liveliness().declare_token(self.keys.link(self.name))
        self._publish_event(EventKind.LINK_UP, None, f"{len(self._vehicles)} vehicle(s)")

    async def close(self) -> None:
        """Withdraw every declaration; in-flight commands are cancelled and answered."""
        if self._closed:
            return
        self._closed = True
        self._publish_event(EventKind.LINK_DOWN, None, "bridge closing")
        tasks = [t for v in self._vehicles.values() for t in v.commands]
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        for v in self._vehicles.values():
            if v.timer is not None:
                v.timer.cancel()
            for entity in (v.token, v.cmd_queryable, v.setpoint_sub, v.state_pub):
                undeclare(entity)
        undeclare(self._link_token)
        undeclare(self._events_pub)

    async def __aenter__(self) -> LinkBridge:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def vehicle_ids(self) -> list[str]:
        return list(self._vehicles)

    @property
    def pending_states(self) -> int:
        """Snapshots held back by the rate limit, waiting for their publication slot."""
        return sum(1 for v in self._vehicles.values() if v.pending is not None)

    # declarations

    def _add_vehicle(self, vid: str, handle: VehicleHandle, uri: str) -> _Vehicle | None:
        if vid in self._vehicles:
            if self._vehicles[vid].handle is not handle:
                self.counters.count_drop("duplicate_id")
                self._publish_event(EventKind.DUPLICATE_ID, vid, f"also claimed by {uri}")
            return self._vehicles.get(vid)
        try:
            validate_ident(vid, "vehicle id")
        except ValueError as e:
            self._log.warning(f"badid:{vid}", "bridge %s: not serving %s", self.name, e)
            self.counters.count_drop("invalid_vehicle_id")
            return None
        s = self._session
        v = _Vehicle(
            vehicle_id=vid,
            handle=handle,
            state_pub=QOS_TELEMETRY.publisher(s, self.keys.state(vid)),
            setpoint_sub=s.declare_subscriber(
                self.keys.setpoint(vid),
                lambda sample, vid=vid: self._on_setpoint_sample(vid, sample),
            ),
            cmd_queryable=s.declare_queryable(
                self.keys.cmd(vid), lambda query, vid=vid: self._on_query(vid, query)
            ),
            token=s.liveliness().declare_token(self.keys.alive(vid)),
        )
        self._vehicles[vid] = v
        return v

    # telemetry (loop thread)

    def _on_state(self, snapshot: VehicleTelemetry) -> None:
        if self._closed or self._loop is None:
            return
        vid = snapshot.vehicle_id
        v = self._vehicles.get(vid)
        if v is None:
            handle = self._find_handle(vid)
            if handle is None:
                self.counters.count_drop("unknown_vehicle")
                return
            v = self._add_vehicle(vid, handle, "late")
            if v is None:
                return
        v.pending = snapshot
        now = self._loop.time()
        due = v.last_pub + self._period_s
        if now >= due:
            self._publish_state(v, now)
        elif v.timer is None:
            v.timer = self._loop.call_at(due, self._flush_state, v)

    def _find_handle(self, vid: str) -> VehicleHandle | None:
        for link in self._links:
            h = link.vehicles().get(vid)
            if h is not None:
                return h
        return None

    def _flush_state(self, v: _Vehicle) -> None:
        v.timer = None
        if not self._closed and v.pending is not None and self._loop is not None:
            self._publish_state(v, self._loop.time())

    def _publish_state(self, v: _Vehicle, now: float) -> None:
        snapshot, v.pending = v.pending, None
        if snapshot is None:
            return
        v.last_pub = now
        try:
            msg = VehicleState.from_telemetry(
                snapshot, seq=v.seq, sent_s=self._wall(), connected=bool(v.handle.connected())
            )
        except Exception as e:  # non-finite or absurd values from the link
            self.counters.count_drop("invalid_telemetry", self.keys.state(v.vehicle_id))
            self._log.warning(
                f"telemetry:{v.vehicle_id}",
                "bridge %s: not publishing %s: %s",
                self.name,
                v.vehicle_id,
                str(e)[:200],
            )
            return
        v.seq += 1
        self._put(v.state_pub, encode(msg))

    def _put(self, pub: zenoh.Publisher, payload: bytes) -> None:
        try:
            pub.put(payload)
            self.counters.count_published()
        except Exception as e:
            self.counters.count_publish_error()
            self._log.warning("put", "bridge %s: publish failed: %s", self.name, e)

    # set points (zenoh thread -> loop)

    def _on_setpoint_sample(self, vid: str, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            sp = self._inbox.decode(key, sample.payload.to_bytes())
            if sp is None or self._setpoints is None:
                return
            if sp.vehicle_id != vid:
                self._inbox.reject(key, "vehicle_mismatch", f"payload names {sp.vehicle_id!r}")
                return
            self._setpoints.put(vid, sp)
        except Exception as e:  # never let anything escape into zenoh's thread
            self.counters.count_drop("internal")
            self._log.warning("setpoint-cb", "bridge %s: set point callback: %r", self.name, e)

    def _apply_setpoint(self, vid: str, sp: Setpoint) -> None:
        v = self._vehicles.get(vid)
        if v is None or self._closed:
            return
        v.handle.set_velocity(np.array(sp.velocity, dtype=float))
        self.setpoints_applied += 1
        if self._on_setpoint is not None:
            self._on_setpoint(vid, sp)

    def _consumer_error(self, e: BaseException) -> None:
        self.counters.count_drop("handler_error")
        self._log.warning("consumer", "bridge %s: handler raised %r", self.name, e)

    # commands (zenoh thread -> loop -> reply)

    def _on_query(self, vid: str, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            raw = payload.to_bytes() if payload is not None else b""
        except Exception:
            raw = b""
        if self._handoff is None or not self._handoff.call(self._start_command, vid, query, raw):
            _reply(
                query,
                self.keys.cmd(vid),
                _result(vid, CommandStatus.ERROR, detail="link bridge is shutting down"),
            )

    def _start_command(self, vid: str, query: zenoh.Query, raw: bytes) -> None:
        key = self.keys.cmd(vid)
        self.counters.count_received()
        try:
            cmd = decode(raw, Command)
        except PayloadError as e:
            self._inbox.reject(key, e.kind.value, str(e))
            _reply(query, key, _result(vid, CommandStatus.REJECTED, detail=str(e)))
            return
        v = self._vehicles.get(vid)
        if v is None or self._closed:
            _reply(
                query,
                key,
                _result(
                    vid,
                    CommandStatus.ERROR,
                    command=cmd.command.value,
                    request_id=cmd.request_id,
                    detail="link bridge is shutting down",
                ),
            )
            return
        task = asyncio.get_running_loop().create_task(self._run_command(v, cmd, query))
        v.commands.add(task)
        task.add_done_callback(v.commands.discard)

    async def _run_command(self, v: _Vehicle, cmd: Command, query: zenoh.Query) -> None:
        status, detail = CommandStatus.OK, ""
        try:
            await _within(self._clock, self._command_timeout_s, _invoke(v.handle, cmd))
        except CommandTimeout as e:
            status, detail = CommandStatus.TIMEOUT, e.result
        except CommandError as e:
            status, detail = CommandStatus.ERROR, e.result
        except TimeoutError:
            status = CommandStatus.TIMEOUT
            detail = f"no answer from the vehicle within {self._command_timeout_s:g} s"
        except asyncio.CancelledError:
            status, detail = CommandStatus.ERROR, "link bridge closed before the vehicle answered"
            raise
        except Exception as e:  # a link bug becomes an error reply, not a dead bridge
            status, detail = CommandStatus.ERROR, f"link failure: {type(e).__name__}: {e}"
        finally:
            self.commands_served += 1
            _reply(
                query,
                self.keys.cmd(v.vehicle_id),
                _result(
                    v.vehicle_id,
                    status,
                    command=cmd.command.value,
                    request_id=cmd.request_id,
                    detail=detail,
                ),
            )

    # events (loop thread)

    def _on_event(self, vid: str, event: LinkEvent, detail: str) -> None:
        if self._closed:
            return
        self._publish_event(EventKind.of_link(event), vid, detail)
        v = self._vehicles.get(vid)
        if v is not None and self._loop is not None and v.handle.telemetry() is not None:
            # Re-publish the last snapshot so subscribers see the link's new `connected` view.
            v.pending = v.handle.telemetry()
            self._publish_state(v, self._loop.time())

    def _publish_event(self, kind: EventKind, vid: str | None, detail: str) -> None:
        if self._events_pub is None:
            return
        try:
            ev = BusEvent(
                event=kind,
                vehicle_id=vid,
                detail=detail[:1024],
                source=self.name,
                sent_s=self._wall(),
            )
        except Exception:
            self.counters.count_drop("invalid_event")
            return
        self._put(self._events_pub, encode(ev))


async def _invoke(handle: VehicleHandle, cmd: Command) -> None:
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


async def _within(clock: Clock, timeout_s: float, coro: Coroutine[Any, Any, None]) -> None:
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


def _result(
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


def _reply(query: zenoh.Query, key: str, result: CommandResult) -> None:
    try:
        query.reply(key, encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)
    except Exception as e:  # the querier gave up (timeout) or the session closed
        log.debug("command reply on %s not sent: %s", key, e)
    finally:
        with contextlib.suppress(Exception):
            query.drop()
