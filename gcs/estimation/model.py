"""The estimator's model maths, shared by both backends (see :mod:`gcs.estimation.swarm`).

:class:`FilterModel` derives the kinematic filter's matrices from the settings, :func:`as_vec3`
and :func:`as_time` screen a sample's numbers, and :class:`StampClock` maps a vehicle's stamps to
the caller's clock. Pure: nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from gcs.estimation.settings import MAX_ABS_STAMP_S, EstimatorSettings

__all__ = ["FilterModel", "StampClock", "as_time", "as_vec3"]


@dataclass(frozen=True, eq=False)
class FilterModel:
    """Matrices both backends derive from the settings: transition F(dt) and process noise Q(dt)
    of the white-noise kinematic model, measurement H and R, initial P, gate thresholds.

    State order is by derivative, ``[x y z vx vy vz (ax ay az)]``. With ``order`` = 2 (cv) or 3
    (ca), ``F = I + sum_k dt^k / k! S_k`` (S_k shifts by k derivative blocks) and ``Q`` is
    ``Q_continuous_white_noise(order, dt, q, block_size=3, order_by_dim=False)`` in closed form:
    block (i, j) = q dt^(2m-i-j+1) / ((m-i)! (m-j)! (2m-i-j+1)) I3, m = order - 1.
    """

    settings: EstimatorSettings
    order: int = field(init=False)
    n: int = field(init=False)
    shifts: tuple[np.ndarray, ...] = field(init=False)
    q_terms: tuple[tuple[int, float, np.ndarray], ...] = field(init=False)
    h: dict[int, np.ndarray] = field(init=False)
    r: dict[int, np.ndarray] = field(init=False)
    gate: dict[int, float] = field(init=False)
    p0: dict[int, np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        s = self.settings
        order = 2 if s.model == "cv" else 3
        n, m = 3 * order, order - 1
        i3 = np.eye(3)

        def block(i: int, j: int) -> np.ndarray:
            out = np.zeros((n, n))
            out[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = i3
            return out

        shifts = tuple(sum(block(i, i + k) for i in range(order - k)) / math.factorial(k)
                       for k in range(1, order))
        terms: dict[tuple[int, float], np.ndarray] = {}
        for i in range(order):
            for j in range(order):
                p = 2 * m - i - j + 1
                c = s.accel_spectral_density / (math.factorial(m - i) * math.factorial(m - j) * p)
                terms[(p, c)] = terms.get((p, c), np.zeros((n, n))) + block(i, j)
        h3 = np.zeros((3, n))
        h3[:, :3] = i3
        h6 = np.zeros((6, n))
        h6[:, :6] = np.eye(6)
        sp2, sv2 = s.position_sigma_m**2, s.velocity_sigma_mps**2
        tail = [s.initial_accel_sigma_mps2**2] * 3 * (order - 2)
        put = object.__setattr__
        put(self, "order", order)
        put(self, "n", n)
        put(self, "shifts", shifts)
        put(self, "q_terms", tuple((p, c, mat) for (p, c), mat in sorted(terms.items())))
        put(self, "h", {3: h3, 6: h6})
        put(self, "r", {3: np.eye(3) * sp2, 6: np.diag([sp2] * 3 + [sv2] * 3)})
        put(self, "gate", {k: float(chi2.ppf(s.gate_probability, k)) for k in (3, 6)})
        put(self, "p0", {3: np.diag([sp2] * 3 + [s.initial_velocity_sigma_mps**2] * 3 + tail),
                         6: np.diag([sp2] * 3 + [sv2] * 3 + tail)})

    def transition(self, dt: float) -> np.ndarray:
        """F(dt), (n, n)."""
        f = np.eye(self.n)
        for k, s in enumerate(self.shifts, start=1):
            f = f + dt**k * s
        return f

    def process_noise(self, dt: float) -> np.ndarray:
        """Q(dt), (n, n), m^2 and (m/s)^2."""
        q = np.zeros((self.n, self.n))
        for p, c, mat in self.q_terms:
            q = q + (c * dt**p) * mat
        return q

    def initial_state(self, position: np.ndarray, velocity: np.ndarray | None) -> np.ndarray:
        """x (n,) of a (re)started track: the measured position, measured velocity or 0."""
        x = np.zeros(self.n)
        x[:3] = position
        if velocity is not None:
            x[3:6] = velocity
        return x


def as_vec3(value: object, limit: float) -> np.ndarray | None:
    """``value`` as a finite float (3,) vector with every |component| <= limit, else None."""
    try:
        v = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return None
    if not (np.isfinite(v).all() and np.abs(v).max() <= limit):
        return None
    return v


def as_time(value: object) -> float | None:
    """``value`` as a finite time in seconds within the sane range, else None."""
    try:
        t = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return t if math.isfinite(t) and abs(t) <= MAX_ABS_STAMP_S else None


class StampClock:
    """Maps a vehicle's stamps to the caller's clock: ``local = stamp + offset``.

    ``"local"`` stamps already are on the caller's clock (offset 0). ``"vehicle"`` stamps are on
    the vehicle's own clock: the offset is the running minimum of (arrival - stamp) over a window
    (the fastest delivery, tracking drift), minus the known latency floor ``link_latency_s``.
    """

    def __init__(self, settings: EstimatorSettings) -> None:
        self._vehicle = settings.stamp_clock == "vehicle"
        self._latency = settings.link_latency_s
        self._window = settings.clock_window_s
        self._cur_min = self._prev_min = self._cur_start = math.nan
        # How early a sample may seem before it counts as FUTURE. On a vehicle clock a sample
        # delivered faster than the fastest so far seems early by up to the jitter (<= max age):
        # it is genuine and lowers the offset; only a jump beyond that is a corrupt stamp.
        self.future_limit_s = settings.future_tolerance_s + (
            settings.max_age_s if self._vehicle else 0.0)

    @property
    def offset_s(self) -> float:
        if not self._vehicle or math.isnan(self._cur_min):
            return 0.0
        return min(self._prev_min, self._cur_min) - self._latency

    def latency_of(self, stamp_s: float, received_s: float) -> float:
        """Estimated delivery latency of a sample, s (``link_latency_s`` before the first one)."""
        if self._vehicle and math.isnan(self._cur_min):
            return self._latency
        return received_s - (stamp_s + self.offset_s)

    def observe(self, stamp_s: float, received_s: float) -> None:
        if not self._vehicle:
            return
        d = received_s - stamp_s
        if math.isnan(self._cur_start):
            self._cur_min = self._prev_min = d
            self._cur_start = received_s
        elif received_s - self._cur_start >= self._window:
            self._prev_min, self._cur_min, self._cur_start = self._cur_min, d, received_s
        else:
            self._cur_min = min(self._cur_min, d)
