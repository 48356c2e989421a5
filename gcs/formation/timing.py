"""What the safety filter allows for of the timing it really flies with, from measured quantities.

The filter's braking paths (:mod:`gcs.formation.braking`) assume a set point is held until the
next one replaces it, and a believed position within a bound of the truth. Live, neither is a
constant: control steps come early or late (the planner shares saturated cores), set points
arrive with a jitter, and telemetry is sometimes old. :class:`TimingGuard` turns what it
measures at each step into what the filter allows for:

- **The hold.** The intervals between the recent steps (the last ``_WINDOW`` of them) give the
  shortest and the longest hold of a set point; the latency jitter widens both. The filter keeps
  its constraints for every hold in between (exactly: the braking path is ``F + g(h) u`` and ``g``
  grows with the hold ``h``). The window's longest and shortest intervals are allowed for with
  as much again of headroom beyond the period; with steps exactly one period apart both are the
  period (no change).
- **The error of a believed position.** The estimator predicts every vehicle to the step's time
  from its newest sample; predicting a vehicle whose acceleration is at most ``a`` over an age
  ``A`` errs by at most ``a A^2 / 2``, with ``a`` Eq. (8)'s bound for the speeds flown. The
  worst age of the last ``_AGE_WINDOW_S`` is used for every vehicle (one stall of a link makes
  all its vehicles old at once; a bound that flickers with each sample would make braking look
  infeasible from step to step). A set point that acts up to ``latency_jitter_s / 2`` earlier
  or later than modelled moves a path by at most ``b jitter v`` (``b`` the top of Eq. (8)'s step
  response, a set point change at most ``2 v``). The planner's own share of the latency, from
  the step's time to the set points going out (measured by the caller, :meth:`sent`: zero in
  fast time, tens of ms on loaded cores), is not in ``latency_s``: up to its worst recent value
  ``c`` later adds ``2 b c v`` and widens the holds by ``c``. All add to ``position_error_m``.
- **Degrading.** When what the timing adds exceeds ``_BUDGET`` of ``min_separation_m`` at full
  speed, or a step came later than the hold allowed for, the admissible speed is lowered until
  it fits (every bound above is proportional to the speed), at least to ``_SLOWEST`` of
  ``v_max``; it recovers by ``_RECOVERY`` of ``v_max`` per second. Each time the timing goes
  beyond what the filter covers (a hold longer than the longest allowed for, or the speed
  lowered), the step's report says so (``timing``: an event); an early step does not.

Units: s, m, m/s.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from gcs.formation.braking import BrakingModel
from gcs.formation.safety_settings import SafetySettings

__all__ = ["TimingGuard", "TimingPlan"]

_WINDOW = 100  # recent step intervals kept
_AGE_WINDOW_S = 3.0  # s: the worst telemetry age of this long is allowed for
_FLOWN_WINDOW_S = 1.5  # s: the speeds flown this long ago still bound the accelerations
_BUDGET = 0.5  # share of min_separation_m the timing may add per vehicle at full speed
_SLOWEST = 0.05  # share of v_max the admissible speed is never lowered below
_RECOVERY = 0.1  # share of v_max per second the admissible speed recovers by
_STEADY_AFTER_S = 2.0  # a longer interval follows a wait (a phase began): not a step's timing
# The longest hold allowed for, in periods. A step later than that is beyond what the filter
# covers (it slows the swarm, below) and does not widen the holds: a wider hold reaches
# further, so more neighbours' constraints, a slower step and a later next step (measured at
# 1000 vehicles: holds of 9 s and steps 4 s apart, from one 1.8 s wait).
_MAX_HOLD_PERIODS = 3.0
_QUANTUM = 0.25  # holds are rounded outwards to this share of the period (one model each)


@dataclass(frozen=True)
class TimingPlan:
    """What one step allows for: holds from ``hold_lo_s`` to ``hold_hi_s`` (s), each vehicle's
    position error bound ``errors_m`` ((N,) m), the admissible speed ``speed_mps`` (m/s;
    ``report_speed`` is it when below v_max, else inf) and ``note`` (why the timing went beyond
    what the filter covers at this step, else "")."""

    hold_lo_s: float
    hold_hi_s: float
    errors_m: np.ndarray
    speed_mps: float
    report_speed: float
    note: str


class TimingGuard:
    """Measures the steps' timing and the telemetry ages; plans each step's allowances."""

    def __init__(self, settings: SafetySettings, period_s: float, v_max: float,
                 model: BrakingModel) -> None:
        self.settings = settings
        self.period_s = float(period_s)
        self.v_max = float(v_max)
        self.accel_bound = model.accel_bound  # 1/s: per m/s of set point
        self.step_bound = model.step_response_bound  # per m/s of set point change
        self._intervals: deque[float] = deque(maxlen=_WINDOW)
        self._ages: deque[tuple[float, float]] = deque()  # (t, worst age at that step)
        self._flown: deque[tuple[float, float]] = deque()  # (t, top |u| sent at that step)
        self._sends: deque[float] = deque(maxlen=_WINDOW)  # s: step's time -> set points out
        self._last_t: float | None = None
        self._hold = (self.period_s, self.period_s)  # allowed for at the last step
        self._hold_jitter = settings.latency_jitter_s  # s: with this jitter
        self._speed = self.v_max
        self._degraded = False
        self._now = 0.0

    def _round_out(self, hold: float, up: bool) -> float:
        q = _QUANTUM * self.period_s
        k = (hold - self.period_s) / q
        k = math.ceil(k - 1e-9) if up else math.floor(k + 1e-9)
        return max(self.period_s + k * q, q)

    def step(self, now: float, n: int, ages: np.ndarray | None) -> TimingPlan:
        """The allowances for the step at ``now`` (s) of ``n`` vehicles with telemetry
        ``ages`` ((n,) s, NaN: unknown)."""
        s = self.settings
        # The planner's own share of the latency (measured: the step's time -> set points
        # out) comes on top of the configured jitter; the model takes the configured middle.
        send = max(self._sends, default=0.0)
        jitter = s.latency_jitter_s + send
        notes = []
        elapsed = None if self._last_t is None else now - self._last_t
        dt = 0.0 if elapsed is None or elapsed >= _STEADY_AFTER_S else max(elapsed, 0.0)
        over = 0.0
        if elapsed is not None and 0 < elapsed < _STEADY_AFTER_S:
            lo, hi = self._hold
            was = self._hold_jitter  # what the holds allowed for was planned with
            over = max(0.0, elapsed + was - hi)
            if over > 1e-9:
                # Only a hold longer than the longest allowed for is beyond what the filter
                # covers (it slows the swarm, below). An early step with a wide jitter (a hold
                # that may be shorter than the shortest) slows nothing and is not noted: at
                # 1000 vehicles it was a note every 5 s of the whole flight. The hold named is
                # the one it may really have with its jitter, not the interval alone.
                notes.append(f"a control step came {1e3 * elapsed:.0f} ms after the last: with "
                             f"{1e3 * was:.0f} ms of jitter its hold may be "
                             f"{1e3 * (elapsed + was):.0f} ms, longer than the {1e3 * hi:.0f} "
                             f"ms allowed for ({1e3 * lo:.0f}..{1e3 * hi:.0f} ms)")
            self._intervals.append(min(elapsed, _MAX_HOLD_PERIODS * self.period_s))
        self._last_t = now
        top = max(self._intervals, default=self.period_s)
        low = min(self._intervals, default=self.period_s)
        top = max(top, self.period_s)
        headroom = top - self.period_s
        hold_hi = min(self._round_out(top + headroom + jitter, up=True),
                      _MAX_HOLD_PERIODS * self.period_s)
        low = min(low, self.period_s)
        hold_lo = self._round_out(max(low - (self.period_s - low) - jitter,
                                      0.25 * self.period_s), up=False)
        self._hold = (hold_lo, hold_hi)
        self._hold_jitter = jitter
        # The worst recent telemetry age.
        worst = 0.0
        if ages is not None and len(ages):
            a = np.asarray(ages, dtype=float)
            a = a[np.isfinite(a)]
            worst = float(a.max()) if len(a) else 0.0
        self._ages.append((now, worst))
        while self._ages and self._ages[0][0] < now - _AGE_WINDOW_S:
            self._ages.popleft()
        age = max(w for _, w in self._ages)
        # Timing error per m/s of speed, m / (m/s).
        per_speed = (0.5 * self.accel_bound * age**2
                     + self.step_bound * (s.latency_jitter_s + 2.0 * send))
        budget = _BUDGET * s.min_separation_m
        target = self.v_max
        if per_speed * self.v_max > budget:
            target = budget / per_speed
        if over > 0:  # a step later than allowed for: slow down as its overrun would need
            target = min(target, budget / (self.step_bound * over))
        target = max(_SLOWEST * self.v_max, min(self.v_max, target))
        if target < self._speed - 1e-9:
            if not self._degraded or notes:
                notes.append(f"telemetry {1e3 * age:.0f} ms old, holds up to "
                             f"{1e3 * hold_hi:.0f} ms: admissible speed lowered to "
                             f"{target:.2f} m/s")
            self._speed = target
        else:
            self._speed = min(target, self._speed + _RECOVERY * self.v_max * dt)
        self._degraded = self._speed < self.v_max - 1e-9
        while self._flown and self._flown[0][0] < now - _FLOWN_WINDOW_S:
            self._flown.popleft()
        # The speeds flown lately bound the accelerations; the error is planned for the
        # speed the next step may allow (recovering), so that it does not grow from one step
        # to the next (a growing error would make braking look infeasible).
        ahead = self._speed + _RECOVERY * self.v_max * self.period_s if self._degraded else 0.0
        flown = max([self._speed, ahead, *(u for _, u in self._flown)])
        error = s.position_error_m + per_speed * min(flown, self.v_max)
        self._now = now
        return TimingPlan(hold_lo, hold_hi, np.full(n, error), self._speed,
                          self._speed if self._degraded else math.inf, "; ".join(notes))

    def sent(self, delay_s: float) -> None:
        """The last step's set points went out ``delay_s`` (s) after its time."""
        if math.isfinite(delay_s):
            self._sends.append(max(0.0, float(delay_s)))

    def flown(self, top_speed: float) -> None:
        """The fastest set point sent at this step, m/s."""
        self._flown.append((self._now, top_speed))
