"""From zenoh's threads to the asyncio loop, with counting instead of crashing.

Zenoh runs subscriber, queryable and reply callbacks on its own threads. Everything here is
written so that those callbacks stay short, never raise, and hand their result to one asyncio
loop with ``loop.call_soon_threadsafe``:

- :class:`Inbox` decodes a payload of one message type; a malformed one is counted (by reason and
  by key) and logged at a bounded rate, then dropped.
- :class:`LatestSlots` keeps the newest value per key and schedules at most one drain on the
  loop, so a fast publisher never makes anything grow (telemetry, set points).
- :class:`LoopHandoff` schedules a call on the loop and counts calls lost because the loop has
  closed.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from gcs.bus.schema import BusMessage, PayloadError, decode

__all__ = ["BusCounters", "Inbox", "LatestSlots", "LoopHandoff", "RateLimitedLog"]

_MAX_KEYS_TRACKED = 256  # distinct keys counted one by one; the rest share "<other>"

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")
M = TypeVar("M", bound=BusMessage)


@dataclass
class BusCounters:
    """What one bus component counted. Safe to update from any thread."""

    received: int = 0
    published: int = 0
    publish_errors: int = 0
    dropped: dict[str, int] = field(default_factory=dict)  # by reason
    dropped_by_key: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def count_published(self) -> None:
        with self._lock:
            self.published += 1

    def count_publish_error(self) -> None:
        with self._lock:
            self.publish_errors += 1

    def count_drop(self, reason: str, key: str | None = None) -> None:
        with self._lock:
            self.dropped[reason] = self.dropped.get(reason, 0) + 1
            if key is not None:
                if key not in self.dropped_by_key and len(self.dropped_by_key) >= _MAX_KEYS_TRACKED:
                    key = "<other>"
                self.dropped_by_key[key] = self.dropped_by_key.get(key, 0) + 1

    @property
    def dropped_total(self) -> int:
        with self._lock:
            return sum(self.dropped.values())

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "received": self.received,
                "published": self.published,
                "publish_errors": self.publish_errors,
                "dropped": dict(self.dropped),
                "dropped_by_key": dict(self.dropped_by_key),
            }


class RateLimitedLog:
    """Logs a warning per topic at most once every ``interval_s``, saying how many it held back."""

    def __init__(
        self,
        logger: logging.Logger,
        interval_s: float = 5.0,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._monotonic = monotonic
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, topic: str, msg: str, *args: object) -> None:
        now = self._monotonic()
        with self._lock:
            last = self._last.get(topic)
            if last is not None and now - last < self._interval_s:
                self._held[topic] = self._held.get(topic, 0) + 1
                return
            held = self._held.pop(topic, 0)
            self._last[topic] = now
        suffix = f" ({held} similar suppressed)" if held else ""
        self._logger.warning(msg + suffix, *args)


class LoopHandoff:
    """Schedules calls on one asyncio loop from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop, counters: BusCounters) -> None:
        self.loop = loop
        self._counters = counters

    def call(self, fn: Callable[..., object], *args: object) -> bool:
        try:
            # On the loop's own thread (asyncio's running-thread mark) no wake-up is needed.
            if threading.get_ident() == getattr(self.loop, "_thread_id", None):
                self.loop.call_soon(fn, *args)
            else:
                self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed: the component is shutting down
            self._counters.count_drop("loop_closed")
            return False
        return True


class Inbox(Generic[M]):
    """Decodes samples of one message type; counts, logs (rate-limited) and drops bad ones."""

    def __init__(
        self, model: type[M], counters: BusCounters, log: RateLimitedLog, component: str
    ) -> None:
        self.model = model
        self._counters = counters
        self._log = log
        self._component = component

    def decode(self, key: str, payload: bytes) -> M | None:
        self._counters.count_received()
        try:
            return decode(payload, self.model)
        except PayloadError as e:
            self.reject(key, e.kind.value, str(e))
            return None

    def reject(self, key: str, reason: str, detail: str) -> None:
        self._counters.count_drop(reason, key)
        self._log.warning(
            f"{self._component}:{reason}",
            "%s: dropped payload on %s: %s",
            self._component,
            key,
            detail,
        )


class LatestSlots(Generic[K, V]):
    """Newest value per key, written from any thread, delivered on the loop.

    ``put`` overwrites the key's slot and schedules one drain if none is pending; the drain calls
    ``on_value(key, value)`` for each slot filled since the last drain. Values superseded before
    the drain are never delivered: this is latest-value semantics, and nothing can grow.
    ``on_batch``, if given, is then called once with every value of the drain (key -> value).
    """

    def __init__(
        self,
        handoff: LoopHandoff,
        on_value: Callable[[K, V], None],
        on_error: Callable[[BaseException], None] | None = None,
        on_batch: Callable[[dict[K, V]], None] | None = None,
    ) -> None:
        self._handoff = handoff
        self._on_value = on_value
        self._on_batch = on_batch
        self._on_error = on_error
        self._slots: dict[K, V] = {}
        self._pending = False
        self._lock = threading.Lock()
        self.superseded = 0  # values overwritten before delivery

    def put(self, key: K, value: V) -> None:
        with self._lock:
            if key in self._slots:
                self.superseded += 1
            self._slots[key] = value
            if self._pending:
                return
            self._pending = True
        if not self._handoff.call(self._drain):
            with self._lock:
                self._pending = False

    def put_many(self, items: dict[K, V]) -> None:
        """:meth:`put` of every item, under one lock and with at most one drain scheduled
        (a batch of a whole link process)."""
        if not items:
            return
        with self._lock:
            self.superseded += sum(1 for k in items if k in self._slots)
            self._slots.update(items)
            if self._pending:
                return
            self._pending = True
        if not self._handoff.call(self._drain):
            with self._lock:
                self._pending = False

    def _drain(self) -> None:
        with self._lock:
            items, self._slots = self._slots, {}
            self._pending = False
        on_value, on_error = self._on_value, self._on_error
        for k, v in items.items():
            try:
                on_value(k, v)
            except Exception as e:  # a consumer's bug must not stop delivery to the others
                if on_error is not None:
                    on_error(e)
        if self._on_batch is not None:
            self._on_batch(items)  # after the per-key calls: all of this drain at once
