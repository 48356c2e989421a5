"""The planner's view of vehicles that live behind the bus.

:class:`BusFleet` subscribes once to every bridge's state batch (``P/batch/*/state``,
:mod:`gcs.bus.batch`), to every vehicle's own state (``P/vehicle/*/state``: older bridges, and the
confirmation below) and to the liveliness tokens of the bridges (``P/vehicle/*/alive``), and
hands out one
:class:`BusVehicleHandle` per mission vehicle. A handle is a :class:`links.base.VehicleHandle`,
so the supervisor cannot tell it from a link's own handle:

- ``telemetry()`` is the newest state sample, with ``received_s`` the local monotonic arrival
  time;
- ``connected()`` is true while the bridge's token for the vehicle is alive, the newest sample is
  younger than ``loss_timeout_s`` and the link itself reports the vehicle connected; when a
  bridge process dies, its tokens vanish and its vehicles turn disconnected at once;
- states are believed only as the continuation of the stream of the bridge serving the vehicle
  (:mod:`gcs.bus.trust`): a state from another source, or out of its sequence, is dropped,
  counted and reported (a ``state_conflict`` event on ``P/events``), and never makes the vehicle
  lost; a ``connected: false`` claim counts only once it stood uncontradicted;
- a batch entry for a vehicle counts only once a state on the vehicle's own key (which the
  router's access control reserves for the bridge serving it) named the same bridge: a bridge
  cannot claim another's vehicles through its batch; the same sample heard on both paths counts
  once, and a copy on the vehicle's key of a sample whose batch was superseded unjudged is
  counted (``late_copy``) and ignored;
- ``set_velocity`` never blocks, never raises: for a vehicle heard through a batch it buffers
  the set point, and the first of a control step schedules :meth:`BusFleet.flush` with
  ``loop.call_soon``, which sends one set-point batch per bridge (``P/batch/<link>/setpoint``);
  for the others it publishes a :class:`~gcs.bus.schema.Setpoint` on the vehicle's key;
- per shard (link bridge): :meth:`BusFleet.shards` gives vehicles, telemetry ages and whether
  it fell behind (:mod:`gcs.bus.shards`); one that does is reported (``shard_behind``);
- commands send a zenoh query to ``P/vehicle/<id>/cmd`` and raise
  :class:`~links.base.CommandError` / :class:`~links.base.CommandTimeout` from the reply.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from gcs.bus.batch import telemetry_of
from gcs.bus.batch_columns import F_CONNECTED, StateColumns, TableCache, decode_state_columns
from gcs.bus.fleet_batch import BatchQueue, SetpointOutbox
from gcs.bus.handoff import BusCounters, Inbox, LatestSlots, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace, validate_ident
from gcs.bus.remote_commands import CommandClient
from gcs.bus.remote_handle import BusVehicleHandle
from gcs.bus.schema import BusEvent, EventKind, PayloadError, Setpoint, VehicleState, encode
from gcs.bus.session import (
    QOS_COMMAND,
    QOS_SETPOINT,
    Undeclarable,
    on_zenoh_thread,
    undeclare,
)
from gcs.bus.shards import ShardBehind, ShardTable
from gcs.bus.trust import Conflict, StateStreams, StateVerdict, TrustSettings
from links.base import VehicleHandle, VehicleTelemetry

__all__ = ["BusFleet", "BusVehicleHandle"]

log = logging.getLogger(__name__)

StateCallback = Callable[[VehicleTelemetry], None]
StatesCallback = Callable[[dict[str, VehicleTelemetry]], None]  # vehicle_id -> telemetry
LivelinessCallback = Callable[[str, bool], None]  # (vehicle_id, alive)
ConflictCallback = Callable[[Conflict], None]


class BusFleet(CommandClient):
    """Handles for ``vehicle_ids`` over ``session``.

    Args:
        loss_timeout_s: a vehicle whose newest sample is older than this is not connected, s.
        command_timeout_s: how long a command waits for the bridge's reply, s. It must exceed
            the bridge's own ``command_timeout_s`` for the bridge's timeout answer to arrive.
        monotonic: local monotonic clock, s (arrival stamps, freshness).
        wall: wall clock, UNIX s (``sent_s`` of set points and commands).
        trust: how states are bound to their bridge's stream (:mod:`gcs.bus.trust`).
        shard_behind_s: a shard (link bridge) whose newest telemetry is older than this is
            behind and reported (``shard_behind``), s: about three control periods.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        vehicle_ids: Iterable[str],
        *,
        loss_timeout_s: float = 1.0,
        command_timeout_s: float = 35.0,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        trust: TrustSettings | None = None,
        shard_behind_s: float = 0.3,
    ) -> None:
        self._session = session
        self.keys = keys
        self.loss_timeout_s = loss_timeout_s
        self.streams = StateStreams(loss_timeout_s, trust)
        self.command_timeout_s = command_timeout_s
        self.monotonic = monotonic
        self.wall = wall
        self.counters = BusCounters()
        self.log = RateLimitedLog(log)
        self._inbox = Inbox(VehicleState, self.counters, self.log, "fleet")
        self.handles: dict[str, BusVehicleHandle] = {}
        for vid in vehicle_ids:
            validate_ident(vid, "vehicle id")
            self.handles[vid] = BusVehicleHandle(self, vid)
        self._state_callbacks: list[StateCallback] = []
        self._states_callbacks: list[StatesCallback] = []
        self._liveliness_callbacks: list[LivelinessCallback] = []
        self._conflict_callbacks: list[ConflictCallback] = []
        self._events_pub: zenoh.Publisher | None = None
        self._token_lock = threading.Lock()
        self._handoff: LoopHandoff | None = None
        self._slots: LatestSlots[str, VehicleTelemetry] | None = None
        self._entities: list[Undeclarable] = []
        self._closed = False
        self._shards = ShardTable(shard_behind_s)
        self._outbox = SetpointOutbox(session, keys, self.counters, self.log, wall)
        self._shard_task: asyncio.Task[None] | None = None
        self._shard_callbacks: list[Callable[[ShardBehind], None]] = []
        self._batch_queue: BatchQueue | None = None
        # States on the vehicles' own keys: queued by zenoh (no Python on its threads, so no
        # GIL hand-over per message) and judged on the loop after the batches before them.
        self._state_sub: zenoh.Subscriber | None = None
        self._state_poll: asyncio.Task[None] | None = None
        self._tables = TableCache()  # of the state batches (the loop)

    def on_state(self, callback: StateCallback) -> None:
        """Call ``callback`` on the loop with each vehicle's newest telemetry (latest value)."""
        self._state_callbacks.append(callback)

    def on_states(self, callback: StatesCallback) -> None:
        """Call ``callback`` on the loop once per hand-over with every vehicle's newest
        telemetry since the last (vehicle_id -> telemetry; a whole batch at once)."""
        self._states_callbacks.append(callback)

    def on_liveliness(self, callback: LivelinessCallback) -> None:
        """Call ``callback(vehicle_id, alive)`` on the loop when a bridge's token comes or goes."""
        self._liveliness_callbacks.append(callback)

    def on_conflict(self, callback: ConflictCallback) -> None:
        """Call ``callback`` on the loop with each state conflict report (at most one per
        vehicle per ``trust.report_every_s``), as it goes out on ``P/events``."""
        self._conflict_callbacks.append(callback)

    def on_shard_behind(self, callback: Callable[[ShardBehind], None]) -> None:
        """Call ``callback`` on the loop when a shard falls behind (once per episode)."""
        self._shard_callbacks.append(callback)

    def vehicles(self) -> dict[str, VehicleHandle]:
        return dict(self.handles)

    def buffer(self, link: str, sp: Setpoint) -> bool:
        """Queue ``sp`` for ``link``'s set-point batch of this step (see
        :class:`~gcs.bus.fleet_batch.SetpointOutbox`); False: send it alone."""
        return not self._closed and self._outbox.buffer(link, sp)

    def flush(self) -> None:
        """Send the buffered set points now, one batch per bridge (scheduled by the first
        set point of a step; calling it earlier is harmless)."""
        self._outbox.flush()

    def shards(self) -> dict[str, dict[str, object]]:
        """Per link bridge: vehicles, telemetry ages (s) and whether it is behind
        (:meth:`gcs.bus.shards.ShardTable.figures`)."""
        return self._shards.figures(self.monotonic(), self._age_of)

    def shard_status(self) -> dict[str, dict[str, object]]:
        """The shards as :class:`~gcs.bus.schema.SwarmStatus` carries them: link name ->
        ``{vehicles, heard, age_max_s}``."""
        return {k: {"vehicles": f["vehicles"], "heard": f["heard"], "age_max_s": f["age_max_s"]}
                for k, f in self.shards().items()}

    def telemetry_ages(self, ids: Iterable[str] | None = None) -> list[float | None]:
        """Each vehicle's telemetry age now, s (None: never heard), in ``ids`` order."""
        now = self.monotonic()
        return [self.handles[v].telemetry_age(now) if v in self.handles else None
                for v in (self.handles if ids is None else ids)]

    def _age_of(self, vid: str) -> float | None:
        h = self.handles.get(vid)
        return None if h is None else h.telemetry_age()

    def _down(self) -> dict[str, bool]:
        return {vid: not h.alive or (h._has_state and not h._link_connected)
                for vid, h in self.handles.items()}

    async def _watch_shards(self) -> None:
        """Report shards falling behind; checked every third of the threshold."""
        step = max(0.01, self._shards.behind_after_s / 3)
        while not self._closed:
            await asyncio.sleep(step)
            for b in self._shards.check(self.monotonic(), self._age_of, self._down()):
                self._report_shard(b)

    def _report_shard(self, b: ShardBehind) -> None:
        self.log.warning(f"shard:{b.link}", "fleet: %s", b.detail())
        pub = self._events_pub
        if pub is not None:
            try:
                ev = BusEvent(event=EventKind.SHARD_BEHIND, vehicle_id=None, detail=b.detail(),
                              source="planner", sent_s=self.wall())
                pub.put(encode(ev))
                self.counters.count_published()
            except Exception as e:
                self.counters.count_publish_error()
                self.log.warning("shard-put", "fleet: shard event not sent: %s", e)
        for cb in self._shard_callbacks:
            try:
                cb(b)
            except Exception as e:
                self._consumer_error(e)

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._handoff = LoopHandoff(loop, self.counters)
        self._slots = LatestSlots(self._handoff, self._deliver_state, self._consumer_error,
                                  on_batch=self._deliver_states)
        self._batch_queue = BatchQueue(self._handoff, self._handle_batch, self.counters,
                                       self._consumer_error)
        s = self._session
        for h in self.handles.values():
            h._setpoint_pub = QOS_SETPOINT.publisher(s, self.keys.setpoint(h.vehicle_id))
            self._entities.append(h._setpoint_pub)
        self._events_pub = QOS_COMMAND.publisher(s, self.keys.events)
        self._entities.append(self._events_pub)
        self._state_sub = s.declare_subscriber(
            self.keys.all_states, zenoh.handlers.RingChannel(4 * len(self.handles) + 64))
        self._entities.append(self._state_sub)
        self._state_poll = loop.create_task(self._poll_states())
        self._entities.append(
            s.declare_subscriber(self.keys.all_state_batches,
                                 on_zenoh_thread(self._on_batch_sample)))
        self._outbox.start(loop)
        self._shard_task = loop.create_task(self._watch_shards())
        self._entities.append(
            s.liveliness().declare_subscriber(
                self.keys.all_alive, self._on_token_sample, history=True
            )
        )

    async def close(self) -> None:
        self._closed = True
        if self._state_poll is not None:
            self._state_poll.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._state_poll
            self._state_poll = None
        if self._shard_task is not None:
            self._shard_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._shard_task
            self._shard_task = None
        self._outbox.close()
        for e in self._entities:
            undeclare(e)
        self._entities.clear()
        for h in self.handles.values():
            h._setpoint_pub = None
        self._events_pub = None

    async def __aenter__(self) -> BusFleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # zenoh threads

    async def _poll_states(self, fast_s: float = 0.01, slow_s: float = 0.05) -> None:
        """Every ``fast_s`` while a vehicle is not served through batches (its own key is its
        only path: per-vehicle bridges, start-up), else every ``slow_s`` (the copies there
        only confirm what the batches said)."""
        while not self._closed:
            self._drain_states()
            slow = all(h.link is not None for h in self.handles.values())
            await asyncio.sleep(slow_s if slow else fast_s)

    def _drain_states(self) -> None:
        """The loop: the batches heard so far first, then every state queued on the
        vehicles' own keys (a sample's copy there follows its batch: a duplicate)."""
        sub = self._state_sub
        if sub is None or self._closed:
            return
        if self._batch_queue is not None:
            self._batch_queue.drain()
        for _ in range(4 * len(self.handles) + 64):
            try:
                sample = sub.try_recv()
            except Exception:  # the subscriber was undeclared under us
                return
            if sample is None:
                return
            self._handle_state(str(sample.key_expr), sample.payload.to_bytes())

    def _handle_state(self, key: str, raw: bytes) -> None:
        try:
            msg = self._inbox.decode(key, raw)
            if msg is None:
                return
            vid = self.keys.vehicle_id_of(key)
            if vid != msg.vehicle_id:
                self._inbox.reject(key, "vehicle_mismatch", f"payload names {msg.vehicle_id!r}")
                return
            h = self.handles.get(vid)
            if h is None:
                self._inbox.reject(key, "unknown_vehicle", f"{vid!r} is not in this mission")
                return
            # The bridge whose batches carry the vehicle: this is their (slower) copy.
            copy = h.link is not None and h.link == msg.source
            if self._accept(h, msg, key, self.monotonic(), None, copy=copy) is not None:
                # Believed on the vehicle's own key: its batches from this bridge count now.
                h._json_source = msg.source
        except Exception as e:
            self.counters.count_drop("internal")
            self.log.warning("state-cb", "fleet: state callback: %r", e)

    def _on_batch_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: only store the batch (:class:`~gcs.bus.fleet_batch.BatchQueue`)."""
        try:
            q = self._batch_queue
            if q is not None and not self._closed:
                q.put(str(sample.key_expr), sample.payload.to_bytes())
        except Exception as e:
            self.counters.count_drop("internal")
            self.log.warning("batch-cb", "fleet: state batch callback: %r", e)

    def _handle_batch(self, key: str, raw: bytes) -> None:
        """The loop: every entry of one state batch, judged like a state of its own."""
        try:
            self.counters.count_received()
            try:
                c = decode_state_columns(raw, self._tables)
            except PayloadError as e:
                self._inbox.reject(key, e.kind.value, str(e))
                return
            link = self.keys.batch_link_of(key)
            if link is None or c.source != link:
                self._inbox.reject(key, "source_mismatch", f"batch names {c.source!r}")
                return
            self._judge_batch(key, link, c, self.monotonic())
        except Exception as e:
            self.counters.count_drop("internal")
            self.log.warning("batch", "fleet: state batch: %r", e)

    def _judge_batch(self, key: str, link: str, c: StateColumns, now: float) -> None:
        """Every row of one state batch, judged like a state of its own (:meth:`_accept`'s
        rules, :meth:`StateStreams.judge_batch`), without building a model per row."""
        handles, rows = self.handles, []
        for i, vid in enumerate(c.ids):
            h = handles.get(vid)
            if h is None:
                self._inbox.reject(key, "unknown_vehicle", f"{vid!r} is not in this mission")
            elif h._json_source != link:
                # Not (yet) confirmed on the vehicle's own, access-controlled key.
                self.counters.count_drop("unconfirmed_source", key)
            else:
                rows.append(i)
        ids, seq, flags, stamp = c.ids, c.seq, c.flags, c.stamp_s
        verdicts, due = self.streams.judge_batch(
            [ids[i] for i in rows], link, [seq[i] for i in rows],
            [bool(flags[i] & F_CONNECTED) for i in rows], now, [stamp[i] for i in rows])
        heard = []
        out: dict[str, VehicleTelemetry] = {}  # handed to the loop together
        accept, dup = StateVerdict.ACCEPT, StateVerdict.DUPLICATE
        for i, verdict in zip(rows, verdicts, strict=True):
            vid = ids[i]
            h = handles[vid]
            if verdict is accept:
                t = c.telemetry(i, now)
                h._set_row(c, i, t)
                if h.link != link:
                    h.link = link
                    self._shards.move(vid, link)
                out[vid] = t
                heard.append(vid)
            elif verdict is dup:
                if h.link == link:
                    heard.append(vid)
            else:
                self._inbox.reject(key, verdict.value,
                                   _dropped(vid, link, int(seq[i]), verdict,
                                            self.streams.bound_source(vid)))
        for conflict in due:
            if self._handoff is not None:
                self._handoff.call(self._report_conflict, conflict)
        self._shards.heard(link, heard, now)
        if out and self._slots is not None and (self._state_callbacks
                                                or self._states_callbacks):
            self._slots.put_many(out)

    def _accept(self, h: BusVehicleHandle, msg: VehicleState, key: str, now: float,
                link: str | None, out: dict[str, VehicleTelemetry] | None = None,
                copy: bool = False) -> StateVerdict | None:
        """Judge one state (:mod:`gcs.bus.trust`) and make it the vehicle's telemetry if it
        is believed; ``link``: the bridge whose batch carried it; ``out``: where to leave the
        telemetry for the state callbacks (the batch hands them over at once); ``copy``: it
        came on the vehicle's key from the bridge whose batches carry the vehicle. Returns the
        verdict if the state is believed (ACCEPT, or DUPLICATE: the sample again), else None."""
        vid = h.vehicle_id
        verdict = self.streams.judge(vid, msg.source, msg.seq, msg.connected, now, msg.stamp_s,
                                     copy)
        if verdict is StateVerdict.DUPLICATE:
            return verdict
        if verdict is StateVerdict.LATE_COPY:  # benign: counted, not logged, not a conflict
            self.counters.count_drop("late_copy")
            return None
        if verdict is StateVerdict.ACCEPT:
            t = telemetry_of(msg, now)
            h._state, h._telemetry = msg, t
            if link is not None and h.link != link:
                h.link = link
                self._shards.move(vid, link)
            if self._slots is not None and (self._state_callbacks or self._states_callbacks):
                if out is not None:
                    out[vid] = t
                else:
                    self._slots.put(vid, t)
        else:
            self._inbox.reject(key, verdict.value, _dropped(
                vid, msg.source, msg.seq, verdict, self.streams.bound_source(vid)))
        conflict = self.streams.report_due(vid, now)
        if conflict is not None and self._handoff is not None:
            self._handoff.call(self._report_conflict, conflict)
        return verdict if verdict is StateVerdict.ACCEPT else None

    def _on_token_sample(self, sample: zenoh.Sample) -> None:
        try:
            vid = self.keys.vehicle_id_of(str(sample.key_expr))
            h = self.handles.get(vid) if vid is not None else None
            if h is None:
                return
            with self._token_lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    h._alive_tokens += 1
                else:
                    h._alive_tokens = max(0, h._alive_tokens - 1)
                alive = h._alive_tokens > 0
                if not alive:  # the bridge closed or died: a new one's stream will be believed
                    self.streams.unbind(h.vehicle_id)
                    h.link = None
            if self._handoff is not None and self._liveliness_callbacks:
                self._handoff.call(self._deliver_liveliness, h.vehicle_id, alive)
        except Exception as e:
            self.counters.count_drop("internal")
            self.log.warning("token-cb", "fleet: liveliness callback: %r", e)

    # loop thread

    def _deliver_state(self, vid: str, t: VehicleTelemetry) -> None:
        for cb in self._state_callbacks:
            cb(t)

    def _deliver_states(self, items: dict[str, VehicleTelemetry]) -> None:
        for cb in self._states_callbacks:
            try:
                cb(items)
            except Exception as e:
                self._consumer_error(e)

    def _deliver_liveliness(self, vid: str, alive: bool) -> None:
        for cb in self._liveliness_callbacks:
            try:
                cb(vid, alive)
            except Exception as e:
                self._consumer_error(e)

    def _consumer_error(self, e: BaseException) -> None:
        self.counters.count_drop("handler_error")
        self.log.warning("consumer", "fleet: callback raised %r", e)

    def _report_conflict(self, c: Conflict) -> None:
        """Publish one ``state_conflict`` event and tell the callbacks (on the loop)."""
        detail = (
            f"{c.dropped} state(s) dropped ({c.reason.value}, latest from {c.source!r}): "
            f"{c.vehicle_id} is served by {c.bound!r}"
        )
        pub = self._events_pub
        if pub is not None:
            try:
                ev = BusEvent(
                    event=EventKind.STATE_CONFLICT,
                    vehicle_id=c.vehicle_id,
                    detail=detail[:1024],
                    source="planner",
                    sent_s=self.wall(),
                )
                pub.put(encode(ev))
                self.counters.count_published()
            except Exception as e:
                self.counters.count_publish_error()
                self.log.warning("conflict-put", "fleet: conflict event not sent: %s", e)
        for cb in self._conflict_callbacks:
            try:
                cb(c)
            except Exception as e:
                self._consumer_error(e)


def _dropped(vid: str, source: str, seq: int, verdict: StateVerdict, bound: str | None) -> str:
    """Why a state was not believed, in words (the log line of a rejected state)."""
    if verdict is StateVerdict.SEQ_REPLAY and source == bound:
        why = "older than the newest state believed (a late copy, or a replay)"
    elif verdict is StateVerdict.SEQ_JUMP and source == bound:
        why = "too far ahead of the newest state believed"
    else:
        why = f"{vid} is served by {bound!r}"
    return f"state from {source!r} seq {seq} dropped: {why}"
