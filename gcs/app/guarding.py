"""The link side's guard for a mission: its envelope and its freshness and watchdog bounds."""

from __future__ import annotations

from gcs.bus.guard import GuardSettings
from gcs.mission import Mission
from links.envelope import Envelope

__all__ = ["link_guard"]


def link_guard(mission: Mission, *, room: bool = True) -> GuardSettings:
    """What a link process serving ``mission``'s vehicles lets through (:mod:`gcs.bus.guard`).

    The set-point speed limit is the gains' ``v_max``; set points keep half the safety section's
    wall margin (at most 5 cm) inside the room, so the planner's own filter, which keeps the
    whole margin, is never overridden in normal flight. ``room=False`` for a link that was not
    told the mission's room (``gcs link --uri`` without ``--arena``): speed only.
    """
    arena = mission.arena
    margin = min(0.05, 0.5 * mission.safety.wall_margin_m)
    v_max = float(mission.gains.v_max)
    lo = tuple(float(x) for x in arena.lo) if room else None
    hi = tuple(float(x) for x in arena.hi) if room else None
    envelope = Envelope(
        v_max=v_max, lo=lo, hi=hi, margin_m=margin, max_speed_mps=max(5.0, 3.0 * v_max)
    )
    return GuardSettings.for_rate(mission.control.rate_hz, envelope)
