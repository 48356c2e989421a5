"""What the link side lets through to one vehicle (pure state; the bridge does the I/O).

Nothing stale, nothing outside the envelope reaches a motor, whatever the bus says:

- **freshness**: every set point names the state sample it was computed from
  (``Setpoint.state_seq``, the ``seq`` this bridge gave that sample). The bridge remembers when
  it published each of its recent samples, on its own monotonic clock, so a set point's age is
  the whole round trip (telemetry out, planning, set point back) measured on one clock, however
  far apart the hosts' clocks are. A set point older than ``max_age_s``, or naming a sample this
  bridge never published (or forgot), is dropped;
- **watchdog**: once the planner flies a vehicle with set points, the planner must keep talking.
  No fresh set point for ``hold_after_s``: the bridge commands hold; ``land_after_s`` later, still
  nothing: land. Until the planner sends a command again (e.g. ``start_velocity_control`` when
  the vehicle rejoins), set points are dropped: after the watchdog fired, a set point alone does
  not take a vehicle out of its hold;
- **envelope** (:class:`links.envelope.Envelope`): speed, room, geofence; positions judged by
  :class:`links.envelope.Plausibility` before they are published.
"""

from __future__ import annotations

import enum
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from links.envelope import Envelope, Plausibility, Verdict

__all__ = ["GuardSettings", "SetpointVerdict", "VehicleGuard", "WatchdogAction"]

_REMEMBERED_SAMPLES = 256  # at 50 Hz, 5 s of published samples
_BELIEVED = Verdict(True)


@dataclass(frozen=True)
class GuardSettings:
    """Args:
    envelope: the flight envelope (None: no envelope, freshness and watchdog only).
    max_age_s: oldest round trip a set point may have, s.
    hold_after_s: planner silence before the bridge holds a vehicle it was flying, s.
    land_after_s: further silence before it lands it, s.
    """

    envelope: Envelope | None = None
    max_age_s: float = 0.4
    hold_after_s: float = 0.5
    land_after_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("max_age_s", "hold_after_s", "land_after_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v}")

    @classmethod
    def for_rate(cls, control_rate_hz: float, envelope: Envelope | None = None) -> GuardSettings:
        """Bounds for a planner stepping at ``control_rate_hz``: a set point may be three
        control periods plus 0.25 s of scheduling slack old (at least 0.4 s: a loaded 2-core
        machine was measured at 0.28 s round trips); silence for five periods, and at least
        1 s, is a silent planner.

        The 1 s floor is PX4's own offboard-loss time (``COM_OF_LOSS_T``). A shorter one adds
        no safety: the link's set point expires into a hover after three periods (at least
        0.3 s, :mod:`links.mavlink.setpoints`) whatever the watchdog does. But it turns one
        stall of a loaded planner (0.7 s, measured at 1000 vehicles on 2 cores) into a
        hold that only a new command ends, i.e. a whole swarm landed."""
        period = 1.0 / control_rate_hz
        return cls(
            envelope=envelope,
            max_age_s=max(0.4, 3.0 * period + 0.25),
            hold_after_s=max(1.0, 5.0 * period),
        )


class SetpointVerdict(str, enum.Enum):
    APPLY = "apply"
    STALE = "stale"  # older than max_age_s
    UNKNOWN_SAMPLE = "unknown_sample"  # names no sample this bridge remembers
    HELD = "held"  # the watchdog or the geofence holds the vehicle


class WatchdogAction(str, enum.Enum):
    NONE = "none"
    HOLD = "hold"
    LAND = "land"


@dataclass
class VehicleGuard:
    """The guard of one vehicle. Times are the bridge's monotonic clock, s."""

    settings: GuardSettings
    _published: OrderedDict[int, float] = field(default_factory=OrderedDict)
    _flying_since_command: bool = False
    _last_setpoint_s: float = -math.inf
    _held_at: float | None = None
    _landed_by_guard: bool = False
    fenced: bool = False
    plausibility: Plausibility | None = None

    def __post_init__(self) -> None:
        if self.settings.envelope is not None and self.plausibility is None:
            self.plausibility = Plausibility(self.settings.envelope)

    # telemetry

    def judge_position(self, position: np.ndarray | None, t: float) -> Verdict:
        if position is None or self.plausibility is None:
            return _BELIEVED
        return self.plausibility.judge(position, t)

    def published(self, seq: int, t: float) -> None:
        """Sample ``seq`` went out on the bus at ``t``."""
        p = self._published
        p[seq] = t
        if len(p) > _REMEMBERED_SAMPLES:
            p.popitem(last=False)

    def beyond_fence(self, position: np.ndarray | None, airborne: bool) -> bool:
        """Whether the vehicle must be held and landed for leaving the room (once)."""
        env = self.settings.envelope
        if self.fenced or env is None or position is None or not airborne:
            return False
        if env.beyond_fence(position):
            self.fenced = True
            return True
        return False

    # set points

    def admit(self, state_seq: int | None, now: float) -> SetpointVerdict:
        """Whether a set point computed from sample ``state_seq`` may fly now."""
        if self.fenced or self._held_at is not None:
            return SetpointVerdict.HELD
        sent = None if state_seq is None else self._published.get(state_seq)
        if sent is None:
            return SetpointVerdict.UNKNOWN_SAMPLE
        # A late set point is not flown, but it shows the planner is alive: on a loaded machine
        # the vehicle brakes (its last set point expires) instead of being held for good.
        self._last_setpoint_s = now
        if now - sent > self.settings.max_age_s:
            return SetpointVerdict.STALE
        self._flying_since_command = True
        return SetpointVerdict.APPLY

    def age(self, state_seq: int | None, now: float) -> float | None:
        sent = None if state_seq is None else self._published.get(state_seq)
        return None if sent is None else now - sent

    def clip(self, velocity: np.ndarray, position: np.ndarray | None) -> np.ndarray:
        env = self.settings.envelope
        if env is not None:
            return env.clip_velocity(velocity, position)
        return np.asarray(velocity, dtype=float).reshape(3)

    # commands and the watchdog

    def command(self) -> None:
        """The planner sent a command: it decides again (the watchdog stands down)."""
        self._flying_since_command = False
        self._held_at = None
        self._landed_by_guard = False

    def tick(self, now: float, armed: bool) -> WatchdogAction:
        """What the bridge must command now for a planner that fell silent."""
        if not armed or not self._flying_since_command or self._landed_by_guard:
            return WatchdogAction.NONE
        if self._held_at is None:
            if now - self._last_setpoint_s > self.settings.hold_after_s:
                self._held_at = now
                return WatchdogAction.HOLD
            return WatchdogAction.NONE
        if now - self._held_at > self.settings.land_after_s:
            self._landed_by_guard = True
            return WatchdogAction.LAND
        return WatchdogAction.NONE
