"""Keep the firmware's set point watchdog fed while the link streams velocity set points.

The Crazyflie levels out 0.5 s after its last streamed set point and cuts the motors after 2 s.
While the link is in velocity mode, this re-sends a set point whenever none went out for
``period_s`` (<= 0.2 s): the planner's last one while it is younger than ``hold_s``, then zero
velocity (hover), so a planner that stalls leaves the vehicle hovering, not flying away.

It runs on its own thread, not as an asyncio task: the point is to survive an event loop that is
blocked (a planner step that hogs the loop); cflib's ``send_packet`` is thread-safe. The wait is
``Event.wait(timeout)`` on that thread, never a sleep in the caller.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

__all__ = ["SetpointKeepAlive"]

SendFn = Callable[[np.ndarray], None]  # (3,) m/s, Crazyflie world frame


class SetpointKeepAlive:
    def __init__(
        self, send: SendFn, period_s: float, hold_s: float,
        clock: Callable[[], float] = time.monotonic, name: str = "cf-keepalive",
    ) -> None:
        self._send = send
        self.period_s = period_s
        self.hold_s = hold_s
        self._clock = clock
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self._active = False
        self._last: np.ndarray | None = None
        self._last_set = -np.inf
        self._last_sent = -np.inf
        self.resent = 0
        self.hover_sent = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        with self._lock:
            self._stop = True
        self._wake.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def activate(self, on: bool) -> None:
        """Start (zero velocity until the planner speaks) or stop streaming."""
        with self._lock:
            self._active = on
            self._last = None
            self._last_set = -np.inf
        self._wake.set()

    @property
    def active(self) -> bool:
        return self._active

    def note(self, v_cf: np.ndarray, sent: bool) -> None:
        """The planner's newest set point; ``sent`` if the caller already transmitted it."""
        now = self._clock()
        with self._lock:
            self._last = np.array(v_cf, dtype=float)
            self._last_set = now
            if sent:
                self._last_sent = now

    def _run(self) -> None:
        while True:
            self._wake.wait(self.period_s / 2)
            self._wake.clear()
            with self._lock:
                if self._stop:
                    return
                now = self._clock()
                if not self._active or now - self._last_sent < self.period_s:
                    continue
                fresh = self._last is not None and now - self._last_set < self.hold_s
                v = self._last.copy() if fresh and self._last is not None else np.zeros(3)
                self._last_sent = now
            try:
                self._send(v)
            except Exception:  # a closing cflib link; the link reports loss on its own
                self.errors += 1
                continue
            if fresh:
                self.resent += 1
            else:
                self.hover_sent += 1
