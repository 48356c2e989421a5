"""The estimator's vectorized backend: N constant-velocity tracks in flat numpy arrays.

The same filter as :class:`gcs.estimation.swarm.VehicleTrack` with ``model="cv"``: same model, same
rejection rules in the same order, same gate, same re-acquisition, same clock map; one call
fuses M samples for many vehicles with a few dozen array operations instead of M filterpy
objects (bench/bench_estimator.py measures both; tests/estimation/test_estimator_batch.py
checks that both give the same x and P to 1e-9).

Why it can be this cheap: the model is axis-separable. F, Q, H, R and the initial P act on each
axis of the world frame alone, with the same numbers, so every 3x3 block of the (6, 6) covariance
is diagonal and each axis is a 2-state filter [position, velocity]. The backend keeps the state
x (N, 6) and the three diagonals Ppp, Ppv, Pvv (N, 3) of those blocks, and does the 2x2 algebra in
closed form; :meth:`BatchTracks.covariance` assembles (N, 6, 6) on request. The update is the
standard form P = (I - KH) P, equal to filterpy's Joseph form for the optimal gain (to rounding).

Samples for the same vehicle within one call are taken in order: the call proceeds in rounds, the
k-th round holding each vehicle's k-th sample, so a round touches each row at most once.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.estimation.model import FilterModel
from gcs.estimation.settings import (
    MAX_ABS_POSITION_M,
    MAX_ABS_STAMP_S,
    MAX_ABS_VELOCITY_MPS,
    BatchResult,
    EstimatorSettings,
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
    """Rows of constant-velocity tracks. Read-only public arrays (first ``size`` rows in use):
    ``x`` (cap, 6) state [x y z vx vy vz] (m, m/s, world ENU) at ``last_stamp`` (cap,) (s,
    vehicle clock); ``p_pp``, ``p_pv``, ``p_vv`` (cap, 3) the diagonals of the covariance's
    position, cross and velocity blocks (m^2, m^2/s, m^2/s^2); ``status`` (cap,)
    :class:`TrackState` codes."""

    def __init__(self, settings: EstimatorSettings | None = None, capacity: int = 16) -> None:
        self.settings = settings or EstimatorSettings()
        if self.settings.model != "cv":
            raise ValueError("estimator.model: the batch backend is constant velocity ('cv') "
                             f"only, got {self.settings.model!r} (use backend 'filterpy')")
        self.model = FilterModel(self.settings)
        s = self.settings
        self._q = s.accel_spectral_density
        self._rp, self._rv = s.position_sigma_m**2, s.velocity_sigma_mps**2
        self._v0 = s.initial_velocity_sigma_mps**2
        self._future_limit = s.future_tolerance_s + (
            s.max_age_s if s.stamp_clock == "vehicle" else 0.0)  # as StampClock.future_limit_s
        self.size = 0
        self.capacity = 0
        self._alloc(max(1, int(capacity)))

    def _alloc(self, cap: int) -> None:
        old = self.size

        def grow(name: str, fresh: np.ndarray) -> np.ndarray:
            if old:
                fresh[:old] = getattr(self, name)[:old]
            return fresh

        nan = np.full(cap, math.nan)
        self.x = grow("x", np.zeros((cap, 6)))
        self.p_pp = grow("p_pp", np.zeros((cap, 3)))
        self.p_pv = grow("p_pv", np.zeros((cap, 3)))
        self.p_vv = grow("p_vv", np.zeros((cap, 3)))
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
        for a in (self.x, self.p_pp, self.p_pv, self.p_vv, self.consecutive, self.accepted,
                  self.rejected):
            a[row] = 0
        self.status[row] = _EMPTY
        self.last_stamp[row] = math.nan
        self._cur_min[row] = self._prev_min[row] = self._cur_start[row] = math.nan

    def end(self, rows: np.ndarray) -> None:
        """End the tracking ones among ``rows``."""
        rows = np.asarray(rows, dtype=np.intp)
        self.status[rows[self.status[rows] == _TRACKING]] = _ENDED

    def states(self, rows: np.ndarray) -> np.ndarray:
        """:class:`TrackState` codes of ``rows``."""
        return self.status[np.asarray(rows, dtype=np.intp)]

    def offset(self, rows: np.ndarray) -> np.ndarray:
        """Clock offsets (M,), s: caller's time = stamp + offset (see ``StampClock``)."""
        if self.settings.stamp_clock != "vehicle":
            return np.zeros(len(rows))
        cur = self._cur_min[rows]
        off = np.minimum(self._prev_min[rows], cur) - self.settings.link_latency_s
        return np.where(np.isnan(cur), 0.0, off)

    def stale(self, now_s: float) -> np.ndarray:
        """(size,) bool: ended, or tracking without an accepted sample for ``timeout_s``."""
        rows = np.arange(self.size)
        st = self.status[rows]
        with np.errstate(invalid="ignore"):
            late = now_s - (self.last_stamp[rows] + self.offset(rows)) > self.settings.timeout_s
        return (st == _ENDED) | ((st == _TRACKING) & late)

    def covariance(self, rows: np.ndarray) -> np.ndarray:
        """(M, 6, 6) covariances of ``rows`` at their last stamps."""
        rows = np.asarray(rows, dtype=np.intp)
        return self._assemble(self.p_pp[rows], self.p_pv[rows], self.p_vv[rows])

    @staticmethod
    def _assemble(pp: np.ndarray, pv: np.ndarray, vv: np.ndarray) -> np.ndarray:
        out = np.zeros((pp.shape[0], 6, 6))
        i = np.arange(3)
        out[:, i, i], out[:, i, i + 3], out[:, i + 3, i], out[:, i + 3, i + 3] = pp, pv, pv, vv
        return out

    def update(self, rows: np.ndarray, stamps: np.ndarray, positions: np.ndarray,
               velocities: np.ndarray | None = None, has_velocity: np.ndarray | None = None,
               received: np.ndarray | None = None,
               has_received: np.ndarray | None = None) -> BatchResult:
        """Fuse M samples: ``rows`` (M,) track rows, ``stamps`` (M,) s vehicle clock,
        ``positions`` (M, 3) m ENU, ``velocities`` (M, 3) m/s ENU used where ``has_velocity``
        (default: everywhere if given), arrival times ``received`` (M,) s caller's clock used where
        ``has_received`` (default likewise). Samples of one row are taken in the order given."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        m = rows.shape[0]
        st = np.asarray(stamps, dtype=float).reshape(m)
        z = np.asarray(positions, dtype=float).reshape(m, 3)
        v = np.zeros((m, 3)) if velocities is None else np.asarray(velocities, float).reshape(m, 3)
        has_v = np.full(m, velocities is not None) if has_velocity is None else \
            np.asarray(has_velocity, dtype=bool).reshape(m)
        recv = np.zeros(m) if received is None else np.asarray(received, float).reshape(m)
        has_r = np.full(m, received is not None) if has_received is None else \
            np.asarray(has_received, dtype=bool).reshape(m)
        out = BatchResult(np.zeros(m, bool), np.zeros(m, np.int64), np.full(m, math.nan),
                          np.zeros(m, bool), np.zeros(m, bool))
        if m == 0:
            return out
        rank = _rank_within_rows(rows)
        top = int(rank.max())
        for k in range(top + 1):
            sel = np.arange(m) if top == 0 else np.flatnonzero(rank == k)
            self._round(sel, rows[sel], st[sel], z[sel], v[sel], has_v[sel], recv[sel],
                        has_r[sel], out)
        return out

    def _round(self, sel: np.ndarray, r: np.ndarray, st: np.ndarray, z: np.ndarray,
               v: np.ndarray, has_v: np.ndarray, recv: np.ndarray, has_r: np.ndarray,
               out: BatchResult) -> None:
        """Samples ``sel`` whose rows ``r`` all differ; rules in VehicleTrack.update's order."""
        s = self.settings
        reason = np.zeros(sel.shape[0], dtype=np.int64)
        good = (_finite_within(st, MAX_ABS_STAMP_S) & _finite_within(z, MAX_ABS_POSITION_M)
                & (~has_v | _finite_within(v, MAX_ABS_VELOCITY_MPS))
                & (~has_r | _finite_within(recv, MAX_ABS_STAMP_S)))
        reason[~good] = Rejection.NON_FINITE
        status = self.status[r]
        reason[good & (status == _ENDED)] = Rejection.ENDED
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
            check = (reason == 0) & has_r
            if check.any():
                latency = recv - (st + self.offset(r))
                if s.stamp_clock == "vehicle":
                    latency = np.where(np.isnan(self._cur_min[r]), s.link_latency_s, latency)
                future = check & (latency < -self._future_limit)
                reason[future] = Rejection.FUTURE
                reason[check & ~future & (latency > s.max_age_s)] = Rejection.STALE
            timed_out = (reason == 0) & tracking & (ds > s.timeout_s)
            reason[timed_out] = Rejection.ENDED
            self.status[r[timed_out]] = _ENDED
        ok = reason == 0
        start = np.flatnonzero(ok & ~tracking)
        self._start(r[start], st[start], z[start], v[start], has_v[start], recv[start],
                    has_r[start])
        out.started[sel[start]] = True
        fuse = np.flatnonzero(ok & tracking)
        if fuse.size:
            self._fuse(fuse, sel, r, st, z, v, has_v, recv, has_r, ds, reason, out)
        out.reason[sel] = reason
        out.accepted[sel] = reason == 0
        rej = reason > 0
        self.rejected[r[rej], reason[rej]] += 1

    def _fuse(self, g: np.ndarray, sel: np.ndarray, r: np.ndarray, st: np.ndarray,
              z: np.ndarray, v: np.ndarray, has_v: np.ndarray, recv: np.ndarray,
              has_r: np.ndarray, ds: np.ndarray, reason: np.ndarray, out: BatchResult) -> None:
        """Predict the samples ``g`` (indices into the round) to their stamps, gate, update."""
        rows, dt = r[g], ds[g][:, None]
        q, x = self._q, self.x[rows]
        pos, vel = x[:, :3] + x[:, 3:] * dt, x[:, 3:]
        pv0, vv0 = self.p_pv[rows], self.p_vv[rows]
        # F P F' + Q per axis, F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
        a = self.p_pp[rows] + dt * (2.0 * pv0 + dt * vv0) + q * dt**3 / 3.0
        b = pv0 + dt * vv0 + q * dt**2 / 2.0
        c = vv0 + q * dt
        yp = z[g] - pos
        withv = has_v[g]
        if withv.any():
            # Innovation covariance per axis [[a + rp, b], [b, c + rv]] (H = I); rows without
            # velocity use [[a + rp, 0], [0, 1]] with a zero velocity innovation (H = [1, 0]).
            wv = withv[:, None]
            yv = np.where(wv, v[g] - vel, 0.0)
            sp, sv, sb = a + self._rp, np.where(wv, c + self._rv, 1.0), np.where(wv, b, 0.0)
            det = sp * sv - sb * sb
            ip, ib, iv = sv / det, -sb / det, sp / det
            nis = (yp * (ip * yp + ib * yv) + yv * (ib * yp + iv * yv)).sum(axis=1)
            # K = P H' S^-1 (2x2 per axis; the velocity column is zero without velocity).
            k_pp, k_vp = a * ip + b * ib, b * ip + c * ib
            k_pv, k_vv = np.where(wv, a * ib + b * iv, 0.0), np.where(wv, b * ib + c * iv, 0.0)
            gates = np.where(withv, self.model.gate[6], self.model.gate[3])
        else:
            ip = 1.0 / (a + self._rp)
            nis = (yp * yp * ip).sum(axis=1)
            k_pp, k_vp = a * ip, b * ip
            k_pv = k_vv = yv = None
            gates = self.model.gate[3]
        out.nis[sel[g]] = nis
        passed = nis <= gates
        if not passed.all():
            fail = g[~passed]
            self.consecutive[r[fail]] += 1
            reacq = self.consecutive[r[fail]] >= self.settings.max_consecutive_rejections
            again = fail[reacq]
            self._start(r[again], st[again], z[again], v[again], has_v[again], recv[again],
                        has_r[again])
            out.started[sel[again]] = out.reacquired[sel[again]] = True
            reason[fail[~reacq]] = Rejection.OUTLIER
            if not passed.any():
                return
            keep = g[passed]
            pos, vel, a, b, c, yp = pos[passed], vel[passed], a[passed], b[passed], c[passed], \
                yp[passed]
            k_pp, k_vp = k_pp[passed], k_vp[passed]
            if k_pv is not None:
                k_pv, k_vv, yv = k_pv[passed], k_vv[passed], yv[passed]
        else:
            keep = g
        rows_k = r[keep]
        # x = x + K y, P = (I - K H) P.
        if k_pv is None:
            self.x[rows_k, :3] = pos + k_pp * yp
            self.x[rows_k, 3:] = vel + k_vp * yp
            self.p_pp[rows_k] = (1.0 - k_pp) * a
            self.p_pv[rows_k] = (1.0 - k_pp) * b
            self.p_vv[rows_k] = c - k_vp * b
        else:
            self.x[rows_k, :3] = pos + k_pp * yp + k_pv * yv
            self.x[rows_k, 3:] = vel + k_vp * yp + k_vv * yv
            self.p_pp[rows_k] = (1.0 - k_pp) * a - k_pv * b
            self.p_pv[rows_k] = (1.0 - k_pp) * b - k_pv * c
            self.p_vv[rows_k] = (1.0 - k_vv) * c - k_vp * b
        self._accept(rows_k, st[keep], recv[keep], has_r[keep])

    def _start(self, rows: np.ndarray, st: np.ndarray, z: np.ndarray, v: np.ndarray,
               has_v: np.ndarray, recv: np.ndarray, has_r: np.ndarray) -> None:
        if rows.size == 0:
            return
        self.x[rows, :3] = z
        self.x[rows, 3:] = np.where(has_v[:, None], v, 0.0)
        self.p_pp[rows] = self._rp
        self.p_pv[rows] = 0.0
        self.p_vv[rows] = np.where(has_v, self._rv, self._v0)[:, None]
        self.status[rows] = _TRACKING
        self._accept(rows, st, recv, has_r)

    def _accept(self, rows: np.ndarray, st: np.ndarray, recv: np.ndarray,
                has_r: np.ndarray) -> None:
        self.last_stamp[rows] = st
        self.consecutive[rows] = 0
        self.accepted[rows] += 1
        if self.settings.stamp_clock != "vehicle" or not has_r.any():
            return
        rows, d, recv = rows[has_r], recv[has_r] - st[has_r], recv[has_r]
        new = np.isnan(self._cur_start[rows])
        with np.errstate(invalid="ignore"):
            roll = ~new & (recv - self._cur_start[rows] >= self.settings.clock_window_s)
        keep = ~new & ~roll
        self._cur_min[rows[keep]] = np.minimum(self._cur_min[rows[keep]], d[keep])
        self._prev_min[rows[roll]] = self._cur_min[rows[roll]]
        self._prev_min[rows[new]] = d[new]
        self._cur_min[rows[new | roll]] = d[new | roll]
        self._cur_start[rows[new | roll]] = recv[new | roll]

    def predict_at(self, rows: np.ndarray, stamps: np.ndarray | float,
                   covariance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """States (M, 6) and covariances (M, 6, 6) (or None) predicted to ``stamps`` (vehicle
        clock, s; no earlier than each track's last stamp), changing nothing. Empty rows: NaN."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        empty = self.status[rows] == _EMPTY
        with np.errstate(invalid="ignore"):
            dt = np.broadcast_to(np.asarray(stamps, float), rows.shape) - self.last_stamp[rows]
        dt = np.where(empty, 0.0, np.fmax(dt, 0.0))[:, None]  # fmax: a NaN time -> no step
        x = self.x[rows].copy()
        x[:, :3] += x[:, 3:] * dt
        x[empty] = math.nan
        if not covariance:
            return x, None
        q, pp, pv, vv = self._q, self.p_pp[rows], self.p_pv[rows], self.p_vv[rows]
        p = self._assemble(pp + dt * (2.0 * pv + dt * vv) + q * dt**3 / 3.0,
                           pv + dt * vv + q * dt**2 / 2.0, vv + q * dt)
        p[empty] = math.nan
        return x, p

    def predict_to(self, rows: np.ndarray, t_s: float, horizon_s: float | None = None,
                   covariance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`predict_at` the caller's time ``t_s`` plus ``horizon_s`` (default dead time +
        lead), through each track's clock offset."""
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        h = self.settings.horizon_s if horizon_s is None else horizon_s
        return self.predict_at(rows, t_s - self.offset(rows) + h, covariance)

    def summary(self, row: int, vehicle_id: str = "") -> TrackSummary:
        rejected = {reason: int(self.rejected[row, int(reason)]) for reason in Rejection}
        return TrackSummary(vehicle_id, TrackState(int(self.status[row])),
                            float(self.last_stamp[row]), self.x[row].copy(),
                            self.covariance([row])[0], int(self.accepted[row]), rejected,
                            int(self.consecutive[row]), float(self.offset(np.array([row]))[0]))
