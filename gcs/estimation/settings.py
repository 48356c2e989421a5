"""The estimator's settings and result types, shared by both backends (:mod:`gcs.estimation.swarm`).

:class:`EstimatorSettings` is the mission file's ``estimator:`` section, validated on
construction; :class:`Rejection` and :class:`TrackState` are the codes both backends report;
:class:`UpdateResult`, :class:`BatchResult`, :class:`Estimate`, :class:`TrackSummary` and
:class:`SwarmPrediction` are what the estimator hands back. Frames and units: world ENU, m, m/s, s.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "MAX_ABS_POSITION_M",
    "MAX_ABS_STAMP_S",
    "MAX_ABS_VELOCITY_MPS",
    "BatchResult",
    "Estimate",
    "EstimatorSettings",
    "Rejection",
    "SwarmPrediction",
    "TrackState",
    "TrackSummary",
    "UpdateResult",
]

# Positions beyond 1000 km, velocities beyond 1 km/s or stamps beyond ~30,000 years are corrupt
# data, and letting them in would overflow the covariance.
MAX_ABS_POSITION_M = 1e6
MAX_ABS_VELOCITY_MPS = 1e3
MAX_ABS_STAMP_S = 1e12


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
