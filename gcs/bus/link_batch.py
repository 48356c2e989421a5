"""The link bridge's batched traffic (:mod:`gcs.bus.batch`): one state batch per publish period,
set-point batches taken apart into the bridge's per-vehicle slots.

:class:`StateBatcher` collects the vehicles with a new snapshot and publishes them together:
the first snapshot after a quiet period schedules the batch with ``loop.call_soon``, so every
snapshot a link delivers in one burst (one loop iteration) goes into the same batch; after a
batch the next one waits for the rest of the period (``period_s``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from gcs.bus.batch import MAX_BATCH_ENTRIES, decode_setpoints, encode_states
from gcs.bus.schema import PayloadError, VehicleState, encode

if TYPE_CHECKING:
    from gcs.bus.fleet_batch import BatchQueue
    from gcs.bus.handoff import BusCounters, Inbox, RateLimitedLog

__all__ = ["BatchServer", "StateBatcher"]


class StateBatcher:
    """Schedules ``flush(now)`` on ``loop`` at most once per ``period_s`` (s, the loop's clock)
    while vehicles are marked dirty; ``flush`` takes :attr:`dirty` and publishes it."""

    def __init__(self, loop: asyncio.AbstractEventLoop, period_s: float,
                 flush: Callable[[list[str]], None]) -> None:
        self._loop = loop
        self._period_s = period_s
        self._flush = flush
        self._dirty: dict[str, None] = {}  # insertion-ordered set
        self._last = float("-inf")
        self._handle: asyncio.Handle | None = None
        self.batches = 0

    def mark(self, vehicle_id: str) -> None:
        """``vehicle_id`` has a new snapshot to publish."""
        self._dirty[vehicle_id] = None
        if self._handle is not None:
            return
        due = self._last + self._period_s
        now = self._loop.time()
        if now >= due:
            self._handle = self._loop.call_soon(self._run)
        else:
            self._handle = self._loop.call_at(due, self._run)

    def now(self) -> None:
        """Publish the dirty vehicles at once (the link's view of a vehicle changed)."""
        if self._handle is not None:
            self._handle.cancel()
        self._run()

    def _run(self) -> None:
        self._handle = None
        if not self._dirty:
            return
        ids, self._dirty = list(self._dirty), {}
        self._last = self._loop.time()
        self.batches += 1
        self._flush(ids)

    def cancel(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        self._dirty.clear()


class BatchServer:
    """The bridge's batched traffic (mixed into :class:`gcs.bus.link_bridge.LinkBridge`, which
    holds the state it uses): state batches out, the JSON states beside them, set-point batches
    in."""

    name: str
    counters: BusCounters
    _log: RateLimitedLog
    _inbox: Inbox[Any]
    _vehicles: dict[str, Any]
    _closed: bool
    _loop: asyncio.AbstractEventLoop | None
    _batch_pub: zenoh.Publisher | None
    _batch_queue: BatchQueue | None
    _json_period_s: float
    _wall: Callable[[], float]

    if TYPE_CHECKING:  # the bridge's own
        def _state_message(self, v: Any, now: float) -> VehicleState | None: ...

        def _put(self, pub: zenoh.Publisher, payload: bytes) -> None: ...

        def _apply_setpoint(self, vid: str, sp: Any) -> None: ...

        def _consumer_error(self, e: BaseException) -> None: ...

    def _flush_batch(self, ids: list[str]) -> None:
        """One state batch of ``ids`` (the vehicles with a new snapshot), and the JSON states
        that are due beside it."""
        if self._closed or self._loop is None or self._batch_pub is None:
            return
        now = self._loop.time()
        states = []
        for vid in ids:
            v = self._vehicles.get(vid)
            msg = None if v is None else self._state_message(v, now)
            if v is None or msg is None:
                continue
            states.append(msg)
            self._json_state(v, msg, now)
        for i in range(0, len(states), MAX_BATCH_ENTRIES):
            try:
                payload = encode_states(states[i : i + MAX_BATCH_ENTRIES], sent_s=self._wall(),
                                        source=self.name)
            except Exception as e:  # models built by state_of always encode; belt and braces
                self.counters.count_drop("batch_encode")
                self._log.warning("batch", "bridge %s: batch not sent: %s", self.name, e)
                continue
            self._put(self._batch_pub, payload)

    def _json_state(self, v: Any, msg: VehicleState, now: float) -> None:
        """The state on the vehicle's own key, at most every ``1/vehicle_state_rate_hz``; one
        held back goes out when its period ends (so tools see the newest state)."""
        due = v.json_last + self._json_period_s
        if now >= due:
            # The vehicles' JSON periods are spread over 16 phases (by the order they were
            # added), so that a thousand vehicles' JSON does not go out in one burst each second.
            phase = (v.index % 16) / 16 if v.json_last == float("-inf") else 0.0
            v.json_last, v.json_held = now - phase * self._json_period_s, None
            self._put(v.state_pub, encode(msg))
            return
        v.json_held = msg
        if v.json_timer is None and self._loop is not None:
            v.json_timer = self._loop.call_at(due, self._flush_json, v)

    def _flush_json(self, v: Any) -> None:
        v.json_timer = None
        msg, v.json_held = v.json_held, None
        if msg is not None and not self._closed and self._loop is not None:
            v.json_last = self._loop.time()
            self._put(v.state_pub, encode(msg))

    def _on_setpoint_batch(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: only store the batch (:class:`~gcs.bus.fleet_batch.BatchQueue`)."""
        try:
            q = self._batch_queue
            if q is not None and not self._closed:
                q.put(str(sample.key_expr), sample.payload.to_bytes())
        except Exception as e:  # never let anything escape into zenoh's thread
            self.counters.count_drop("internal")
            self._log.warning("setpoint-batch-cb", "bridge %s: set point batch callback: %r",
                              self.name, e)

    def _handle_setpoint_batch(self, key: str, raw: bytes) -> None:
        """The loop: each entry of a set-point batch applied as a set point of its own would
        be (:meth:`~gcs.bus.link_bridge.LinkBridge._apply_setpoint`: the same checks)."""
        self.counters.count_received()
        try:
            batch = decode_setpoints(raw)
        except PayloadError as e:
            self._inbox.reject(key, e.kind.value, str(e))
            return
        for sp in batch.setpoints:
            if sp.vehicle_id in self._vehicles:
                try:
                    self._apply_setpoint(sp.vehicle_id, sp)
                except Exception as e:  # a handle's bug must not stop the others
                    self._consumer_error(e)
            else:
                self._inbox.reject(key, "unknown_vehicle", f"{sp.vehicle_id!r} not served")

