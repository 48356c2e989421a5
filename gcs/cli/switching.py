"""A shorter GIL switch interval for the service's processes.

A planner or link process runs its asyncio loop beside zenoh's threads, which deliver samples
into Python callbacks. When a thread that released the GIL (any zenoh call, a socket, numpy)
wants it back while another thread holds it, it waits for the holder's next switch: up to
``sys.getswitchinterval()``, 5 ms by default, each time. At a thousand vehicles the loop makes
thousands of such calls per second. In 1000-vehicle runs on 2 cores the planner used 10-25 %
of a core while its 10 Hz control steps came 300 ms apart; the first run with 0.5 ms flew its
goal phase at 8.6 Hz. That is one run against two, not equally loaded: a hint, not a bench
(a two-thread micro-bench did not show the wait). A shorter interval costs a little more
switching; it never changes what the code computes.
"""

from __future__ import annotations

import sys

__all__ = ["SWITCH_INTERVAL_S", "prompt_thread_switches"]

SWITCH_INTERVAL_S = 0.0005


def prompt_thread_switches() -> None:
    """Set this process's GIL switch interval to :data:`SWITCH_INTERVAL_S` (only ever
    shorter: a smaller value set by the user's own code is kept)."""
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
