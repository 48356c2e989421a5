"""The live path's timing in fast time: set points that arrive late, control steps that come late.

Live, a set point goes planner -> bus -> link -> UDP -> vehicle and arrives tens of ms after it
was computed; the planner shares saturated cores, so a control step sometimes comes late and the
vehicles hold the last set point longer than a period; telemetry reaches the planner with an age
that has a long tail. ``gcs simulate`` without :class:`LinkTiming` has none of this (the set point
acts at the next dynamics step, every step comes on time). With it:

- each set point reaches its vehicle ``setpoint_latency_s`` plus a uniform draw in
  ``[0, setpoint_jitter_s]`` after the step that computed it (per vehicle and set point);
- each control step comes a uniform draw in ``[0, step_jitter_s]`` late and, with probability
  ``step_late_probability``, a further uniform draw in ``[0, step_late_s]`` late (the vehicles
  hold their set points meanwhile);
- at each telemetry sample time, with probability ``telemetry_tail_probability``, the link
  stalls for a uniform draw in ``[0, telemetry_tail_s]``: every sample stamped during the stall
  arrives at its end, later than the mission's ``telemetry_faults`` say (the tail of the ages
  measured live, where one message carries a whole shard; the section's ``latency_s`` and
  ``latency_jitter_s`` make the body).

Every draw comes from one seeded generator, in a fixed order: a run is reproducible. Times are s.
:data:`MEASURED_250` is the timing measured flying 250 vehicles through the bus on 2 saturated
cores (issue 13): step period p50 100 ms, p99 123 ms, max 453 ms; telemetry age p50 32 ms,
p99 178 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MEASURED_250", "MEASURED_250_TELEMETRY", "LinkTiming", "TimingDraws"]


@dataclass(frozen=True)
class LinkTiming:
    """How late set points, control steps and telemetry come in fast time (module docstring)."""

    setpoint_latency_s: float = 0.0
    setpoint_jitter_s: float = 0.0
    step_jitter_s: float = 0.0
    step_late_probability: float = 0.0
    step_late_s: float = 0.0
    telemetry_tail_probability: float = 0.0
    telemetry_tail_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("setpoint_latency_s", "setpoint_jitter_s", "step_jitter_s", "step_late_s",
                     "telemetry_tail_s"):
            value = getattr(self, name)
            if not (0.0 <= value <= 5.0):
                raise ValueError(f"{name} must be within 0..5 s, got {value}")
        for name in ("step_late_probability", "telemetry_tail_probability"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be within 0..1, got {value}")

    @property
    def moves_setpoints(self) -> bool:
        """Set points do not act at the next dynamics step."""
        return self.setpoint_latency_s > 0 or self.setpoint_jitter_s > 0

    @property
    def moves_steps(self) -> bool:
        """Control steps do not come exactly on time."""
        return self.step_jitter_s > 0 or (self.step_late_probability > 0 and self.step_late_s > 0)


# What 250 vehicles through the bus measured (module docstring); the telemetry body goes in the
# mission's telemetry_faults (MEASURED_250_TELEMETRY), the rest here.
MEASURED_250 = LinkTiming(setpoint_latency_s=0.03, setpoint_jitter_s=0.05, step_jitter_s=0.02,
                          step_late_probability=0.01, step_late_s=0.35,
                          telemetry_tail_probability=0.01, telemetry_tail_s=0.25)
MEASURED_250_TELEMETRY = {"latency_s": 0.01, "latency_jitter_s": 0.03}


class TimingDraws:
    """The seeded draws of one run's :class:`LinkTiming`."""

    def __init__(self, timing: LinkTiming) -> None:
        self.timing = timing
        self.rng = np.random.default_rng([timing.seed, 13])
        self._stall_until = -np.inf  # s: the link's stall ends then

    def setpoint_delays(self, n: int) -> np.ndarray:
        """How long after its step each of ``n`` set points arrives, (n,) s."""
        t = self.timing
        return t.setpoint_latency_s + t.setpoint_jitter_s * self.rng.random(n)

    def step_delay(self) -> float:
        """How late the next control step comes, s."""
        t = self.timing
        jitter, late, extra = self.rng.random(3)
        delay = t.step_jitter_s * jitter
        if late < t.step_late_probability:
            delay += t.step_late_s * extra
        return float(delay)

    def telemetry_extra(self, stamp_s: float) -> float:
        """The stall's extra delay of the samples stamped ``stamp_s`` (s), s."""
        t = self.timing
        late, extra = self.rng.random(2)
        if stamp_s >= self._stall_until and late < t.telemetry_tail_probability:
            self._stall_until = stamp_s + t.telemetry_tail_s * float(extra)
        return max(0.0, self._stall_until - stamp_s)
