"""How the supervisor's phase logic decides where its entry points differ (``gcs start`` live,
``gcs simulate`` in fast time): :class:`FlightRules`."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FlightRules"]


@dataclass(frozen=True)
class FlightRules:
    """How the phase logic decides, where the entry points differ.

    Attributes:
        takeoff_tolerance_m: take-off is over when every vehicle is within this of the
            formation altitude, m.
        offloop_allocation: above ``control.offloop_allocation_above`` vehicles, solve Eq. (3)
            in a worker thread (live); fast time keeps it in the loop, which is deterministic.
        status_period_s: publish the status at most this often, s of the supervisor's clock
            (0: every step).
        judge_final_states: a run whose vehicles did not all end landed and disarmed (one lost
            in the air, still armed) is not completed (live: ``gcs start``); fast time takes a
            removed vehicle out of its world, so nothing is left flying there.
        max_concurrent_commands: at most this many vehicles' commands (arm, take-off, ...) in
            flight at once, per phase's batch and for the vehicles coming back after a loss
            (rejoin or hold and land); a thousand at once fill the links' UDP queues and time
            out.
        departure_debounce_s: a vehicle flying on set points whose telemetry says landing, on
            the ground or disarmed (its autopilot's failsafe, its link's watchdog) for this
            long, s, has left the formation by itself (:mod:`gcs.flight.departures`).
    """

    takeoff_tolerance_m: float = 0.15
    offloop_allocation: bool = True
    status_period_s: float = 0.0
    judge_final_states: bool = False
    max_concurrent_commands: int = 100
    departure_debounce_s: float = 1.0
