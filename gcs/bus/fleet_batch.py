"""The planner's batched traffic (:mod:`gcs.bus.batch`), for :class:`gcs.bus.remote.BusFleet`.

- :class:`SetpointOutbox` buffers the set points of one control step per bridge and sends them
  as one batch per bridge: the first set point buffered schedules :meth:`SetpointOutbox.flush`
  with ``loop.call_soon``, so a supervisor that calls ``set_velocity`` for every vehicle in one
  synchronous step sends one message per bridge, after the step, without being changed.

It runs on the loop's thread (``buffer`` from another thread hands the flush over).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections import deque
from collections.abc import Callable

import numpy as np
import zenoh

from gcs.bus.batch import MAX_BATCH_ENTRIES
from gcs.bus.batch_columns import (
    F_STATE_SEQ,
    F_STATE_STAMP,
    TableCache,
    encode_setpoint_columns,
)
from gcs.bus.handoff import BusCounters, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace
from gcs.bus.schema import Setpoint
from gcs.bus.session import QOS_SETPOINT, undeclare

__all__ = ["BatchQueue", "SetpointOutbox"]


class SetpointOutbox:
    """Set points waiting for the end of the step, by bridge name.

    Args:
        wall: wall clock, UNIX s (the batch's ``sent_s``).
        source: the sender's name in the batch header.
    """

    def __init__(self, session: zenoh.Session, keys: KeySpace, counters: BusCounters,
                 log: RateLimitedLog, wall: Callable[[], float], source: str = "planner") -> None:
        self._session = session
        self._keys = keys
        self._counters = counters
        self._log = log
        self._wall = wall
        self._source = source
        # link -> vehicle -> (seq, vx, vy, vz, sent_s, state_seq, state_stamp_s): checked values
        self._pending: dict[str, dict[str, tuple | None]] = {}
        self._order: dict[str, tuple[str, ...]] = {}  # link -> its vehicles, first heard first
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._scheduled = False
        self.batches_sent = 0
        self._tables = TableCache()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._loop_thread = threading.get_ident()

    def buffer(self, link: str, sp: Setpoint) -> bool:
        """Queue ``sp`` for ``link``'s next batch; False if the outbox is not running (the
        caller then publishes it alone)."""
        return self.add(link, sp.vehicle_id, (sp.seq, *sp.velocity, sp.sent_s, sp.state_seq,
                                              sp.state_stamp_s))

    def add(self, link: str, vehicle_id: str, row: tuple) -> bool:
        """:meth:`buffer` of a set point as its checked values: (seq, vx, vy, vz (m/s world
        ENU), sent_s (UNIX s), state_seq or None, state_stamp_s or None)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        sps = self._pending.get(link)
        if sps is None:
            sps = self._pending[link] = dict.fromkeys(self._order.get(link, ()))
        sps[vehicle_id] = row
        if not self._scheduled:
            self._scheduled = True
            try:
                if threading.get_ident() == self._loop_thread:
                    loop.call_soon(self.flush)
                else:
                    loop.call_soon_threadsafe(self.flush)
            except RuntimeError:  # the loop closed under us
                self._scheduled = False
                return False
        return True

    def flush(self) -> None:
        """Send every buffered set point: one batch per bridge. Never raises."""
        self._scheduled = False
        pending, self._pending = self._pending, {}
        for link, sps in pending.items():
            # Rows in the same order every step (the link's vehicles as first heard), so the
            # batch's string table repeats and both ends reuse it (TableCache).
            self._order[link] = tuple(sps)
            ids = [vid for vid, row in sps.items() if row is not None]
            rows = [row for row in sps.values() if row is not None]
            for i in range(0, len(ids), MAX_BATCH_ENTRIES):
                self._send(link, ids[i : i + MAX_BATCH_ENTRIES], rows[i : i + MAX_BATCH_ENTRIES])

    def _send(self, link: str, ids: list[str], rows: list[tuple]) -> None:
        try:
            pub = self._pubs.get(link)
            if pub is None:
                pub = self._pubs[link] = QOS_SETPOINT.publisher(
                    self._session, self._keys.setpoint_batch(link))
            seq, vx, vy, vz, sent, sseq, sstamp = zip(*rows, strict=True)
            pub.put(encode_setpoint_columns(
                source=self._source, sent_s=self._wall(), ids=ids,
                flags=[(0 if q is None else F_STATE_SEQ) | (0 if t is None else F_STATE_STAMP)
                       for q, t in zip(sseq, sstamp, strict=True)],
                seq=seq, velocity=np.array((vx, vy, vz), dtype=float).T, sent=sent,
                state_seq=[q or 0 for q in sseq], state_stamp_s=[t or 0.0 for t in sstamp],
                tables=self._tables))
            self._counters.count_published()
            self.batches_sent += 1
        except Exception as e:
            self._counters.count_publish_error()
            self._log.warning("setpoint-batch-put", "set point batch for %s not sent: %s",
                              link, e)

    def close(self) -> None:
        self._loop = None
        self._pending.clear()
        for pub in self._pubs.values():
            with contextlib.suppress(Exception):
                undeclare(pub)
        self._pubs.clear()


class BatchQueue:
    """Raw batches from zenoh's threads, handled on the loop in arrival order.

    A zenoh callback only stores the payload (``put``); decoding and judging every entry run on
    the loop's thread, so the per-vehicle work of a big batch never competes for the GIL with
    the loop's own (measured: two threads doing it contended so much that each batch took about
    twice as long). At most ``max_pending`` batches wait; older ones are dropped first and
    counted (``batch_superseded``): their vehicles' newer states are in the later ones.
    """

    def __init__(self, handoff: LoopHandoff, handle: Callable[[str, bytes], None],
                 counters: BusCounters, on_error: Callable[[BaseException], None],
                 max_pending: int = 8, drop_reason: str = "batch_superseded") -> None:
        self._handoff = handoff
        self._handle = handle
        self._counters = counters
        self._on_error = on_error
        self._max = max_pending
        self._drop_reason = drop_reason
        self._items: deque[tuple[str, bytes]] = deque()
        self._pending = False
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._items.append((key, payload))
            while len(self._items) > self._max:
                self._items.popleft()
                self._counters.count_drop(self._drop_reason)
            if self._pending:
                return
            self._pending = True
        if not self._handoff.call(self._drain):
            with self._lock:
                self._pending = False

    def drain(self) -> None:
        """Handle every stored batch now (on the loop; the scheduled drain then finds none)."""
        self._drain()

    def _drain(self) -> None:
        with self._lock:
            items, self._items = self._items, deque()
            self._pending = False
        for key, payload in items:
            try:
                self._handle(key, payload)
            except Exception as e:
                self._on_error(e)
