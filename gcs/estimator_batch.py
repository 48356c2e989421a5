"""The estimator's vectorized backend: N tracks as (N, n) states and (N, n, n) covariances.

The same filter as :class:`gcs.estimator.VehicleTrack` (same model, same rejection rules in the
same order, same Joseph-form update as ``filterpy.kalman.KalmanFilter``), but one call processes
M samples for many vehicles with a few stacked numpy operations instead of M Python objects.
Samples for the same vehicle within one call are taken in order: the call proceeds in rounds, the
k-th round holding each vehicle's k-th sample, so every round touches each row at most once.

Why it exists: filterpy costs tens of microseconds per sample, so N = 1000 vehicles at 50 Hz
would need more than one core (bench/bench_estimator.py measures both).
"""

from __future__ import annotations

import math

import numpy as np

from gcs.estimator import (
    _MAX_ABS_POSITION_M,
    _MAX_ABS_STAMP_S,
    _MAX_ABS_VELOCITY_MPS,
    BatchResult,
    EstimatorSettings,
    FilterModel,
    Rejection,
    TrackState,
    TrackSummary,
)

__all__ = ["BatchTracks"]

_EMPTY, _TRACKING, _ENDED = int(TrackState.EMPTY), int(TrackState.TRACKING), int(TrackState.ENDED)


def _rank_within_rows(rows: np.ndarray) -> np.ndarray:
    """For each entry, how many earlier entries have the same row (0 for the first)."""
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    first = np.ones(rows.shape[0], dtype=bool)
    first[1:] = sorted_rows[1:] != sorted_rows[:-1]
    group_start = np.maximum.accumulate(np.where(first, np.arange(rows.shape[0]), 0))
    rank = np.empty_like(rows)
    rank[order] = np.arange(rows.shape[0]) - group_start
    return rank


def _finite_within(values: np.ndarray, limit: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(values) & (np.abs(values) <= limit)
    return ok if ok.ndim == 1 else ok.all(axis=1)


class BatchTracks:
    """Rows of tracks in flat arrays. Public arrays (read them, do not write them):
    ``x`` (cap, n), ``P`` (cap, n, n), ``status`` (cap,) :class:`TrackState` codes,
    ``last_stamp`` (cap,) s, vehicle clock; only the first ``size`` rows are in use."""

    def __init__(self, settings: EstimatorSettings | None = None, capacity: int = 16,
                 model: FilterModel | None = None) -> None:
        self.settings = settings or EstimatorSettings()
        self.model = model or FilterModel(self.settings)
        self.size = 0
        self._alloc(max(1, int(capacity)))

    def _alloc(self, cap: int) -> None:
        n, old = self.model.n, self.size
        nan = np.full(cap, math.nan)

        def grow(name: str, fresh: np.ndarray) -> np.ndarray:
            if old:
                fresh[:old] = getattr(self, name)[:old]
            return fresh

        self.x = grow("x", np.zeros((cap, n)))
        self.P = grow("P", np.zeros((cap, n, n)))
        self.status = grow("status", np.zeros(cap, dtype=np.int8))
        self.last_stamp = grow("last_stamp", nan.copy())
        self.consecutive = grow("consecutive", np.zeros(cap, dtype=np.int64))
        self.accepted = grow("accepted", np.zeros(cap, dtype=np.int64))
        self.rejected = grow("rejected", np.zeros((cap, len(Rejection) + 1), dtype=np.int64))
        self._cur_min = grow("_cur_min", nan.copy())
        self._prev_min = grow("_prev_min", nan.copy())
        self._cur_start = grow("_cur_start", nan.copy())
        self.capacity = cap

    def add(self) -> int:
        """A new empty track; returns its row."""
        if self.size == self.capacity:
            self._alloc(2 * self.capacity)
        self.size += 1
        self.reset_row(self.size - 1)
        return self.size - 1

    def reset_row(self, row: int) -> None:
        """Make ``row`` an empty track again (counters cleared) so it can be reused."""
        self.x[row] = 0.0
        self.P[row] = 0.0
        self.status[row] = _EMPTY
        self.last_stamp[row] = math.nan
        self.consecutive[row] = 0
        self.accepted[row] = 0
        self.rejected[row] = 0
        self._cur_min[row] = self._prev_min[row] = self._cur_start[row] = math.nan

    def end(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.intp)
        tracking = self.status[rows] == _TRACKING
        self.status[rows[tracking]] = _ENDED

    def states(self, rows: np.ndarray) -> np.ndarray:
        """:class:`TrackState` codes of ``rows``."""
        return self.status[np.asarray(rows, dtype=np.intp)]

    def offset(self, rows: np.ndarray) -> np.ndarray:
        """Clock offsets (M,) s: caller's time = stamp + offset (see ``StampClock``)."""
        if self.settings.stamp_clock != "vehicle":
            return np.zeros(len(rows))
        off = np.minimum(self._prev_min[rows], self._cur_min[rows]) - self.settings.link_latency_s
        return np.where(np.isnan(self._cur_min[rows]), 0.0, off)

    def age(self, rows: np.ndarray, now_s: float) -> np.ndarray:
        """Time since each track's newest accepted stamp, caller's clock, s (inf when empty)."""
        rows = np.asarray(rows, dtype=np.intp)
        age = now_s - (self.last_stamp[rows] + self.offset(rows))
        return np.where(self.status[rows] == _EMPTY, math.inf, age)

    def stale(self, now_s: float) -> np.ndarray:
        """Boolean (size,): ended, or tracking without an accepted sample for ``timeout_s``."""
        rows = np.arange(self.size)
        st = self.status[: self.size]
        with np.errstate(invalid="ignore"):
            late = self.age(rows, now_s) > self.settings.timeout_s
        return (st == _ENDED) | ((st == _TRACKING) & late)

    def update(self, rows: np.ndarray, stamps: np.ndarray, positions: np.ndarray,
               velocities: np.ndarray | None = None, has_velocity: np.ndarray | None = None,
               received: np.ndarray | None = None,
               has_received: np.ndarray | None = None) -> BatchResult:
        """Fuse M samples: ``rows`` (M,) track rows, ``stamps`` (M,) s vehicle clock,
        ``positions`` (M, 3) m ENU, ``velocities`` (M, 3) m/s ENU used where ``has_velocity``
        (default: where given), arrival times ``received`` (M,) s caller's clock used where
        ``has_received``. Samples of one row are taken in the order given."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        m = rows.shape[0]
        stamps = np.asarray(stamps, dtype=float).reshape(m)
        positions = np.asarray(positions, dtype=float).reshape(m, 3)
        vel = (np.zeros((m, 3)) if velocities is None
               else np.asarray(velocities, dtype=float).reshape(m, 3))
        has_v = (np.zeros(m, bool) if velocities is None and has_velocity is None
                 else np.ones(m, bool) if has_velocity is None
                 else np.asarray(has_velocity, bool).reshape(m))
        recv = np.zeros(m) if received is None else np.asarray(received, float).reshape(m)
        has_r = (np.zeros(m, bool) if received is None and has_received is None
                 else np.ones(m, bool) if has_received is None
                 else np.asarray(has_received, bool).reshape(m))
        out = BatchResult(np.zeros(m, bool), np.zeros(m, np.int64), np.full(m, math.nan),
                          np.zeros(m, bool), np.zeros(m, bool))
        if m == 0:
            return out
        rank = _rank_within_rows(rows)
        rounds = [np.arange(m)] if rank.max() == 0 else [
            np.flatnonzero(rank == k) for k in range(int(rank.max()) + 1)]
        for sel in rounds:
            self._round(sel, rows[sel], stamps[sel], positions[sel], vel[sel], has_v[sel],
                        recv[sel], has_r[sel], out)
        return out

    def _round(self, sel: np.ndarray, r: np.ndarray, st: np.ndarray, z: np.ndarray,
               v: np.ndarray, has_v: np.ndarray, recv: np.ndarray, has_r: np.ndarray,
               out: BatchResult) -> None:
        """Samples ``sel`` whose rows ``r`` are all different (same rule order as VehicleTrack)."""
        s = self.settings
        reason = np.zeros(sel.shape[0], dtype=np.int64)
        good = (_finite_within(st, _MAX_ABS_STAMP_S) & _finite_within(z, _MAX_ABS_POSITION_M)
                & (~has_v | _finite_within(v, _MAX_ABS_VELOCITY_MPS))
                & (~has_r | _finite_within(recv, _MAX_ABS_STAMP_S)))
        reason[~good] = Rejection.NON_FINITE
        status = self.status[r]
        reason[(reason == 0) & (status == _ENDED)] = Rejection.ENDED
        tracking = status == _TRACKING
        with np.errstate(invalid="ignore"):
            ds = st - self.last_stamp[r]
            live = (reason == 0) & tracking
            dup = live & (np.abs(ds) <= s.duplicate_tolerance_s)
            reason[dup] = Rejection.DUPLICATE
            live &= ~dup
            older = live & (ds < 0)
            reason[older] = np.where(-ds[older] > s.stale_tolerance_s, Rejection.STALE,
                                     Rejection.OUT_OF_ORDER)
            live &= ~older
            timed_out = live & (ds > s.timeout_s)
            reason[timed_out] = Rejection.ENDED
            self.status[r[timed_out]] = _ENDED
            latency = recv - (st + self.offset(r))
            if s.stamp_clock == "vehicle":
                latency = np.where(np.isnan(self._cur_min[r]), s.link_latency_s, latency)
            check = (reason == 0) & has_r
            future = check & (latency < -s.future_tolerance_s)
            reason[future] = Rejection.FUTURE
            reason[check & ~future & (latency > s.max_age_s)] = Rejection.STALE
        ok = reason == 0
        start = ok & ~tracking
        self._start(r[start], st[start], z[start], v[start], has_v[start], recv[start],
                    has_r[start])
        out.started[sel[start]] = True
        for dim in (3, 6):
            grp = np.flatnonzero(ok & tracking & (has_v == (dim == 6)))
            if grp.size:
                self._fuse(dim, grp, sel, r, st, z, v, has_v, recv, has_r, ds, reason, out)
        out.reason[sel] = reason
        out.accepted[sel] = reason == 0
        rej = reason > 0
        self.rejected[r[rej], reason[rej]] += 1

    def _fuse(self, dim: int, g: np.ndarray, sel: np.ndarray, r: np.ndarray, st: np.ndarray,
              z: np.ndarray, v: np.ndarray, has_v: np.ndarray, recv: np.ndarray,
              has_r: np.ndarray, ds: np.ndarray, reason: np.ndarray, out: BatchResult) -> None:
        """Predict group ``g`` (indices into the round) to its stamps, gate, update."""
        mdl, rows = self.model, r[g]
        f = mdl.transition_batch(ds[g])
        xp = np.einsum("kij,kj->ki", f, self.x[rows])
        pp = f @ self.P[rows] @ f.transpose(0, 2, 1) + mdl.process_noise_batch(ds[g])
        h, rr = mdl.h[dim], mdl.r[dim]
        zz = z[g] if dim == 3 else np.concatenate([z[g], v[g]], axis=1)
        y = zz - xp @ h.T
        pht = pp @ h.T
        si = np.linalg.inv(h @ pht + rr)
        nis = np.einsum("ki,kij,kj->k", y, si, y)
        out.nis[sel[g]] = nis
        passed = nis <= mdl.gate[dim]
        fail = g[~passed]
        if fail.size:
            self.consecutive[r[fail]] += 1
            reacq = self.consecutive[r[fail]] >= self.settings.max_consecutive_rejections
            again = fail[reacq]
            self._start(r[again], st[again], z[again], v[again], has_v[again], recv[again],
                        has_r[again])
            out.started[sel[again]] = out.reacquired[sel[again]] = True
            reason[fail[~reacq]] = Rejection.OUTLIER
        keep = g[passed]
        if keep.size:
            k = pht[passed] @ si[passed]
            rows_k = r[keep]
            self.x[rows_k] = xp[passed] + np.einsum("kij,kj->ki", k, y[passed])
            i_kh = np.eye(mdl.n) - k @ h
            self.P[rows_k] = (i_kh @ pp[passed] @ i_kh.transpose(0, 2, 1)
                              + k @ rr @ k.transpose(0, 2, 1))
            self._accept(rows_k, st[keep], recv[keep], has_r[keep])

    def _start(self, rows: np.ndarray, st: np.ndarray, z: np.ndarray, v: np.ndarray,
               has_v: np.ndarray, recv: np.ndarray, has_r: np.ndarray) -> None:
        if rows.size == 0:
            return
        mdl = self.model
        x0 = np.zeros((rows.size, mdl.n))
        x0[:, :3] = z
        x0[has_v, 3:6] = v[has_v]
        self.x[rows] = x0
        self.P[rows] = np.where(has_v[:, None, None], mdl.p0[6], mdl.p0[3])
        self.status[rows] = _TRACKING
        self._accept(rows, st, recv, has_r)

    def _accept(self, rows: np.ndarray, st: np.ndarray, recv: np.ndarray,
                has_r: np.ndarray) -> None:
        self.last_stamp[rows] = st
        self.consecutive[rows] = 0
        self.accepted[rows] += 1
        if self.settings.stamp_clock != "vehicle" or not has_r.any():
            return
        rows, st, recv = rows[has_r], st[has_r], recv[has_r]
        d = recv - st
        new = np.isnan(self._cur_start[rows])
        roll = ~new & (recv - self._cur_start[rows] >= self.settings.clock_window_s)
        keep = ~new & ~roll
        self._cur_min[rows[keep]] = np.minimum(self._cur_min[rows[keep]], d[keep])
        self._prev_min[rows[roll]] = self._cur_min[rows[roll]]
        self._prev_min[rows[new]] = d[new]
        self._cur_min[rows[new | roll]] = d[new | roll]
        self._cur_start[rows[new | roll]] = recv[new | roll]

    def predict_at(self, rows: np.ndarray, stamps: np.ndarray | float,
                   covariance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """States (M, n) and covariances (M, n, n) (or None) predicted to ``stamps`` (vehicle
        clock, s; clamped to no earlier than each track's last stamp). Nothing changes; rows of
        empty tracks come back NaN."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        dt = np.broadcast_to(np.asarray(stamps, float), rows.shape) - self.last_stamp[rows]
        empty = self.status[rows] == _EMPTY
        dt = np.where(empty, 0.0, np.maximum(dt, 0.0))
        f = self.model.transition_batch(dt)
        x = np.einsum("kij,kj->ki", f, self.x[rows])
        x[empty] = math.nan
        if not covariance:
            return x, None
        p = f @ self.P[rows] @ f.transpose(0, 2, 1) + self.model.process_noise_batch(dt)
        p[empty] = math.nan
        return x, p

    def predict_to(self, rows: np.ndarray, t_s: float, horizon_s: float | None = None,
                   covariance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Like :meth:`predict_at` for the caller's time ``t_s`` plus ``horizon_s`` (default dead
        time + lead), through each track's clock offset."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        h = self.settings.horizon_s if horizon_s is None else horizon_s
        return self.predict_at(rows, t_s - self.offset(rows) + h, covariance)

    def summary(self, row: int, vehicle_id: str = "") -> TrackSummary:
        rejected = {reason: int(self.rejected[row, int(reason)]) for reason in Rejection}
        return TrackSummary(vehicle_id, TrackState(int(self.status[row])),
                            float(self.last_stamp[row]), self.x[row].copy(), self.P[row].copy(),
                            int(self.accepted[row]), rejected, int(self.consecutive[row]),
                            float(self.offset(np.array([row]))[0]))
