"""Process settings for a bus process (a link process, the planner) flying many vehicles.

:func:`settle_heap` is meant to be called once, after start-up (sessions open, bridges and
fleets started, the mission loaded): everything built so far lives as long as the process, so
it is moved out of the garbage collector's sight (``gc.freeze``). Later collections then walk
only what the control loop allocates, which keeps their pauses (the tail of the bus latency)
short. Nothing here runs at import time.

``gcs start`` calls it once the connect phase is over (:class:`~gcs.flight.supervisor.Supervisor`'s
``on_connected``), ``gcs link`` once it serves. Measured on the planner of 1000 vehicles
(``bench.planner_loop`` with ``gc.callbacks``): without it a full collection came every ~5 s of
flight and took 100-200 ms (about 150 000 objects alive after set-up), and a control step
that waits for one sends its set points that much later, which the safety filter then allows
for over its next 100 steps (:mod:`gcs.formation.timing`): the swarm slowed for 10 s each
time. With it the same flight's full collections took under 1 ms.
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
