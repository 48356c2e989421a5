"""Per-vehicle Kalman tracking between telemetry and the planner (issue 5).

Positions reach the planner late, noisy, sometimes twice and sometimes not at all. A track per
vehicle filters them with a linear Kalman filter (``filterpy.kalman.KalmanFilter``) on a
kinematic model in the planning frame (world ENU; m, m/s, s):

- state ``[x y z vx vy vz]`` (constant velocity, the default) or ``[x y z vx vy vz ax ay az]``
  (constant acceleration); process noise from a continuous white-noise model of the highest
  derivative with spectral density ``q`` (filterpy's ``Q_continuous_white_noise``, Bar-Shalom
  ch. 6); dt from the samples' own stamps (the vehicle's clock, never the arrival time);
- measurement: position, plus velocity when the vehicle reports it;
- rejected without touching the state (x, P, last stamp, clock map): non-finite or malformed
  samples, a duplicate stamp, a stamp older than the last accepted one (out of order; stale beyond
  ``stale_tolerance_s``), a sample that arrived more than ``max_age_s`` after its stamp (stale), a
  stamp in the future (a corrupt stamp must not lock the stream out), and outliers: normalized
  innovation squared above the chi-square quantile of ``gate_probability``. On the
  ``max_consecutive_rejections``-th outlier in a row the track re-initializes on that sample, so
  a vehicle that genuinely moved (a jump of its position source) is re-acquired;
- a track that had no accepted sample for ``timeout_s`` ends and then rejects every sample (the
  supervisor treats the vehicle as lost and may :meth:`SwarmEstimator.forget` it);
- prediction to the planner's step time on the caller's clock, plus the vehicle's dead time and
  an optional lead, without changing the filter.

Pure: the caller passes every time in; nothing here reads a clock. This module holds the
settings, the model maths shared by both backends, the filterpy reference :class:`VehicleTrack`
and the swarm front end :class:`SwarmEstimator`; :mod:`gcs.estimator_batch` is the vectorized
backend applying the same rules to (N, 6) states and (N, 6, 6) covariances.
"""

from __future__ import annotations

import contextlib
import enum
import itertools
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from links.base import VehicleTelemetry

__all__ = [
    "BatchResult",
    "Estimate",
    "EstimatorSettings",
    "FilterModel",
    "Rejection",
    "SwarmEstimator",
    "SwarmPrediction",
    "TrackState",
    "TrackSummary",
    "UpdateResult",
    "VehicleTrack",
]

# Positions beyond 1000 km, velocities beyond 1 km/s or stamps beyond ~30,000 years are corrupt
# data, and letting them in would overflow the covariance.
_MAX_ABS_POSITION_M = 1e6
_MAX_ABS_VELOCITY_MPS = 1e3
_MAX_ABS_STAMP_S = 1e12


class Rejection(enum.IntEnum):
    """Why a sample was not fused (the integer codes are the batch backend's)."""

    NON_FINITE = 1  # NaN/inf, malformed, or absurdly large numbers
    ENDED = 2  # the track has ended (timed out)
    DUPLICATE = 3  # same stamp as the last accepted sample (within duplicate_tolerance_s)
    OUT_OF_ORDER = 4  # older than the last accepted sample by less than stale_tolerance_s
    STALE = 5  # older than the last accepted by more than stale_tolerance_s, or arrived too late
    FUTURE = 6  # stamped after its own arrival by more than the tolerance (a corrupt stamp)
    OUTLIER = 7  # innovation outside the chi-square gate


class TrackState(enum.IntEnum):
    EMPTY = 0  # no sample accepted yet
    TRACKING = 1
    ENDED = 2


@dataclass(frozen=True)
class EstimatorSettings:
    """Estimator settings (the mission file's ``estimator:`` section maps onto these fields).

    Defaults suit Crazyflie-class vehicles at up to ~1 m/s, position noise about 1 cm, 20-100 Hz
    telemetry. Units are in the field names; docs/estimator.md explains each choice.
    """

    enabled: bool = True  # False: pass the latest delivered raw positions through (to compare)
    backend: str = "batch"  # "batch" (numpy, any N) or "filterpy" (reference, small N)
    model: str = "cv"  # "cv" constant velocity, "ca" constant acceleration
    accel_spectral_density: float = 0.1  # q, m^2/s^3 (cv; for "ca" it is the jerk's, m^2/s^5)
    position_sigma_m: float = 0.01  # measurement noise, per axis
    velocity_sigma_mps: float = 0.05  # measurement noise of reported velocity, per axis
    initial_velocity_sigma_mps: float = 1.0  # prior on velocity when none is reported
    initial_accel_sigma_mps2: float = 2.0  # prior on acceleration ("ca" only)
    gate_probability: float = 0.9999  # chi-square gate on the innovation (3 or 6 dof)
    max_consecutive_rejections: int = 5  # this many outliers in a row re-initialize the track
    duplicate_tolerance_s: float = 1e-6  # stamps closer than this are the same sample
    stale_tolerance_s: float = 0.1  # older than the last accepted by more: STALE, else OUT_OF_ORDER
    max_age_s: float = 0.5  # arrived later than this after its stamp: STALE
    future_tolerance_s: float = 0.05  # stamped after its arrival by more: FUTURE (+ max age on
    #                                   vehicle clocks, whose offset is learnt from the samples)
    timeout_s: float = 1.0  # no accepted sample for this long: the track ends
    dead_time_s: float = 0.04  # vehicle dead time added to every prediction (Eq. (8) theta)
    lead_s: float = 0.0  # extra prediction lead, s
    stamp_clock: str = "vehicle"  # "vehicle": stamps on the vehicle's clock; "local": the caller's
    link_latency_s: float = 0.0  # "vehicle" clocks: the one-way latency floor the offset hides
    clock_window_s: float = 10.0  # "vehicle" clocks: window of the offset's running minimum

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"estimator.enabled: expected true or false, got {self.enabled!r}")
        choices = {"backend": ("batch", "filterpy"), "model": ("cv", "ca"),
                   "stamp_clock": ("vehicle", "local")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"estimator.{name}: expected one of {allowed}, "
                                 f"got {getattr(self, name)!r}")
        positive = ("accel_spectral_density", "position_sigma_m", "velocity_sigma_mps",
                    "initial_velocity_sigma_mps", "initial_accel_sigma_mps2", "timeout_s",
                    "clock_window_s")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in choices or f.name == "enabled":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value
            ):
                raise ValueError(f"estimator.{f.name}: expected a finite number, got {value!r}")
            if f.name in positive and value <= 0:
                raise ValueError(f"estimator.{f.name}: expected > 0, got {value!r}")
            if value < 0:
                raise ValueError(f"estimator.{f.name}: expected >= 0, got {value!r}")
        if self.model == "ca" and self.backend != "filterpy":
            raise ValueError("estimator.model: 'ca' (constant acceleration) needs backend "
                             "'filterpy'; the batch backend is constant velocity only")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"estimator.gate_probability: expected in (0, 1), "
                             f"got {self.gate_probability!r}")
        if int(self.max_consecutive_rejections) != self.max_consecutive_rejections or (
            self.max_consecutive_rejections < 1
        ):
            raise ValueError("estimator.max_consecutive_rejections: expected an integer >= 1, "
                             f"got {self.max_consecutive_rejections!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, object], where: str = "estimator"
                     ) -> EstimatorSettings:
        """Settings from a mission file's section; unknown keys raise ValueError naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {unknown}; expected some of "
                             f"{sorted(known)}")
        return cls(**data)  # type: ignore[arg-type]

    @property
    def horizon_s(self) -> float:
        """How far past the caller's time a prediction looks by default: dead time + lead, s."""
        return self.dead_time_s + self.lead_s


@dataclass(frozen=True)
class UpdateResult:
    """What one sample did. ``nis`` is the normalized innovation squared (squared Mahalanobis
    distance) when the gate was evaluated, else NaN."""

    accepted: bool
    reason: Rejection | None = None
    nis: float = math.nan
    started: bool = False  # the sample (re)started the track from scratch
    reacquired: bool = False  # ... because it was the K-th outlier in a row


@dataclass(frozen=True)
class BatchResult:
    """Results of M samples as arrays: ``reason`` 0 where accepted, else a :class:`Rejection`."""

    accepted: np.ndarray  # (M,) bool
    reason: np.ndarray  # (M,) int
    nis: np.ndarray  # (M,) float, NaN where the gate was not evaluated
    started: np.ndarray  # (M,) bool
    reacquired: np.ndarray  # (M,) bool

    def __len__(self) -> int:
        return int(self.accepted.shape[0])

    def __getitem__(self, i: int) -> UpdateResult:
        code = int(self.reason[i])
        return UpdateResult(bool(self.accepted[i]), Rejection(code) if code else None,
                            float(self.nis[i]), bool(self.started[i]), bool(self.reacquired[i]))

    @classmethod
    def of(cls, results: Sequence[UpdateResult]) -> BatchResult:
        return cls(np.array([r.accepted for r in results], dtype=bool),
                   np.array([int(r.reason or 0) for r in results], dtype=np.int64),
                   np.array([r.nis for r in results], dtype=float),
                   np.array([r.started for r in results], dtype=bool),
                   np.array([r.reacquired for r in results], dtype=bool))


@dataclass(frozen=True)
class Estimate:
    """A track's state (n,) ``[x y z vx vy vz (ax ay az)]`` (m, m/s, m/s^2, world ENU) and its
    covariance (n, n), predicted to ``stamp_s`` (the vehicle's clock, s)."""

    stamp_s: float
    state: np.ndarray
    covariance: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """(3,) m, world ENU."""
        return self.state[:3]

    @property
    def velocity(self) -> np.ndarray:
        """(3,) m/s, world ENU."""
        return self.state[3:6]


@dataclass(frozen=True)
class TrackSummary:
    """A snapshot of one track: state x (n,) and covariance P (n, n) at ``last_stamp_s`` (the
    vehicle's clock); ``clock_offset_s`` maps it to the caller's: local = stamp + offset."""

    vehicle_id: str
    state: TrackState
    last_stamp_s: float
    x: np.ndarray
    P: np.ndarray
    accepted: int
    rejected: dict[Rejection, int]
    consecutive_outliers: int
    clock_offset_s: float


@dataclass(frozen=True)
class SwarmPrediction:
    """Every requested vehicle predicted to one time. Rows of unknown, empty or ended tracks are
    NaN and ``valid`` is False there. positions (N, 3) m, velocities (N, 3) m/s, world ENU;
    covariances (N, n, n) or None."""

    positions: np.ndarray
    velocities: np.ndarray
    covariances: np.ndarray | None
    valid: np.ndarray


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
    return t if math.isfinite(t) and abs(t) <= _MAX_ABS_STAMP_S else None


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


class VehicleTrack:
    """One vehicle's filter, on ``filterpy.kalman.KalmanFilter`` (the reference backend)."""

    def __init__(self, settings: EstimatorSettings | None = None, vehicle_id: str = "",
                 model: FilterModel | None = None) -> None:
        self.settings = settings or EstimatorSettings()
        self.vehicle_id = vehicle_id
        self.model = model or FilterModel(self.settings)
        self._kf = KalmanFilter(dim_x=self.model.n, dim_z=3)
        self._kf.H, self._kf.R = self.model.h[3], self.model.r[3]
        self.clock = StampClock(self.settings)
        self.state = TrackState.EMPTY
        self.last_stamp_s = math.nan
        self.consecutive_outliers = 0
        self.accepted = 0
        self.rejected = dict.fromkeys(Rejection, 0)

    @property
    def x(self) -> np.ndarray:
        """State (n,) at ``last_stamp_s``: position m, velocity m/s (, acceleration m/s^2)."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance (n, n) of :attr:`x`."""
        return self._kf.P.copy()

    def update(self, stamp_s: float, position: object, velocity: object = None,
               received_s: float | None = None) -> UpdateResult:
        """Fuse one sample: ``stamp_s`` on the vehicle's clock (s), ``position`` (3,) m ENU,
        optional ``velocity`` (3,) m/s ENU, optional arrival time ``received_s`` (caller's clock,
        s; without it the age and future checks are skipped)."""
        s = self.settings
        stamp = as_time(stamp_s)
        z = as_vec3(position, _MAX_ABS_POSITION_M)
        v = None if velocity is None else as_vec3(velocity, _MAX_ABS_VELOCITY_MPS)
        recv = None if received_s is None else as_time(received_s)
        if (stamp is None or z is None or (velocity is not None and v is None)
                or (received_s is not None and recv is None)):
            return self._reject(Rejection.NON_FINITE)
        if self.state is TrackState.ENDED:
            return self._reject(Rejection.ENDED)
        tracking = self.state is TrackState.TRACKING
        if tracking:
            ds = stamp - self.last_stamp_s
            if abs(ds) <= s.duplicate_tolerance_s:
                return self._reject(Rejection.DUPLICATE)
            if ds < 0:
                return self._reject(Rejection.STALE if -ds > s.stale_tolerance_s
                                    else Rejection.OUT_OF_ORDER)
        if recv is not None:
            latency = self.clock.latency_of(stamp, recv)
            if latency < -self.clock.future_limit_s:
                return self._reject(Rejection.FUTURE)
            if latency > s.max_age_s:
                return self._reject(Rejection.STALE)
        if tracking and ds > s.timeout_s:  # silent by its own clock for longer than the timeout
            self.state = TrackState.ENDED
            return self._reject(Rejection.ENDED)
        if not tracking:
            self._start(stamp, z, v, recv)
            return UpdateResult(True, started=True)

        dim = 3 if v is None else 6
        zc = (z if v is None else np.concatenate([z, v]))[:, None]
        h, r = self.model.h[dim], self.model.r[dim]
        x_prior, p_prior = self._kf.get_prediction(F=self.model.transition(ds),
                                                   Q=self.model.process_noise(ds))
        y = zc - h @ x_prior
        nis = float((y.T @ np.linalg.inv(h @ (p_prior @ h.T) + r) @ y).item())
        if not nis <= self.model.gate[dim]:  # NaN fails the gate too
            self.consecutive_outliers += 1
            if self.consecutive_outliers >= s.max_consecutive_rejections:
                self._start(stamp, z, v, recv)
                return UpdateResult(True, nis=nis, started=True, reacquired=True)
            self.rejected[Rejection.OUTLIER] += 1
            return UpdateResult(False, Rejection.OUTLIER, nis)
        kf = self._kf
        kf.x, kf.P = x_prior, p_prior
        kf.x_prior, kf.P_prior = x_prior.copy(), p_prior.copy()
        kf.update(zc, R=r, H=h)
        self._accept(stamp, recv)
        return UpdateResult(True, nis=nis)

    def _start(self, stamp: float, z: np.ndarray, v: np.ndarray | None,
               recv: float | None) -> None:
        self._kf.x = self.model.initial_state(z, v)[:, None]
        self._kf.P = self.model.p0[3 if v is None else 6].copy()
        self.state = TrackState.TRACKING
        self._accept(stamp, recv)

    def _accept(self, stamp: float, recv: float | None) -> None:
        self.last_stamp_s = stamp
        self.consecutive_outliers = 0
        self.accepted += 1
        if recv is not None:
            self.clock.observe(stamp, recv)

    def _reject(self, reason: Rejection) -> UpdateResult:
        self.rejected[reason] += 1
        return UpdateResult(False, reason)

    def predict_at(self, stamp_s: float) -> Estimate | None:
        """The state predicted to ``stamp_s`` on the vehicle's clock, without changing the filter
        (a time before the last accepted stamp gives the state at that stamp). None before the
        first sample."""
        if self.state is TrackState.EMPTY:
            return None
        dt = max(0.0, float(stamp_s) - self.last_stamp_s)
        x, p = self._kf.get_prediction(F=self.model.transition(dt),
                                       Q=self.model.process_noise(dt))
        return Estimate(self.last_stamp_s + dt, x[:, 0].copy(), p)

    def predict_to(self, t_s: float, horizon_s: float | None = None) -> Estimate | None:
        """The state at the caller's time ``t_s`` plus ``horizon_s`` (default dead time + lead),
        which compensates the link latency (the last sample is older than ``t_s``) and the
        vehicle's dead time. Does not change the filter."""
        h = self.settings.horizon_s if horizon_s is None else horizon_s
        return self.predict_at(t_s - self.clock.offset_s + h)

    def age_s(self, now_s: float) -> float:
        """Time since the newest accepted sample's stamp, on the caller's clock, s (inf if none)."""
        if self.state is TrackState.EMPTY:
            return math.inf
        return now_s - (self.last_stamp_s + self.clock.offset_s)

    def is_stale(self, now_s: float) -> bool:
        """Ended, or no accepted sample for longer than ``timeout_s`` at ``now_s``."""
        return self.state is TrackState.ENDED or (
            self.state is TrackState.TRACKING and self.age_s(now_s) > self.settings.timeout_s)

    def end(self) -> None:
        """Mark the track ended: it serves no estimate and rejects every further sample."""
        if self.state is TrackState.TRACKING:
            self.state = TrackState.ENDED

    def summary(self) -> TrackSummary:
        return TrackSummary(self.vehicle_id, self.state, self.last_stamp_s, self.x, self.P,
                            self.accepted, dict(self.rejected), self.consecutive_outliers,
                            self.clock.offset_s)


class _FilterpyTracks:
    """The filterpy reference behind the row interface of ``BatchTracks``."""

    def __init__(self, settings: EstimatorSettings) -> None:
        self.settings = settings
        self.model = FilterModel(settings)
        self.tracks: list[VehicleTrack] = []

    def add(self) -> int:
        self.tracks.append(VehicleTrack(self.settings, model=self.model))
        return len(self.tracks) - 1

    def reset_row(self, row: int) -> None:
        self.tracks[row] = VehicleTrack(self.settings, model=self.model)

    def end(self, rows: np.ndarray) -> None:
        for row in rows:
            self.tracks[row].end()

    def states(self, rows: np.ndarray) -> np.ndarray:
        return np.array([int(self.tracks[r].state) for r in rows], dtype=np.int8)

    def stale(self, now_s: float) -> np.ndarray:
        return np.array([t.is_stale(now_s) for t in self.tracks], dtype=bool)

    def update(self, rows: np.ndarray, stamps: np.ndarray, positions: np.ndarray,
               velocities: np.ndarray | None, has_velocity: np.ndarray, received: np.ndarray,
               has_received: np.ndarray) -> BatchResult:
        return BatchResult.of([
            self.tracks[row].update(stamps[i], positions[i],
                                    velocities[i] if has_velocity[i] else None,
                                    received[i] if has_received[i] else None)
            for i, row in enumerate(rows)])

    def predict_to(self, rows: np.ndarray, t_s: float, horizon_s: float | None,
                   covariance: bool) -> tuple[np.ndarray, np.ndarray | None]:
        n = self.model.n
        x = np.full((len(rows), n), math.nan)
        p = np.full((len(rows), n, n), math.nan) if covariance else None
        for i, row in enumerate(rows):
            est = self.tracks[row].predict_to(t_s, horizon_s)
            if est is not None:
                x[i] = est.state
                if p is not None:
                    p[i] = est.covariance
        return x, p

    def summary(self, row: int, vehicle_id: str) -> TrackSummary:
        s = self.tracks[row].summary()
        return TrackSummary(vehicle_id, *(getattr(s, f.name) for f in fields(s)[1:]))


class SwarmEstimator:
    """Tracks for a whole swarm, keyed by vehicle id.

    :meth:`ingest` queues a telemetry snapshot (cheap: call it per message); queued samples are
    fused in arrival order by :meth:`flush`, which :meth:`estimate`, :meth:`predict`,
    :meth:`ended` and :attr:`tracks` run first, and which runs by itself when the queue passes a
    bound. With ``enabled=False`` the newest delivered position of each vehicle passes through
    unfiltered (what a planner without the filter would use), velocity as reported or zero.
    """

    def __init__(self, settings: EstimatorSettings | None = None) -> None:
        self.settings = settings or EstimatorSettings()
        if self.settings.backend == "batch":
            from gcs.estimator_batch import BatchTracks  # it imports this module: import late

            self._tracks: _FilterpyTracks | BatchTracks = BatchTracks(self.settings)
        else:
            self._tracks = _FilterpyTracks(self.settings)
        self._rows: dict[str, int] = {}
        self._free: list[int] = []
        self._pending: list[tuple[int, object, object, object, object]] = []
        self._flush_at = 1024
        self._raw: dict[str, tuple[np.ndarray, np.ndarray | None, float]] = {}
        self._raw_ended: set[str] = set()
        self.no_position = 0  # snapshots without a position (ignored)
        self.malformed = 0  # raw mode: snapshots with unusable numbers (ignored)

    def ingest(self, telemetry: VehicleTelemetry) -> None:
        """Queue one snapshot: its stamp, position, velocity and arrival time."""
        position = telemetry.position
        if position is None:
            self.no_position += 1
        elif not self.settings.enabled:
            self._ingest_raw(telemetry)
        else:  # the per-message path: kept to a dict lookup and an append
            row = self._rows.get(telemetry.vehicle_id)
            if row is None:
                row = self._new_row(telemetry.vehicle_id)
            self._pending.append((row, telemetry.stamp_s, position, telemetry.velocity,
                                  telemetry.received_s))
            if len(self._pending) >= self._flush_at:
                self.flush()

    def _new_row(self, vid: str) -> int:
        row = self._free.pop() if self._free else self._tracks.add()
        self._rows[vid] = row
        self._flush_at = 1024 + 8 * len(self._rows)
        return row

    def _ingest_raw(self, t: VehicleTelemetry) -> None:
        p = as_vec3(t.position, _MAX_ABS_POSITION_M)
        v = None if t.velocity is None else as_vec3(t.velocity, _MAX_ABS_VELOCITY_MPS)
        received = as_time(t.received_s)
        if p is None or received is None or (t.velocity is not None and v is None):
            self.malformed += 1
        elif t.vehicle_id not in self._raw_ended:
            self._raw[t.vehicle_id] = (p, v, received)

    def flush(self) -> BatchResult:
        """Fuse every queued sample; the results come in ingest order."""
        pending, self._pending = self._pending, []
        m = len(pending)
        if m == 0:
            return BatchResult.of([])
        rows, stamps, positions, velocities, received = zip(*pending, strict=True)
        # Identity tests mapped in C (tuple.count would compare arrays with ==): the common
        # cases, no velocity and every arrival time, stay cheap.
        if all(map(operator.is_, velocities, itertools.repeat(None))):
            has_v, vel = np.zeros(m, dtype=bool), None
        else:
            has_v = np.array([v is not None for v in velocities], dtype=bool)
            vel = _vectors([(0.0, 0.0, 0.0) if v is None else v for v in velocities])
        if not any(map(operator.is_, received, itertools.repeat(None))):
            has_r, recv = np.ones(m, dtype=bool), _floats(received)
        else:
            has_r = np.array([t is not None for t in received], dtype=bool)
            recv = _floats([0.0 if t is None else t for t in received])
        return self._tracks.update(np.array(rows, dtype=np.intp), _floats(stamps),
                                   _vectors(positions), vel, has_v, recv, has_r)

    def update(self, vehicle_id: str, stamp_s: float, position: object, velocity: object = None,
               received_s: float | None = None) -> UpdateResult:
        """Fuse one sample now (after anything queued) and say what it did. Units as in
        :meth:`VehicleTrack.update`; raw mode reports whether the sample was usable."""
        if not self.settings.enabled:
            before = self.malformed
            self._ingest_raw(VehicleTelemetry(  # type: ignore[arg-type]
                vehicle_id, stamp_s, stamp_s if received_s is None else received_s, position,
                velocity))
            ok = self.malformed == before
            return UpdateResult(ok, None if ok else Rejection.NON_FINITE)
        self.flush()
        row = self._rows.get(vehicle_id)
        if row is None:
            row = self._new_row(vehicle_id)
        self._pending.append((row, stamp_s, position, velocity, received_s))
        return self.flush()[0]

    def predict(self, ids: Sequence[str], t_s: float, horizon_s: float | None = None,
                covariance: bool = False) -> SwarmPrediction:
        """Every vehicle of ``ids`` at the caller's time ``t_s`` plus ``horizon_s`` (default
        dead time + lead); see :class:`SwarmPrediction`. Raw mode ignores the horizon."""
        n = len(ids)
        if not self.settings.enabled:
            pos, vel = np.full((n, 3), math.nan), np.full((n, 3), math.nan)
            for i, vid in enumerate(ids):
                if (sample := self._raw.get(vid)) is not None:
                    pos[i] = sample[0]
                    vel[i] = 0.0 if sample[1] is None else sample[1]
            return SwarmPrediction(pos, vel, None, ~np.isnan(pos[:, 0]))
        self.flush()
        rows = np.array([self._rows.get(vid, -1) for vid in ids], dtype=np.intp)
        valid = rows >= 0
        valid[valid] = self._tracks.states(rows[valid]) == int(TrackState.TRACKING)
        dim = self._tracks.model.n
        x = np.full((n, dim), math.nan)
        p = np.full((n, dim, dim), math.nan) if covariance else None
        if valid.any():
            xv, pv = self._tracks.predict_to(rows[valid], t_s, horizon_s, covariance)
            x[valid] = xv
            if p is not None:
                p[valid] = pv
        return SwarmPrediction(x[:, :3], x[:, 3:6], p, valid)

    def estimate(self, ids: Sequence[str], t_s: float,
                 horizon_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) m and velocities (N, 3) m/s, world ENU, of ``ids`` predicted to the
        planner's step time ``t_s`` plus ``horizon_s`` (default dead time + lead). Rows of
        vehicles without a live track are NaN."""
        pred = self.predict(ids, t_s, horizon_s)
        return pred.positions, pred.velocities

    def ended(self, now_s: float) -> list[str]:
        """Ids of every ended track, first ending those without an accepted sample for
        ``timeout_s`` at ``now_s`` (caller's clock). The supervisor treats them as lost."""
        if not self.settings.enabled:
            for vid, (_, _, received) in list(self._raw.items()):
                if now_s - received > self.settings.timeout_s:
                    self._raw_ended.add(vid)
                    del self._raw[vid]
            return sorted(self._raw_ended)
        self.flush()
        ids = list(self._rows)
        rows = np.array([self._rows[i] for i in ids], dtype=np.intp)
        self._tracks.end(rows[self._tracks.stale(now_s)[rows]] if ids else rows)
        states = self._tracks.states(rows)
        return sorted(i for i, st in zip(ids, states, strict=True) if st == TrackState.ENDED)

    def forget(self, vehicle_id: str) -> None:
        """Drop a vehicle's track (ended or not); its next sample starts a new one."""
        self._raw.pop(vehicle_id, None)
        self._raw_ended.discard(vehicle_id)
        self.flush()
        row = self._rows.pop(vehicle_id, None)
        if row is not None:
            self._tracks.reset_row(row)
            self._free.append(row)

    @property
    def tracks(self) -> dict[str, TrackSummary]:
        """A snapshot of every track by vehicle id (raw mode: the latest samples, P NaN)."""
        if not self.settings.enabled:
            nan6 = np.full((6, 6), math.nan)
            return {vid: TrackSummary(vid, TrackState.TRACKING, math.nan,
                                      np.concatenate([p, np.zeros(3) if v is None else v]),
                                      nan6, 0, {}, 0, 0.0)
                    for vid, (p, v, _) in self._raw.items()}
        self.flush()
        return {vid: self._tracks.summary(row, vid) for vid, row in self._rows.items()}


def _floats(values: Sequence[object]) -> np.ndarray:
    """(M,) floats; what is not a number becomes NaN (and is then rejected as NON_FINITE)."""
    try:
        return np.asarray(values, dtype=float).reshape(len(values))
    except (TypeError, ValueError):
        return np.array([math.nan if (t := as_time(v)) is None else t for v in values]
                        ).reshape(len(values))


def _vectors(values: Sequence[object]) -> np.ndarray:
    """(M, 3) floats; what is not a 3-vector becomes a NaN row (then rejected as NON_FINITE)."""
    try:
        return np.asarray(values, dtype=float).reshape(len(values), 3)
    except (TypeError, ValueError):
        out = np.full((len(values), 3), math.nan)
        for i, v in enumerate(values):
            with contextlib.suppress(TypeError, ValueError):
                out[i] = np.asarray(v, dtype=float).reshape(3)
        return out
