"""Where each vehicle goes if it brakes: the Eq. (8) response to piecewise-constant set points.

Per axis, a vehicle's velocity answers a set point ``u`` as
``tau^2 V'' + 2 xi tau V' + V = K_p u(t - theta)`` (Eq. (8)), and position is the integral of
``V``. A set point computed now reaches the motors ``theta + latency`` later and is held there for
one control period ``Delta``; the ones sent in the periods before are still in the pipe until
then. The *braking path* of a vehicle is where it goes if, after the set point of this step, every
later set point is zero: it is affine in this step's set point ``u``,

    p(T_k) = F_k + g_k u        for check times T_k, k = 0..K-1 (s from now),

with ``F_k`` (N, K, 3) the path under ``u = 0`` (from the vehicle's position, velocity,
acceleration and pending set points) and ``g_k`` (K,) s, the same scalar for every vehicle and
axis (the model is linear, isotropic and the same for all). The check times are evenly spaced,
a whole fraction of the control period apart (so that a step's check times are the last step's,
shifted: what the last step checked is what this one finds), and the last one is the vehicle at
rest.

Between two check times a distance along the paths falls at most ``a_bound spacing^2 / 8`` per
vehicle below the straight line between its values at the two (the curvature of a path is its
acceleration), where ``a_bound`` is Eq. (8)'s bound on the acceleration under set points of at
most ``v_max`` (the L1 norm of its acceleration impulse response, 6.6 ``v_max`` per second for
the paper's values); after the last regular check time a path moves at most its *tail*
(:meth:`BrakingModel.margins`). The filter adds these to the distances it keeps, so that
checking the check times alone is enough.

Everything is exact for the model: a fine trace (2 ms) with exact zero-order-hold steps, split
exactly where a set point starts or ends. Units: m, m/s, m/s^2, s; world ENU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from gcs.formation.safety_settings import VehicleResponse

__all__ = ["BrakingModel"]

_MAX_CHECK_STEP_S = 0.05  # check times at most this far apart, s
_FINE_STEPS = 25  # fine trace steps per check step
_SETTLED_S = 8.0  # past this the model has decayed by exp(-30) (paper values): taken as at rest
_REACH_FACTOR = 1.01  # covers the trapezoid rule's error on |V| in the reach integrals


@dataclass(frozen=True)
class BrakingModel:
    """The braking-path coefficients for one control period and latency, up to ``horizon_s``
    (then one more check time: at rest)."""

    response: VehicleResponse
    period_s: float
    latency_s: float = 0.0
    horizon_s: float = 1.2
    # How long this step's set point is held before the next one replaces it, s (None: one
    # period). Only ``g`` depends on it: the filter takes the shortest and the longest hold it
    # allows for from two models (gcs.formation.safety).
    hold_s: float | None = None
    times: np.ndarray = field(init=False, repr=False)  # (K,) s; the last is inf (at rest)
    g: np.ndarray = field(init=False, repr=False)  # (K,) s: from this step's set point
    step_matrix: np.ndarray = field(init=False, repr=False)  # (3, 3 + M + 1) one period ahead
    # (3 + M, K): p(T_k) from [p, v, a, pending...]
    _coefficients: np.ndarray = field(init=False, repr=False)
    check_step_s: float = field(init=False, repr=False)  # s between regular check times
    accel_bound: float = field(init=False, repr=False)  # the top acceleration, 1/s x v_max
    # The top of the velocity's response to a unit step of the set point (also the top of a
    # position's response to a unit impulse of it): how far a set point acting dt s early or
    # late can move a path, per m/s of set point change and s of dt.
    step_response_bound: float = field(init=False, repr=False)
    _system: tuple = field(init=False, repr=False)  # (A, B, delay, pending) of Eq. (8)
    _tail: float = field(init=False, repr=False)  # the top reach after the horizon, per m/s

    def __post_init__(self) -> None:
        r = self.response
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ValueError(f"control period must be a positive number of s, got {self.period_s}")
        a = np.array([[0.0, 1.0, 0.0],
                      [0.0, 0.0, 1.0],
                      [0.0, -1.0 / r.tau_s**2, -2.0 * r.damping / r.tau_s]])
        b = np.array([0.0, 0.0, r.gain / r.tau_s**2])
        delay = r.dead_time_s + self.latency_s
        n_pending = math.ceil(delay / self.period_s - 1e-9) if delay > 0 else 0
        p = self.period_s

        def gamma(t: float) -> np.ndarray:
            return _unit_step(a, b, t)

        # Components: velocity, acceleration (initial states), the pending set points and this
        # step's (unit inputs on their intervals).
        pulses = [(delay - j * p, delay - (j - 1) * p) for j in range(1, n_pending + 1)]
        hold = p if self.hold_s is None else float(self.hold_s)
        if not (hold > 0 and math.isfinite(hold)):
            raise ValueError(f"hold must be a positive number of s, got {hold}")
        pulses.append((delay, delay + hold))
        per_period = math.ceil(p / _MAX_CHECK_STEP_S - 1e-9)
        check = p / per_period
        fine = check / _FINE_STEPS
        n_check = math.ceil(self.horizon_s / check - 1e-9)
        n_fine = max(round(_SETTLED_S / fine), (n_check + 1) * _FINE_STEPS)
        phi = expm(a * fine)
        gam = gamma(fine)
        inputs = np.zeros((n_fine, 3, len(pulses)))
        for c, (s0, s1) in enumerate(pulses):
            s0 = max(s0, 0.0)
            if s1 <= s0:
                continue
            k0, k1 = int(s0 // fine), math.ceil(s1 / fine - 1e-9)
            for k in range(k0, min(k1, n_fine)):
                lo, hi = max(s0, k * fine), min(s1, (k + 1) * fine)
                if hi - lo >= fine * (1 - 1e-9):
                    inputs[k, :, c] = gam
                elif hi > lo:  # the step where the input starts or ends: exactly its part
                    inputs[k, :, c] = expm(a * ((k + 1) * fine - hi)) @ gamma(hi - lo)
        x = np.zeros((3, 2 + len(pulses)))
        x[1, 0] = 1.0  # unit velocity
        x[2, 1] = 1.0  # unit acceleration
        trace = np.empty((n_fine + 1, 3, x.shape[1]))
        trace[0] = x
        for k in range(n_fine):
            x = phi @ x
            x[:, 2:] += inputs[k]
            trace[k + 1] = x
        idx = np.arange(1, n_check + 1) * _FINE_STEPS
        times = np.append(idx * fine, math.inf)
        pos = np.concatenate([trace[idx, 0, :], trace[-1:, 0, :]])  # (K, components)
        # Reach after the last regular check time, per unit of each component.
        speed = np.abs(trace[idx[-1]:, 1, :])
        tail = 0.5 * (speed[1:] + speed[:-1]).sum(axis=0) * fine * _REACH_FACTOR
        # Eq. (8)'s bounds on speed and acceleration under set points of at most 1 m/s: the L1
        # norms of the velocity and acceleration responses to a unit impulse.
        impulse = np.zeros(3)
        impulse[2] = r.gain / r.tau_s**2
        y, l1 = impulse, np.zeros(2)
        for _ in range(n_fine):
            l1 += np.abs(y[1:]) * fine
            y = phi @ y
        # [p, v, a, pending...] -> position; this step's set point -> g.
        coefficients = np.vstack([np.ones(len(times)), pos[:, 0], pos[:, 1],
                                  pos[:, 2:2 + n_pending].T])

        # One period ahead, the state [p, v, a] from [p, v, a, pending..., u].
        one = _ahead(a, b, delay, p, n_pending, p)
        for name, value in (("times", times), ("g", pos[:, -1].copy()), ("step_matrix", one),
                            ("_coefficients", coefficients), ("check_step_s", check),
                            ("accel_bound", float(l1[1] * _REACH_FACTOR)),
                            ("step_response_bound", float(l1[0] * _REACH_FACTOR)),
                            ("_system", (a, b, delay, n_pending)),
                            ("_tail", np.concatenate([[l1[0], l1[1]],
                                                      np.ones(len(pulses))]) @ tail)):
            object.__setattr__(self, name, value)

    @property
    def pending(self) -> int:
        """How many earlier set points are still in the pipe (M)."""
        return int(self._coefficients.shape[0]) - 3

    def free_paths(self, positions: np.ndarray, velocities: np.ndarray, accels: np.ndarray,
                   history: np.ndarray) -> np.ndarray:
        """``F``: each vehicle's braking path under a zero set point now, (N, K, 3) m.

        ``history`` (N, M, 3) m/s: the set points sent 1..M periods ago (newest first).
        """
        state = np.concatenate([positions[:, :, None], velocities[:, :, None],
                                accels[:, :, None], history.transpose(0, 2, 1)], axis=2)
        return np.ascontiguousarray((state @ self._coefficients).transpose(0, 2, 1))

    def margins(self, v_max: float) -> np.ndarray:
        """What a vehicle adds to a distance at each check time so that the distance holds
        between check times too, (K,) m, when no set point exceeds ``v_max`` (m/s).

        Between two check times a distance along two paths (or one path and a plane) is at
        least the smaller of its two values less ``a_bound dt^2 / 8`` per path: a function
        whose second derivative is bounded by ``a`` stays within ``a dt^2 / 8`` of its chord.
        After the last regular check time the path moves at most its tail, and that stretch is
        covered from its end (at rest) with the regular margin on top: the next step checks
        part of it regularly, and must find what it needs there."""
        out = np.full(len(self.times), self.accel_bound * v_max * self.check_step_s**2 / 8.0)
        out[-1] += self._tail * v_max
        return out

    def advance(self, positions: np.ndarray, velocities: np.ndarray, accels: np.ndarray,
                history: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The state [p, v, a] one period from now under ``command`` ((N, 3) m/s), (3, N, 3)."""
        parts = [positions, velocities, accels, *np.moveaxis(history, 1, 0), command]
        stacked = np.stack(parts)  # (3 + M + 1, N, 3)
        return np.einsum("sj,jnd->snd", self.step_matrix, stacked)

    def g_for_hold(self, hold_s: float) -> np.ndarray:
        """``g`` (K,) s were this step's set point held ``hold_s`` s (instead of ``hold_s`` of
        the model): exact, from Eq. (8)'s step response at each check time (a few ms, where
        building a model takes a fine trace)."""
        a, b, delay, _ = self._system
        gain = self.response.gain

        def step_position(t: float) -> float:  # position at t after a unit step at 0, m/(m/s)
            return float(_unit_step(a, b, t)[0])

        hold = float(hold_s)
        out = np.empty(len(self.times))
        for k, t in enumerate(self.times[:-1]):
            out[k] = step_position(t - delay) - step_position(t - delay - hold)
        out[-1] = gain * hold  # at rest: the whole pulse's displacement
        return out

    def advance_by(self, elapsed_s: float, positions: np.ndarray, velocities: np.ndarray,
                   accels: np.ndarray, history: np.ndarray, command: np.ndarray) -> np.ndarray:
        """As :meth:`advance`, ``elapsed_s`` from now instead of one period (the next step
        came early or late; ``command`` is held until the next set point replaces it, which
        acts ``elapsed_s`` plus the delay from now), (3, N, 3)."""
        a, b, delay, n_pending = self._system
        matrix = _ahead(a, b, delay, self.period_s, n_pending, float(elapsed_s))
        parts = [positions, velocities, accels, *np.moveaxis(history, 1, 0), command]
        return np.einsum("sj,jnd->snd", matrix, np.stack(parts))


def _ahead(a: np.ndarray, b: np.ndarray, delay: float, period: float, n_pending: int,
           t: float) -> np.ndarray:
    """The state [p, v, a] ``t`` s ahead from [p, v, a, pending..., u], (3, 3 + M + 1): the
    pending set points on their periods, this step's from the delay on (held past ``t``)."""
    def held(s0: float, s1: float) -> np.ndarray:
        lo, hi = max(s0, 0.0), min(s1, t)
        if hi <= lo:
            return np.zeros(3)
        return expm(a * (t - hi)) @ _unit_step(a, b, hi - lo)

    pulses = [(delay - j * period, delay - (j - 1) * period) for j in range(1, n_pending + 1)]
    pulses.append((delay, math.inf))
    out = np.zeros((3, 3 + n_pending + 1))
    out[:, :3] = expm(a * t)
    for c, (s0, s1) in enumerate(pulses):
        out[:, 3 + c] = held(s0, s1)
    return out


def _unit_step(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """The state [p, v, a] ``t`` s after a unit set point began, from rest, (3,) (zero for
    ``t`` <= 0): the input column of ``expm`` of the system augmented with its input."""
    if t <= 0:
        return np.zeros(3)
    aug = np.zeros((4, 4))
    aug[:3, :3] = a
    aug[:3, 3] = b
    return expm(aug * t)[:3, 3]
