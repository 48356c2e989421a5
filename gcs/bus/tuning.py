"""Process settings for a bus process (a link process, the planner) flying many vehicles.

:func:`settle_heap` is meant to be called once, after start-up (sessions open, bridges and
fleets started, the mission loaded): everything built so far lives as long as the process, so
it is moved out of the garbage collector's sight (``gc.freeze``). Later collections then walk
only what the control loop allocates, which keeps their pauses (the tail of the bus latency)
short. Nothing here runs at import time.

``gcs start`` calls it once the connect phase is over (:class:`~gcs.flight.supervisor.Supervisor`'s
``on_connected``), ``gcs link`` once it serves, ``gcs web`` once it listens. A control step that
waits for a full collection sends its set points that much later, which the safety filter
then allows for over its next 100 steps (:mod:`gcs.formation.timing`). ``bench.bench_gc_pauses``
measures the planner's step of 1000 vehicles both ways (3 full collections in 30 s of flight,
the longest 61 ms as is and 0.4 ms frozen, on the 2-core machine).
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
