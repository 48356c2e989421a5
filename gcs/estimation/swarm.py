"""Per-vehicle Kalman tracking between telemetry and the planner.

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
filterpy reference :class:`VehicleTrack` and the swarm front end :class:`SwarmEstimator`; the
settings and result types live in :mod:`gcs.estimation.settings`, the model maths shared by both
backends in :mod:`gcs.estimation.model`, and :mod:`gcs.estimation.batch` is the vectorized
backend applying the same rules to (N, 6) states and (N, 6, 6) covariances. Callers import all
of them from :mod:`gcs.estimation`.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import operator
from collections.abc import Sequence
from dataclasses import fields

import numpy as np
from filterpy.kalman import KalmanFilter

from gcs.estimation.batch import BatchTracks
from gcs.estimation.model import FilterModel, StampClock, as_time, as_vec3
from gcs.estimation.settings import (
    MAX_ABS_POSITION_M,
    MAX_ABS_VELOCITY_MPS,
    BatchResult,
    Estimate,
    EstimatorSettings,
    Rejection,
    SwarmPrediction,
    TrackState,
    TrackSummary,
    UpdateResult,
)
from links.base import VehicleTelemetry

__all__ = ["SwarmEstimator", "VehicleTrack"]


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
        z = as_vec3(position, MAX_ABS_POSITION_M)
        v = None if velocity is None else as_vec3(velocity, MAX_ABS_VELOCITY_MPS)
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
            self._tracks: _FilterpyTracks | BatchTracks = BatchTracks(self.settings)
        else:
            self._tracks = _FilterpyTracks(self.settings)
        self._rows: dict[str, int] = {}
        self._ids: list[str | None] = []  # row -> vehicle id (None: a free row)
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

    def ingest_all(self, samples: Sequence[VehicleTelemetry]) -> None:
        """:meth:`ingest` each of ``samples`` in order (one control step's telemetry)."""
        if not self.settings.enabled:
            for t in samples:
                self.ingest(t)
            return
        pending, get = self._pending, self._rows.get
        for t in samples:
            position = t.position
            if position is None:
                self.no_position += 1
                continue
            row = get(t.vehicle_id)
            if row is None:
                row = self._new_row(t.vehicle_id)
            pending.append((row, t.stamp_s, position, t.velocity, t.received_s))
            if len(pending) >= self._flush_at:
                self.flush()
                pending = self._pending

    def _new_row(self, vid: str) -> int:
        row = self._free.pop() if self._free else self._tracks.add()
        self._rows[vid] = row
        if row == len(self._ids):
            self._ids.append(vid)
        else:
            self._ids[row] = vid
        self._flush_at = 1024 + 8 * len(self._rows)
        return row

    def _ingest_raw(self, t: VehicleTelemetry) -> None:
        p = as_vec3(t.position, MAX_ABS_POSITION_M)
        v = None if t.velocity is None else as_vec3(t.velocity, MAX_ABS_VELOCITY_MPS)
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
        elif not any(map(operator.is_, velocities, itertools.repeat(None))):
            has_v, vel = np.ones(m, dtype=bool), _vectors(velocities)  # every one has it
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
        if not self._ids:
            return []
        # Whole-array work over the rows, then Python only for the ended ones (free rows are
        # empty tracks, never ended).
        stale = np.flatnonzero(self._tracks.stale(now_s))
        self._tracks.end(stale)
        ended = stale[self._tracks.states(stale) == int(TrackState.ENDED)]
        return sorted(vid for vid in map(self._ids.__getitem__, ended.tolist())
                      if vid is not None)

    def forget(self, vehicle_id: str) -> None:
        """Drop a vehicle's track (ended or not); its next sample starts a new one."""
        self._raw.pop(vehicle_id, None)
        self._raw_ended.discard(vehicle_id)
        self.flush()
        row = self._rows.pop(vehicle_id, None)
        if row is not None:
            self._tracks.reset_row(row)
            self._ids[row] = None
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
