"""Process settings for a bus process (a link process, the planner) flying many vehicles.

:func:`settle_heap` is meant to be called once, after start-up (sessions open, bridges and
fleets started, the mission loaded): everything built so far lives as long as the process, so
it is moved out of the garbage collector's sight (``gc.freeze``). Later collections then walk
only what the control loop allocates, which keeps their pauses (the tail of the bus latency)
short. Nothing here runs at import time.
"""

from __future__ import annotations

import gc

__all__ = ["settle_heap"]


def settle_heap(collect: bool = True) -> int:
    """Collect once (unless ``collect`` is False: a full collection of a big heap takes tens
    of ms, which a running control loop would feel), then freeze the surviving objects;
    returns how many are frozen."""
    if collect:
        gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
