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

import zenoh

from gcs.bus.batch import MAX_BATCH_ENTRIES, encode_setpoints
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
        self._pending: dict[str, dict[str, Setpoint]] = {}
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._scheduled = False
        self.batches_sent = 0

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._loop_thread = threading.get_ident()

    def buffer(self, link: str, sp: Setpoint) -> bool:
        """Queue ``sp`` for ``link``'s next batch; False if the outbox is not running (the
        caller then publishes it alone)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        self._pending.setdefault(link, {})[sp.vehicle_id] = sp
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
            items = list(sps.values())
            for i in range(0, len(items), MAX_BATCH_ENTRIES):
                self._send(link, items[i : i + MAX_BATCH_ENTRIES])

    def _send(self, link: str, sps: list[Setpoint]) -> None:
        try:
            pub = self._pubs.get(link)
            if pub is None:
                pub = self._pubs[link] = QOS_SETPOINT.publisher(
                    self._session, self._keys.setpoint_batch(link))
            pub.put(encode_setpoints(sps, sent_s=self._wall(), source=self._source))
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
                 max_pending: int = 8) -> None:
        self._handoff = handoff
        self._handle = handle
        self._counters = counters
        self._on_error = on_error
        self._max = max_pending
        self._items: deque[tuple[str, bytes]] = deque()
        self._pending = False
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._items.append((key, payload))
            while len(self._items) > self._max:
                self._items.popleft()
                self._counters.count_drop("batch_superseded")
            if self._pending:
                return
            self._pending = True
        if not self._handoff.call(self._drain):
            with self._lock:
                self._pending = False

    def _drain(self) -> None:
        with self._lock:
            items, self._items = self._items, deque()
            self._pending = False
        for key, payload in items:
            try:
                self._handle(key, payload)
            except Exception as e:
                self._on_error(e)
