"""The link bridge's batched traffic (:mod:`gcs.bus.batch`): one state batch per publish period,
set-point batches taken apart into the bridge's per-vehicle slots.

:class:`StateBatcher` collects the vehicles with a new snapshot and publishes them together:
the first snapshot after a quiet period schedules the batch with ``loop.call_soon``, so every
snapshot a link delivers in one burst (one loop iteration) goes into the same batch; after a
batch the next one waits for the rest of the period (``period_s``).

:class:`BatchServer` builds each state batch from columns (:mod:`gcs.bus.batch_columns`): the
schema's bounds are checked per column, and a :class:`~gcs.bus.schema.VehicleState` is built
only for the JSON state beside the batch (when due) or for a batch that holds a value out of
bounds (then every row is judged alone, and only the bad ones are dropped).

The JSON state of a vehicle is due once per the bridge's JSON period (``_json_period_s``, 16
phases spread the vehicles over it; its first ``FAST_JSON_SENDS`` at most ``FAST_JSON_S``
apart), and at once when what tools show of it changed (connected, armed, landed, mode:
compared as the batch's own columns, no model built) or, spread over about a second, when a
planner appeared (:meth:`BatchServer._reconfirm_json`).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from gcs.bus.batch import MAX_BATCH_ENTRIES, encode_states, state_of
from gcs.bus.batch_columns import (
    F_ARMED,
    F_BATTERY_REM,
    F_BATTERY_V,
    F_CONNECTED,
    F_POSITION,
    F_STATE_SEQ,
    F_VELOCITY,
    LANDED_CODE,
    MAX_BATTERY_V,
    MAX_COORD_M,
    MAX_SPEED_MS,
    MAX_TIME_S,
    TableCache,
    decode_setpoint_columns,
    encode_state_columns,
)
from gcs.bus.schema import PayloadError, VehicleState, encode
from links.base import LandedState, Link, VehicleTelemetry

if TYPE_CHECKING:
    from gcs.bus.fleet_batch import BatchQueue
    from gcs.bus.handoff import BusCounters, Inbox, RateLimitedLog

__all__ = ["FAST_JSON_S", "FAST_JSON_SENDS", "BatchServer", "StateBatcher"]


class StateBatcher:
    """Schedules ``flush(now)`` on ``loop`` at most once per ``period_s`` (s, the loop's clock)
    while vehicles are marked dirty; ``flush`` takes :attr:`dirty` and publishes it."""

    def __init__(self, loop: asyncio.AbstractEventLoop, period_s: float,
                 flush: Callable[[list[str]], None]) -> None:
        self._loop = loop
        self._period_s = period_s
        self._flush = flush
        # Every vehicle ever marked, in the order first marked -> dirty now. Batches list
        # their vehicles in this order, so the batch's string table repeats (TableCache).
        self._dirty: dict[str, bool] = {}
        self._count = 0
        self._last = float("-inf")
        self._handle: asyncio.Handle | None = None
        self.batches = 0

    def mark(self, vehicle_id: str) -> None:
        """``vehicle_id`` has a new snapshot to publish."""
        d = self._dirty
        if not d.get(vehicle_id, False):
            d[vehicle_id] = True
            self._count += 1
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
        if not self._count:
            return
        d = self._dirty
        ids = [vid for vid, dirty in d.items() if dirty]
        self._dirty, self._count = dict.fromkeys(d, False), 0
        self._last = self._loop.time()
        self.batches += 1
        self._flush(ids)

    def cancel(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        self._dirty.clear()
        self._count = 0


_ZERO3 = (0.0, 0.0, 0.0)
_VIEW_FLAGS = F_ARMED | F_CONNECTED  # of a batch row's flags: part of what tools show
_PHASES = 16  # the JSON periods of a bridge's vehicles are spread over this many phases
# A vehicle's first JSON states (and the next ones after a planner appeared) come at most this
# far apart, s, whatever the slow period: the very first can be lost while a new session's
# routes are still being learnt (measured: 70 of 250), and the planner believes none of the
# vehicle's batch entries until one arrives.
FAST_JSON_S = 1.0
FAST_JSON_SENDS = 3


def _within(a: np.ndarray, lo: float, hi: float) -> bool:
    return bool(((a >= lo) & (a <= hi)).all())  # False for NaN too


class _Rows:
    """The columns of one state batch, gathered row by row from link snapshots."""

    def __init__(self) -> None:
        self.vehicles: list[Any] = []
        self.snapshots: list[VehicleTelemetry] = []
        self.connected: list[bool] = []
        self.ids: list[str] = []
        self.flags: list[int] = []
        self.landed: list[int] = []
        self.modes: list[str] = []
        self.autopilots: list[str] = []
        self.stamps: list[object] = []
        self.pos: list[object] = []
        self.vel: list[object] = []
        self.bv: list[object] = []
        self.br: list[object] = []
        self.lq: list[object] = []

    def add(self, v: Any, t: VehicleTelemetry, connected: bool) -> None:
        p, u, bv, br = t.position, t.velocity, t.battery_v, t.battery_remaining
        self.vehicles.append(v)
        self.snapshots.append(t)
        self.connected.append(connected)
        self.ids.append(v.vehicle_id)
        self.flags.append((F_POSITION if p is not None else 0)
                          | (F_VELOCITY if u is not None else 0)
                          | (F_BATTERY_V if bv is not None else 0)
                          | (F_BATTERY_REM if br is not None else 0)
                          | (F_ARMED if t.armed else 0) | (F_CONNECTED if connected else 0))
        landed = t.landed
        # KeyError for anything but a LandedState (a plain string equal to one would hash alike)
        self.landed.append(LANDED_CODE[landed] if type(landed) is LandedState else -1)
        self.modes.append(t.mode if type(t.mode) is str else str(t.mode))
        self.autopilots.append(t.autopilot if type(t.autopilot) is str else str(t.autopilot))
        self.stamps.append(t.stamp_s)
        self.pos.append(_ZERO3 if p is None else p)
        self.vel.append(_ZERO3 if u is None else u)
        self.bv.append(0.0 if bv is None else bv)
        self.br.append(0.0 if br is None else br)
        self.lq.append(t.link_quality)

    def arrays(self) -> dict[str, Any] | None:
        """The numeric columns, or None if any value is malformed or beyond the schema's
        bounds (the caller then judges each row alone)."""
        try:
            cols = {
                "stamp_s": np.array(self.stamps, dtype=float),
                "position": np.array(self.pos, dtype=float).reshape(-1, 3),
                "velocity": np.array(self.vel, dtype=float).reshape(-1, 3),
                "battery_v": np.array(self.bv, dtype=float),
                "battery_remaining": np.array(self.br, dtype=float),
                "link_quality": np.array(self.lq, dtype=float),
            }
        except Exception:  # a None, a wrong shape, a string: judged row by row
            return None
        n = len(self.ids)
        if (cols["position"].shape[0] != n or cols["velocity"].shape[0] != n
                or -1 in self.landed
                or not _within(cols["stamp_s"], -MAX_TIME_S, MAX_TIME_S)
                or not _within(cols["position"], -MAX_COORD_M, MAX_COORD_M)
                or not _within(cols["velocity"], -MAX_SPEED_MS, MAX_SPEED_MS)
                or not _within(cols["battery_v"], 0.0, MAX_BATTERY_V)
                or not _within(cols["battery_remaining"], 0.0, 1.0)
                or not _within(cols["link_quality"], 0.0, 1.0)):
            return None
        return cols


class BatchServer:
    """The bridge's batched traffic (mixed into :class:`gcs.bus.link_bridge.LinkBridge`, which
    holds the state it uses): state batches out, the JSON states beside them, set-point batches
    in."""

    name: str
    counters: BusCounters
    _log: RateLimitedLog
    _inbox: Inbox[Any]
    _vehicles: dict[str, Any]
    _links: list[Link]
    _closed: bool
    _loop: asyncio.AbstractEventLoop | None
    _batch_pub: zenoh.Publisher | None
    _batch_queue: BatchQueue | None
    _json_period_s: float
    _wall: Callable[[], float]
    _tables: TableCache
    _on_setpoint: Callable[[str, Any], None] | None

    if TYPE_CHECKING:  # the bridge's own
        def _state_message(self, v: Any, now: float) -> VehicleState | None: ...

        def _put(self, pub: zenoh.Publisher, payload: bytes) -> None: ...

        def _apply(self, v: Any, state_seq: int | None, velocity: np.ndarray,
                   now: float) -> bool: ...

        def _consumer_error(self, e: BaseException) -> None: ...

    def _flush_batch(self, ids: list[str]) -> None:
        """One state batch of ``ids`` (the vehicles with a new snapshot), and the JSON states
        that are due beside it."""
        if self._closed or self._loop is None or self._batch_pub is None:
            return
        now = self._loop.time()
        rows = _Rows()
        vehicles = self._vehicles
        for vid in ids:
            v = vehicles.get(vid)
            if v is None or v.pending is None:
                continue
            t, v.pending = v.pending, None
            v.last_pub = now
            rows.add(v, t, bool(v.handle.connected()))
        cols = rows.arrays() if rows.ids else None
        if cols is None:
            self._flush_models(rows, now)
            return
        wall = self._wall()
        seqs = []
        for v in rows.vehicles:
            seq = v.seq
            seqs.append(seq)
            v.guard.published(seq, now)
            v.seq = seq + 1
        for i in range(0, len(seqs), MAX_BATCH_ENTRIES):
            part = slice(i, i + MAX_BATCH_ENTRIES)
            try:
                payload = encode_state_columns(
                    source=self.name, sent_s=wall, ids=rows.ids[part], flags=rows.flags[part],
                    landed=rows.landed[part], modes=rows.modes[part],
                    autopilots=rows.autopilots[part], seq=seqs[part],
                    tables=self._tables, **{k: c[part] for k, c in cols.items()})
            except Exception as e:  # checked columns always encode; belt and braces
                self.counters.count_drop("batch_encode")
                self._log.warning("batch", "bridge %s: batch not sent: %s", self.name, e)
                continue
            self._put(self._batch_pub, payload)
        # After the batch: the planner hears each sample first where it flies it, and the
        # JSON copy of it is a duplicate it ignores (no second answer, no second batch).
        json_state, flags, landed, modes = self._json_state, rows.flags, rows.landed, rows.modes
        for k, v in enumerate(rows.vehicles):
            json_state(v, (rows.snapshots[k], seqs[k], wall, rows.connected[k]),
                       (flags[k] & _VIEW_FLAGS, landed[k], modes[k]), now)

    def _flush_models(self, rows: _Rows, now: float) -> None:
        """A batch with a malformed or out-of-bounds value: each row judged alone (the bad
        ones counted, logged and dropped), the rest sent."""
        if self._batch_pub is None:
            return
        states, served = [], []
        for v, t in zip(rows.vehicles, rows.snapshots, strict=True):
            v.pending = t
            msg = self._state_message(v, now)
            if msg is not None:
                states.append(msg)
                served.append(v)
        for i in range(0, len(states), MAX_BATCH_ENTRIES):
            try:
                payload = encode_states(states[i : i + MAX_BATCH_ENTRIES], sent_s=self._wall(),
                                        source=self.name)
            except Exception as e:  # models built by state_of always encode; belt and braces
                self.counters.count_drop("batch_encode")
                self._log.warning("batch", "bridge %s: batch not sent: %s", self.name, e)
                continue
            self._put(self._batch_pub, payload)
        for v, msg in zip(served, states, strict=True):
            view = ((F_ARMED if msg.armed else 0) | (F_CONNECTED if msg.connected else 0),
                    LANDED_CODE.get(msg.landed, -1), msg.mode)
            self._json_state(v, msg, view, now)

    def _json_period(self, v: Any) -> float:
        """``v``'s JSON period now, s: at most ``FAST_JSON_S`` for its first few."""
        slow = self._json_period_s
        return min(slow, FAST_JSON_S) if v.json_fast > 0 else slow

    def _json_state(self, v: Any, held: object, view: tuple, now: float) -> None:
        """The state on the vehicle's own key, at most every :meth:`_json_period`, or at
        once if ``view`` (what tools show: armed and connected flags, landed code, mode)
        differs from the last one sent; one held back goes out when its period ends (so tools
        see the newest state). ``held``: a :class:`VehicleState`, or (snapshot, seq, sent_s,
        connected) to build it from."""
        if v.json_last == -math.inf:
            # Its first (or the first after a link event): in its phase of the (fast) period,
            # not at once: 250 JSON states in one burst lost a quarter to a half of them
            # (measured, a bridge starting beside a planner, or a planner appearing), where 16
            # smaller bursts go through.
            fast = self._json_period(v)
            v.json_last = now - fast + (v.index % _PHASES) / _PHASES * fast
        due = v.json_last + self._json_period(v)
        if now >= due or (view != v.json_view and v.json_view is not None):
            v.json_held, v.json_view = None, view
            if v.json_timer is not None:
                v.json_timer.cancel()
                v.json_timer = None
            self._json_sent(v, now)
            self._send_json(v, held)
            return
        v.json_held = (held, view)
        if v.json_timer is None and self._loop is not None:
            v.json_timer = self._loop.call_at(due, self._flush_json, v)

    def _json_sent(self, v: Any, now: float) -> None:
        """Start ``v``'s next JSON period at ``now`` (a JSON state goes out)."""
        was = self._json_period(v)
        if v.json_fast > 0:
            v.json_fast -= 1
        period = self._json_period(v)
        if period != was:
            # The vehicles' JSON periods are spread over 16 phases (by the order they were
            # added), so that a thousand vehicles' JSON does not go out in one burst each
            # period: from their first (above), and again when the slow period begins.
            v.json_last = now - (v.index % _PHASES) / _PHASES * period
        else:
            v.json_last = now

    def _reconfirm_json(self) -> None:
        """A planner appeared: every vehicle's next JSON states within about a second (in the
        16 phases), not at the end of its period. The planner believes a vehicle's batch
        entries only once a state on the vehicle's own key named this bridge."""
        loop = self._loop
        if self._closed or loop is None:
            return
        now = loop.time()
        for v in self._vehicles.values():
            v.json_fast = max(v.json_fast, FAST_JSON_SENDS - 1)
            if v.json_last == -math.inf:
                continue  # its first JSON state is in its phase anyway
            # In its phase even if it was due sooner: all at once would be one burst. None at
            # once: the planner's subscription may reach this session's routes a little after
            # its queryable (measured: a whole phase of 16 lost when sent at once).
            period = self._json_period(v)
            due = now + (v.index % _PHASES + 1) / _PHASES * period
            v.json_last = due - period
            if v.json_timer is not None:
                v.json_timer.cancel()
                v.json_timer = None
            if v.json_held is not None:
                v.json_timer = loop.call_at(due, self._flush_json, v)

    def _send_json(self, v: Any, held: object) -> None:
        msg = held
        if isinstance(held, tuple):
            t, seq, sent, connected = held
            try:
                msg = state_of(t, seq=seq, sent_s=sent, connected=connected, source=self.name)
            except Exception:  # its batch's columns were checked: cannot happen
                self.counters.count_drop("invalid_telemetry")
                return
        self._put(v.state_pub, encode(msg))  # type: ignore[arg-type]

    def _flush_json(self, v: Any) -> None:
        v.json_timer = None
        held, v.json_held = v.json_held, None
        if held is not None and not self._closed and self._loop is not None:
            self._json_sent(v, self._loop.time())
            msg, v.json_view = held
            self._send_json(v, msg)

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
        be (:meth:`~gcs.bus.link_bridge.LinkBridge._apply`: the same checks)."""
        self.counters.count_received()
        try:
            c = decode_setpoint_columns(raw, self._tables)
        except PayloadError as e:
            self._inbox.reject(key, e.kind.value, str(e))
            return
        if self._closed or self._loop is None:
            return
        now = self._loop.time()
        vehicles, observe, apply = self._vehicles, self._on_setpoint, self._apply
        vel, flags, state_seq = c.velocity, c.flags, c.state_seq
        with contextlib.ExitStack() as held:
            # The whole batch's set points leave each link together (links.base.Link.batched).
            for link in self._links:
                held.enter_context(link.batched())
            for i, vid in enumerate(c.ids):
                v = vehicles.get(vid)
                if v is None:
                    self._inbox.reject(key, "unknown_vehicle", f"{vid!r} not served")
                    continue
                try:
                    q = state_seq[i] if flags[i] & F_STATE_SEQ else None
                    if apply(v, q, vel[i], now) and observe is not None:
                        observe(vid, c.setpoint(i))
                except Exception as e:  # a handle's bug must not stop the others
                    self._consumer_error(e)
