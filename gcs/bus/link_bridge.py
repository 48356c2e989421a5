"""LinkBridge: puts the vehicles of one or more links on the bus.

For each vehicle the bridge

- publishes its telemetry in the bridge's state batch ``P/batch/<name>/state``
  (:mod:`gcs.bus.batch`: every vehicle with a new snapshot, one message at most every
  1/``max_rate_hz``; the newest snapshot wins), and the same states as JSON on
  ``P/vehicle/<id>/state`` at most ``vehicle_state_rate_hz`` per vehicle (by default 1 Hz, and
  lower for more than :data:`JSON_STATES_PER_S` vehicles, so that the bridge sends at most
  that many JSON states per second; with ``batch=False``: only the JSON, at ``max_rate_hz``,
  as bridges did before batches). Whatever the rate, a vehicle's first JSON state goes out
  within about a second (in one of 16 phases: one burst of hundreds loses many) and its next
  two at most a second apart; one whose tools' view changed (connected, armed, mode, landed)
  at once; and when a planner appears, every vehicle's next two again within about a second
  and a second apart (the planner believes a vehicle's batch entries only once a state on the
  vehicle's own key named this bridge, :mod:`gcs.bus.remote`);
- subscribes to ``P/vehicle/<id>/setpoint`` and to its set-point batch
  ``P/batch/<name>/setpoint`` and calls the handle's ``set_velocity`` with the newest set point
  (latest value: set points superseded before the loop runs are skipped); an entry of a batch
  passes the same checks as a set point of its own;
- serves ``P/vehicle/<id>/cmd``: runs the handle's command coroutine and replies with a
  :class:`~gcs.bus.schema.CommandResult` (ok, error with the vehicle's answer, timeout, rejected);
- holds the liveliness token ``P/vehicle/<id>/alive``, so that the planner sees the vehicle
  lost the moment this process dies or its session closes;
- guards the vehicle (:mod:`gcs.bus.guard`): a stale set point is dropped, a planner that falls
  silent gets its vehicles held then landed by the bridge itself, set points are cut to the
  flight envelope, implausible positions are not published, and a vehicle beyond the geofence
  is held and landed.

Link events go out on ``P/events`` (mapped by :meth:`~gcs.bus.schema.EventKind.of_link`); the
bridge itself holds ``P/link/<name>``.

The bridge does not own the links: start them before :meth:`LinkBridge.start`, close them after
:meth:`LinkBridge.close`. Callbacks of the links run on the loop's thread; zenoh's run on zenoh's
threads and hand over with ``call_soon_threadsafe`` (see :mod:`gcs.bus.handoff`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from gcs.bus.batch import state_of
from gcs.bus.batch_columns import TableCache
from gcs.bus.fleet_batch import BatchQueue
from gcs.bus.guard import GuardSettings, SetpointVerdict, VehicleGuard, WatchdogAction
from gcs.bus.handoff import BusCounters, Inbox, LatestSlots, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace, validate_ident
from gcs.bus.link_batch import FAST_JSON_SENDS, BatchServer, StateBatcher
from gcs.bus.link_commands import CommandServer
from gcs.bus.queries import within
from gcs.bus.schema import (
    BusEvent,
    EventKind,
    Setpoint,
    VehicleState,
    encode,
)
from gcs.bus.session import QOS_COMMAND, QOS_TELEMETRY, on_zenoh_thread, undeclare
from links.base import (
    LandedState,
    Link,
    LinkEvent,
    VehicleHandle,
    VehicleTelemetry,
)
from links.clock import Clock, LoopClock

__all__ = ["JSON_STATES_PER_S", "LinkBridge"]

log = logging.getLogger(__name__)

# Highest number of per-vehicle JSON states per second a batching bridge sends by default (all
# its vehicles together): the batches carry every state, the JSON copies are for tools and for
# the planner's confirmation of the bridge (1 Hz per vehicle up to 50 vehicles, 0.2 Hz at 250).
JSON_STATES_PER_S = 50.0

SetpointObserver = Callable[[str, Setpoint], None]


@dataclass
class _Vehicle:
    vehicle_id: str
    handle: VehicleHandle
    state_pub: zenoh.Publisher
    setpoint_sub: zenoh.Subscriber
    cmd_queryable: zenoh.Queryable
    token: zenoh.LivelinessToken
    guard: VehicleGuard
    seq: int = 0
    last_pub: float = float("-inf")  # loop time of the last state publication, s
    json_last: float = float("-inf")  # loop time of the last JSON state (batch mode), s
    index: int = 0  # order in which the bridge added it
    json_held: object = None  # newest state held back by the JSON rate limit (see _json_state)
    json_timer: asyncio.TimerHandle | None = None
    json_view: object = None  # what tools show of the last JSON state (see _json_state)
    json_fast: int = FAST_JSON_SENDS  # JSON states left at the fast period (link_batch)
    pending: VehicleTelemetry | None = None  # newest snapshot not published yet
    timer: asyncio.TimerHandle | None = None
    commands: set[asyncio.Task[None]] = field(default_factory=set)
    # The watchdog's own hold / land in flight: a planner command cancels them (see
    # CommandServer._start_command), so a late hold cannot undo the planner's land.
    watchdog_commands: set[asyncio.Task[None]] = field(default_factory=set)
    reported: set[str] = field(default_factory=set)  # guard events already published


class LinkBridge(CommandServer, BatchServer):
    """Bridges ``links`` to the bus reached through ``session``.

    Args:
        session: an open zenoh session (not closed by the bridge).
        links: the links whose vehicles to serve; vehicle ids must be unique across them.
        keys: the mission's key space.
        name: this bridge's name on the bus (``P/link/<name>``); default from the session id.
        max_rate_hz: highest state publication rate per vehicle (batches per second), Hz.
        batch: publish state batches and serve set-point batches (:mod:`gcs.bus.batch`);
            False: per-vehicle JSON only, at ``max_rate_hz``.
        vehicle_state_rate_hz: with ``batch``, highest rate of the per-vehicle JSON states
            beside the batch, Hz; None (default): 1 Hz, or ``JSON_STATES_PER_S`` / vehicles
            served when that is lower. A vehicle's first three, those after a planner
            appeared (within about a second, then a second apart) and one whose tools' view
            changed (connected, armed, mode, landed: at once) do not wait for it.
        command_timeout_s: longest a command coroutine may run before the reply says timeout, s.
        wall: wall clock for ``sent_s`` (UNIX time, s).
        on_setpoint: called with (vehicle_id, set point) after each applied set point (tracing).
        clock: times ``command_timeout_s`` (default: the loop's clock; tests drive a
            :class:`~links.clock.ManualClock`). The rate limit runs on the loop's own timers.
        guard: set-point freshness, the planner watchdog and the flight envelope
            (:mod:`gcs.bus.guard`); default: freshness and watchdog at 20 Hz bounds, no
            envelope. They run on the loop's clock.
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
        guard: GuardSettings | None = None,
        batch: bool = True,
        vehicle_state_rate_hz: float | None = None,
    ) -> None:
        if max_rate_hz <= 0:
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        if vehicle_state_rate_hz is not None and not vehicle_state_rate_hz > 0:
            raise ValueError(f"vehicle_state_rate_hz must be > 0, got {vehicle_state_rate_hz}")
        self.batch = batch
        self._json_rate_hz = vehicle_state_rate_hz  # None: from the number of vehicles
        self._json_period_s = 1.0 if vehicle_state_rate_hz is None else 1.0 / vehicle_state_rate_hz
        self._planner_querier: zenoh.Querier | None = None
        self._planner_listener: zenoh.MatchingListener | None = None
        self._batcher: StateBatcher | None = None
        self._batch_pub: zenoh.Publisher | None = None
        self._batch_sub: zenoh.Subscriber | None = None
        self._batch_queue: BatchQueue | None = None
        self._tables = TableCache()
        self._session = session
        self._links = [links] if isinstance(links, Link) else list(links)
        self.keys = keys
        self.name = validate_ident(name or f"bridge-{str(session.zid())[:12]}", "bridge name")
        self._period_s = 1.0 / max_rate_hz
        self._command_timeout_s = command_timeout_s
        self._wall = wall
        self._on_setpoint = on_setpoint
        self._clock: Clock = clock or LoopClock()
        self.guard_settings = guard or GuardSettings.for_rate(20.0)
        self._watchdog: asyncio.Task[None] | None = None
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
        self._batch_queue = BatchQueue(self._handoff, self._handle_setpoint_batch, self.counters,
                                       self._consumer_error)
        self._events_pub = QOS_COMMAND.publisher(self._session, self.keys.events)
        if self.batch:
            self._batcher = StateBatcher(self._loop, self._period_s, self._flush_batch)
            self._batch_pub = QOS_TELEMETRY.publisher(self._session,
                                                      self.keys.state_batch(self.name))
            self._batch_sub = self._session.declare_subscriber(
                self.keys.setpoint_batch(self.name), on_zenoh_thread(self._on_setpoint_batch))
            self._watch_for_planner()
        for link in self._links:
            link.on_state(self._on_state)
            link.on_event(self._on_event)
            for vid, handle in link.vehicles().items():
                self._add_vehicle(vid, handle, link.uri)
        self._link_token = self._session.liveliness().declare_token(self.keys.link(self.name))
        self._watchdog = self._loop.create_task(self._watch_planner())
        self._publish_event(EventKind.LINK_UP, None, f"{len(self._vehicles)} vehicle(s)")

    async def close(self) -> None:
        """Withdraw every declaration; in-flight commands are cancelled and answered."""
        if self._closed:
            return
        self._closed = True
        self._publish_event(EventKind.LINK_DOWN, None, "bridge closing")
        tasks = [t for v in self._vehicles.values() for t in v.commands]
        if self._watchdog is not None:
            tasks.append(self._watchdog)
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        for v in self._vehicles.values():
            for timer in (v.timer, v.json_timer):
                if timer is not None:
                    timer.cancel()
            for entity in (v.token, v.cmd_queryable, v.setpoint_sub, v.state_pub):
                undeclare(entity)
        if self._batcher is not None:
            self._batcher.cancel()
        undeclare(self._planner_listener)
        undeclare(self._planner_querier)
        undeclare(self._batch_sub)
        undeclare(self._batch_pub)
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
    def vehicle_state_rate_hz(self) -> float:
        """The per-vehicle rate of the JSON states beside the batches now, Hz."""
        return 1.0 / self._json_period_s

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
            index=len(self._vehicles),
            state_pub=QOS_TELEMETRY.publisher(s, self.keys.state(vid)),
            setpoint_sub=s.declare_subscriber(
                self.keys.setpoint(vid),
                on_zenoh_thread(lambda sample, vid=vid: self._on_setpoint_sample(vid, sample)),
            ),
            cmd_queryable=s.declare_queryable(
                self.keys.cmd(vid),
                on_zenoh_thread(lambda query, vid=vid: self._on_query(vid, query)),
            ),
            token=s.liveliness().declare_token(self.keys.alive(vid)),
            guard=VehicleGuard(self.guard_settings),
        )
        self._vehicles[vid] = v
        if self._json_rate_hz is None:
            self._json_period_s = max(1.0, len(self._vehicles) / JSON_STATES_PER_S)
        return v

    def _watch_for_planner(self) -> None:
        """Resend every vehicle's JSON state soon when a planner appears (the first status
        queryable to match, ``P/status/query``, which only the planner serves): it believes
        this bridge's batch entries only after those, and would otherwise wait for the slow
        period. Nothing is ever queried."""
        try:
            q = self._planner_querier = self._session.declare_querier(self.keys.status_query)
            self._planner_listener = q.declare_matching_listener(self._on_planner_matching)
        except Exception as e:  # without it the JSON period still confirms, only later
            self._log.warning("planner-watch", "bridge %s: not watching for a planner: %s",
                              self.name, e)

    def _on_planner_matching(self, status: zenoh.MatchingStatus) -> None:
        """Zenoh's thread: hand a planner's arrival to the loop."""
        try:
            if status.matching and self._handoff is not None and not self._closed:
                self._handoff.call(self._reconfirm_json)
        except Exception as e:  # never let anything escape into zenoh's thread
            self.counters.count_drop("internal")
            self._log.warning("planner-cb", "bridge %s: matching callback: %r", self.name, e)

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
        now = self._loop.time()
        if not self._admit_state(v, snapshot, now):
            return
        v.pending = snapshot
        if self._batcher is not None:
            self._batcher.mark(vid)
            return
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
        if self._batcher is not None:  # batch mode: the link's view changed, say it at once
            v.json_last = float("-inf")
            self._batcher.mark(v.vehicle_id)
            self._batcher.now()
            return
        msg = self._state_message(v, now)
        if msg is not None:
            self._put(v.state_pub, encode(msg))

    def _state_message(self, v: _Vehicle, now: float) -> VehicleState | None:
        """The wire form of ``v``'s pending snapshot, numbered; None if there is none or it is
        not publishable (counted)."""
        snapshot, v.pending = v.pending, None
        if snapshot is None:
            return None
        v.last_pub = now
        try:
            msg = state_of(
                snapshot,
                seq=v.seq,
                sent_s=self._wall(),
                connected=bool(v.handle.connected()),
                source=self.name,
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
            return None
        v.guard.published(v.seq, now)
        v.seq += 1
        return msg

    def _admit_state(self, v: _Vehicle, snapshot: VehicleTelemetry, now: float) -> bool:
        """Judge a snapshot's position (plausibility, geofence) before it is published."""
        verdict = v.guard.judge_position(snapshot.position, now)
        if not verdict.ok:
            self.counters.count_drop("implausible", self.keys.state(v.vehicle_id))
            self._report(v, EventKind.IMPLAUSIBLE, f"position not believed: {verdict.reason}")
            return False
        if v.reported:
            v.reported.discard(EventKind.IMPLAUSIBLE.value)
        if self.guard_settings.envelope is None:
            return True
        airborne = snapshot.armed and snapshot.landed is not LandedState.ON_GROUND
        if v.guard.beyond_fence(snapshot.position, airborne):
            env = self.guard_settings.envelope
            room = env.describe() if env else ""
            self._report(v, EventKind.GEOFENCE, f"outside the geofence ({room}): holding and "
                         "landing")
            self._guard_command(v, WatchdogAction.LAND)
        return True

    def _report(self, v: _Vehicle, kind: EventKind, detail: str) -> None:
        """Publish a guard event once per episode (until the condition clears)."""
        if kind.value not in v.reported:
            v.reported.add(kind.value)
            self._log.warning(f"{kind.value}:{v.vehicle_id}", "bridge %s: %s: %s", self.name,
                              v.vehicle_id, detail)
            self._publish_event(kind, v.vehicle_id, detail)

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
        if v is None or self._closed or self._loop is None:
            return
        applied = self._apply(v, sp.state_seq, np.array(sp.velocity, dtype=float),
                              self._loop.time())
        if applied and self._on_setpoint is not None:
            self._on_setpoint(vid, sp)

    def _apply(self, v: _Vehicle, state_seq: int | None, velocity: np.ndarray,
               now: float) -> bool:
        """Fly one set point (m/s world ENU, computed from sample ``state_seq``) if the guard
        lets it through, cut to the envelope; False: dropped (counted, reported)."""
        verdict = v.guard.admit(state_seq, now)
        if verdict is not SetpointVerdict.APPLY:
            self.counters.count_drop(f"setpoint_{verdict.value}", self.keys.setpoint(v.vehicle_id))
            if verdict is SetpointVerdict.STALE:
                age = v.guard.age(state_seq, now) or 0.0
                self._report(v, EventKind.STALE_SETPOINT,
                             f"set point {age:.2f} s after its telemetry (at most "
                             f"{self.guard_settings.max_age_s:g} s): dropped")
            return False
        if v.reported:
            v.reported.discard(EventKind.STALE_SETPOINT.value)
        if self.guard_settings.envelope is not None:
            tel = v.handle.telemetry()
            velocity = v.guard.clip(velocity, None if tel is None else tel.position)
        v.handle.set_velocity(velocity)
        self.setpoints_applied += 1
        return True

    def _consumer_error(self, e: BaseException) -> None:
        self.counters.count_drop("handler_error")
        self._log.warning("consumer", "bridge %s: handler raised %r", self.name, e)

    # the planner watchdog (loop thread)

    async def _watch_planner(self) -> None:
        """Hold, then land, the vehicles of a planner that stopped sending set points."""
        assert self._loop is not None
        step = min(0.1, self.guard_settings.hold_after_s / 4)
        while not self._closed:
            now = self._loop.time()
            for v in self._vehicles.values():
                tel = v.handle.telemetry()
                action = v.guard.tick(now, tel is not None and tel.armed)
                if action is WatchdogAction.HOLD:
                    self._report(v, EventKind.PLANNER_SILENT,
                                 f"no fresh set point for {self.guard_settings.hold_after_s:g} "
                                 f"s: holding, landing in {self.guard_settings.land_after_s:g} s")
                if action is not WatchdogAction.NONE:
                    self._guard_command(v, action, watchdog=True)
            await asyncio.sleep(step)

    def _guard_command(self, v: _Vehicle, action: WatchdogAction, watchdog: bool = False) -> None:
        """The bridge's own hold or land (hold first: it stops the vehicle at once).
        ``watchdog``: for a silent planner, so the planner's next command supersedes it (the
        geofence's landing stays, whatever the planner says)."""
        async def run() -> None:
            steps = [v.handle.hold] + ([v.handle.land] if action is WatchdogAction.LAND else [])
            for step in steps:
                try:
                    await within(self._clock, self._command_timeout_s, step())
                except Exception as e:  # the planner may still do it; say why this failed
                    self._log.warning(f"guard-{step.__name__}:{v.vehicle_id}", "bridge %s: %s "
                                      "of %s failed: %r", self.name, step.__name__,
                                      v.vehicle_id, e)

        task = asyncio.get_running_loop().create_task(run())
        v.commands.add(task)
        task.add_done_callback(v.commands.discard)
        if watchdog:
            v.watchdog_commands.add(task)
            task.add_done_callback(v.watchdog_commands.discard)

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
