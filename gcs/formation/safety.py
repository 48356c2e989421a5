"""The safety filter after Algorithm 1: the smallest change to the velocity commands that keeps
every pair of vehicles ``min_separation_m`` apart and every vehicle its margins from the
obstacles and the room's faces, for vehicles that answer set points as Eq. (8) does.

A control barrier function on the *braking path* (:mod:`gcs.formation.braking`): this step's
command ``u_i`` is admissible if, were every later command zero, the vehicle's path ``F_ik + g_k
u_i`` (k over check times up to rest) would keep every distance. Each distance becomes one linear
constraint through a separating plane with unit normal ``n`` chosen at the closest approach:

- pair (i, j): ``n . (u_i - u_j) >= beta_ij = max_k (d_pair - n . (F_ik - F_jk)) / g_k``;
- convex obstacle, supporting plane at its closest point ``x``: ``n . u_i >= max_k (d_obs -
  n . (F_ik - x)) / g_k``; room face: the same with the face's inward normal.

Decentralized as in Wang, Ames and Egerstedt (IEEE T-RO 2017): each vehicle of a pair takes half
of ``beta_ij`` (``n . u_i >= beta/2``, ``-n . u_j >= beta/2``; their sum is the pair constraint),
and each vehicle solves its own QP ``min |u_i - u_nom_i|^2`` over its few constraints (Hildreth's
method, vectorized over vehicles, then a scaling towards zero that makes the result exactly
feasible). Why it is safe, for the model: braking (``u = 0``) is always feasible, because this
step's braking path is the last step's path with its chosen command, which kept every plane; the
plane is kept from the last step whenever the new closest-approach plane would not admit braking.
So the distances hold along the braking path at every step, hence along the flown path. The
margins cover what the check times and estimates miss (docs/safety.md lists the assumptions).

When the constraints cannot all be met (the assumptions were broken: a start too close, a bad
estimate), the vehicles concerned fly the fallback: the command that gets out of the violated
constraints fastest (each asking up to ``v_max`` of escape), saturated; they are named in the
report, never silently. Never NaN.

Units: m, m/s, s; world ENU; arrays (N, 3).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from gcs.formation.braking import BrakingModel
from gcs.formation.controller import saturate
from gcs.formation.obstacles import Obstacle, Room, Sphere, sphere_distances
from gcs.formation.safety_settings import SafetySettings
from gcs.formation.timing import TimingGuard

__all__ = ["FilterReport", "FilterResult", "SafetyFilter"]

_FACES = ("x-", "y-", "z-", "x+", "y+", "z+")
_SWEEPS = 40  # Hildreth sweeps at most; it stops earlier once every constraint nearly holds
_TOL = 1e-9  # m/s: constraint slack counted as met
# m/s: braking is infeasible when it misses a constraint by more than this (below it is rounding:
# its effect on a path is under 1e-5 m/s x 0.06 s)
_INFEASIBLE = 1e-5
_CONVERGED = 1e-5  # m/s: Hildreth stops here; the final scaling then makes it exact
_REPORTED = 20  # active constraints named per step (all are counted)
_ESCAPE = 0.9  # an infeasible constraint asks for this share of v_max of escape
# s: a step this long after the last one follows a wait (a phase began): the last command has
# been held since, steady
_STEADY_AFTER_S = 2.0


@dataclass(frozen=True)
class FilterReport:
    """What the filter did at one step (the step log's ``safety`` record).

    changed_max_mps: largest change of a vehicle's command, m/s; changed: vehicles whose command
    changed; active: the tight constraints (kind, vehicle, other vehicle / obstacle / face), the
    first few; active_count: all of them; infeasible: vehicles flown on the fallback.
    """

    changed_max_mps: float
    changed: int
    active: tuple[tuple[str, str, str], ...]
    active_count: int
    infeasible: tuple[str, ...]
    # The admissible speed this step, m/s (below v_max: the measured timing slowed the swarm),
    # and, on the step where the timing went beyond what the filter covers, why (else "").
    speed_limit_mps: float = math.inf
    timing: str = ""

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {
            "changed_max_mps": round(self.changed_max_mps, 5), "changed": self.changed,
            "active": [list(a) for a in self.active], "active_count": self.active_count,
            "infeasible": list(self.infeasible)}
        if math.isfinite(self.speed_limit_mps):
            out["speed_limit_mps"] = round(self.speed_limit_mps, 3)
        if self.timing:
            out["timing"] = self.timing
        return out


@dataclass(frozen=True)
class FilterResult:
    velocity: np.ndarray  # (N, 3) m/s, the filtered commands
    report: FilterReport


@dataclass
class _Constraints:
    """Per-vehicle half-space constraints ``a . u >= b`` with labels, gathered for one step."""

    rows: list[np.ndarray]
    a: list[np.ndarray]
    b: list[np.ndarray]
    kind: list[np.ndarray]  # 0 pair, 1 obstacle, 2 wall
    other: list[np.ndarray]  # partner vehicle row, obstacle index or face index

    def add(self, rows: np.ndarray, a: np.ndarray, b: np.ndarray, kind: int,
            other: np.ndarray) -> None:
        if len(rows):
            self.rows.append(rows)
            self.a.append(a)
            self.b.append(b)
            self.kind.append(np.full(len(rows), kind, dtype=np.int8))
            self.other.append(other)

    def arrays(self) -> tuple[np.ndarray, ...]:
        if not self.rows:
            return (np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8),
                    np.zeros(0, np.intp))
        return (np.concatenate(self.rows), np.concatenate(self.a), np.concatenate(self.b),
                np.concatenate(self.kind), np.concatenate(self.other))


@dataclass
class _Memory:
    """One step, as the next one needs it: the vehicles, their state and command, the planes.

    ``pair_keys`` (sorted ``i * N + j``, i < j rows) with ``pair_normals`` (from j to i);
    ``obstacle_planes`` (O, N, 4): normal and offset per obstacle and vehicle (NaN: none).
    """

    ids: tuple[str, ...]
    t: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    history: np.ndarray
    u: np.ndarray
    pair_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    pair_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obstacle_planes: np.ndarray | None = None


class SafetyFilter:
    """The filter, with the little it remembers between steps: each vehicle's last command and
    modelled acceleration (what Eq. (8) still has in the pipe), and the separating planes."""

    def __init__(self, settings: SafetySettings, period_s: float, v_max: float,
                 obstacles: Sequence[Obstacle] = (), room: Room | None = None) -> None:
        self.settings = settings
        # A set point arrives latency_s .. latency_s + latency_jitter_s after it is computed:
        # modelled at the middle, the rest is a position error (timing.py).
        self._delay = settings.latency_s + 0.5 * settings.latency_jitter_s
        self.model = BrakingModel(settings.response, period_s, self._delay, settings.horizon_s)
        self.period_s = period_s
        self.v_max = float(v_max)
        self.obstacles = tuple(obstacles)
        self.room = room
        self._prev: _Memory | None = None
        self.timing = TimingGuard(settings, period_s, self.v_max, self.model)
        self._holds: dict[float, np.ndarray] = {round(period_s, 6): self.model.g}
        self._g_lo = self._g_hi = self.model.g
        g = self.model.g
        self._g_pos = g > 1e-9

    def _g_for(self, hold: float) -> np.ndarray:
        """``g`` of this step's set point held ``hold`` s (cached: one model per hold)."""
        key = round(hold, 6)
        g = self._holds.get(key)
        if g is None:
            g = self.model.g_for_hold(hold)
            self._holds[key] = g
        return g

    def reset(self) -> None:
        """Forget every vehicle (a new phase of flight with other commands in the pipe)."""
        self._prev = None

    # ----- what the filter remembers ------------------------------------------------------
    def _rows_of_previous(self, ids: Sequence[str]) -> np.ndarray:
        """For each vehicle of ``ids``, its row in the last step (-1: not in it), (N,)."""
        prev = self._prev
        if prev is None:
            return np.full(len(ids), -1, dtype=np.intp)
        if tuple(ids) == prev.ids:  # the usual step: the same vehicles
            return np.arange(len(ids), dtype=np.intp)
        where = {vid: r for r, vid in enumerate(prev.ids)}
        return np.array([where.get(vid, -1) for vid in ids], dtype=np.intp)

    def _pipe(self, rows: np.ndarray, now: float) -> tuple[np.ndarray, np.ndarray]:
        """Each vehicle's modelled acceleration (N, 3) and pending commands (N, M, 3)."""
        n, m = len(rows), self.model.pending
        accel = np.zeros((n, 3))
        history = np.zeros((n, m, 3))
        prev = self._prev
        known = rows >= 0
        if prev is None or not known.any():
            return accel, history
        r = rows[known]
        elapsed = now - prev.t
        if abs(elapsed - self.period_s) < 1e-6 * self.period_s:
            state = self.model.advance(prev.p[r], prev.v[r], prev.a[r], prev.history[r],
                                       prev.u[r])
        elif 0 < elapsed < _STEADY_AFTER_S:  # the step came early or late: as it really came
            state = self.model.advance_by(elapsed, prev.p[r], prev.v[r], prev.a[r],
                                          prev.history[r], prev.u[r])
        else:
            state = None
        if state is not None:
            accel[known] = state[2]
            if m:
                history[known, 0] = prev.u[r]
                history[known, 1:] = prev.history[r, :-1]
        else:  # the last command has been held since: steady, and still in the pipe
            history[known] = prev.u[r][:, None, :]
        return accel, history

    # ----- the filter --------------------------------------------------------------------------
    def filter(self, now: float, ids: Sequence[str], positions: np.ndarray,
               velocities: np.ndarray, nominal: np.ndarray,
               extra_obstacles: Sequence[Obstacle] = (), floor: bool = True,
               ages: np.ndarray | None = None) -> FilterResult:
        """Filtered commands for vehicles ``ids`` at ``positions`` ((N, 3) m) moving at
        ``velocities`` ((N, 3) m/s; non-finite rows count as at rest) whose nominal commands
        are ``nominal`` ((N, 3) m/s). ``extra_obstacles`` are kept away from this step only;
        ``floor`` False leaves the floor out (landing). ``ages`` (N,) s: how old each
        vehicle's newest telemetry is (NaN or None: not known, taken as fresh); the error of
        a position predicted that far grows with it (:class:`TimingGuard`)."""
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        v = np.asarray(velocities, dtype=float).reshape(-1, 3)
        v = np.where(np.isfinite(v), v, 0.0)
        n = len(p)
        plan = self.timing.step(now, n, ages)
        self._g_lo, self._g_hi = self._g_for(plan.hold_lo_s), self._g_for(plan.hold_hi_s)
        speed = plan.speed_mps
        u_nom = saturate(np.asarray(nominal, dtype=float).reshape(-1, 3), speed)
        rows_prev = self._rows_of_previous(ids)
        accel, history = self._pipe(rows_prev, now)
        memory = _Memory(tuple(ids), now, p, v, accel, history, u_nom)
        if n == 0:
            self._prev = memory
            return FilterResult(u_nom, FilterReport(0.0, 0, (), 0, (), plan.report_speed,
                                                    plan.note))
        f = self.model.free_paths(p, v, accel, history)  # (N, K, 3)
        s = self.settings
        margin = self.model.margins(self.v_max)  # (K,)
        err = plan.errors_m  # (N,) each believed position's error bound, m
        d_pair = s.min_separation_m + err  # per vehicle: a pair adds both
        d_obs = s.obstacle_margin_m + err
        d_wall = s.wall_margin_m + err
        moved = f - p[:, None, :]
        path = math.sqrt(float(np.einsum("nkd,nkd->nk", moved, moved).max()))
        # How far a path gets from where the vehicle is now, with its margin, m.
        reach = (path + float(self._g_hi.max()) * self.v_max + float(margin.max())
                 + float(err.max()))
        cons = _Constraints([], [], [], [], [])
        infeasible = np.zeros(n, dtype=bool)
        self._pairs(rows_prev, p, f, margin, d_pair, reach, cons, infeasible, memory)
        self._obstacle_constraints(rows_prev, p, f, margin, d_obs, reach, tuple(extra_obstacles),
                                   cons, infeasible, memory)
        self._wall_constraints(p, f, margin, d_wall, reach, floor, cons, infeasible)
        rows, a, b, kind, other = cons.arrays()
        u = u_nom.copy()
        active_mask = np.zeros(len(rows), dtype=bool)
        if len(rows):
            bad = (np.einsum("cd,cd->c", a, u_nom[rows]) < b - _TOL)
            solve = np.unique(rows[bad])
            if len(solve):
                u[solve] = self._solve(solve, rows, a, b, u_nom, infeasible, speed)
            slack = np.einsum("cd,cd->c", a, u[rows]) - b
            active_mask = np.isin(rows, solve) & (slack < 1e-6)
        u = saturate(u, speed)
        memory.u = u
        self._prev = memory
        self.timing.flown(float(np.sqrt(np.einsum("nd,nd->n", u, u).max())))
        report = self._report(ids, u, u_nom, rows, kind, other, active_mask, infeasible)
        return FilterResult(u, dataclasses.replace(report, speed_limit_mps=plan.report_speed,
                                                   timing=plan.note))

    def _pairs(self, rows_prev: np.ndarray, p: np.ndarray, f: np.ndarray, margin: np.ndarray,
               d_pair: np.ndarray, reach: float, cons: _Constraints, infeasible: np.ndarray,
               memory: _Memory) -> None:
        if len(p) >= 2:
            pairs = cKDTree(p).query_pairs(float(d_pair.max()) * 2 + 2 * reach,
                                           output_type="ndarray")
        else:
            pairs = np.zeros((0, 2), np.intp)
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            rel = f[i] - f[j]  # (P, K, 3)
            dist = np.sqrt(np.einsum("pkd,pkd->pk", rel, rel))
            k_star = np.argmin(dist, axis=1)
            r = np.arange(len(i))
            normal = _normalized(rel[r, k_star], dist[r, k_star], p[i] - p[j])
            proj = np.einsum("pkd,pd->pk", rel, normal)
            pair_d = d_pair[i] + d_pair[j] - self.settings.min_separation_m
            tol = 2.0 * float(margin[0])  # what check times off the last step's may lose
            limit = pair_d[:, None] + tol + 2.0 * margin[None, :]  # (P, K)
            if self._prev is not None and len(self._prev.pair_keys):
                prev = self._previous_pair_normals(rows_prev, i, j)
                _keep_braking_feasible(rel, normal, proj, prev, limit)
            # A pair new to the filter whose closest-approach plane does not admit braking:
            # the planes through its first and its last check time may.
            for k in (0, -1):
                if not ((proj - limit).min(axis=1) < 0).any():
                    break
                other = _normalized(rel[:, k], dist[:, k], p[i] - p[j])
                _keep_braking_feasible(rel, normal, proj, other, limit)
            beta, bad = self._beta(proj, limit, tol)
            keys = i * len(p) + j  # query_pairs gives i < j
            order = np.argsort(keys)
            memory.pair_keys, memory.pair_normals = keys[order], normal[order]
            infeasible[i[bad]] = True
            infeasible[j[bad]] = True
            keep = beta > -2.0 * self.v_max
            half = 0.5 * beta[keep]
            nk = normal[keep]
            cons.add(i[keep], nk, half, 0, j[keep])
            cons.add(j[keep], -nk, half, 0, i[keep])

    def _previous_pair_normals(self, rows_prev: np.ndarray, i: np.ndarray, j: np.ndarray
                               ) -> np.ndarray:
        """The last step's plane normal of each pair (i, j) (NaN rows where there was none),
        oriented from j to i."""
        out = np.full((len(i), 3), np.nan)
        prev = self._prev
        if prev is None or not len(prev.pair_keys):
            return out
        a, b = rows_prev[i], rows_prev[j]
        ok = (a >= 0) & (b >= 0)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        keys = lo * len(prev.ids) + hi
        pos = np.clip(np.searchsorted(prev.pair_keys, keys), 0, len(prev.pair_keys) - 1)
        hit = ok & (prev.pair_keys[pos] == keys)
        sign = np.where(a < b, 1.0, -1.0)  # the stored normal points from hi to lo
        out[hit] = prev.pair_normals[pos[hit]] * sign[hit, None]
        return out

    def _obstacle_constraints(self, rows_prev: np.ndarray, p: np.ndarray, f: np.ndarray,
                              margin: np.ndarray, d_obs: np.ndarray, reach: float,
                              extra: tuple[Obstacle, ...],
                              cons: _Constraints, infeasible: np.ndarray, memory: _Memory
                              ) -> None:
        k_count = f.shape[1]
        everything = self.obstacles + extra
        memory.obstacle_planes = np.full((len(everything), len(p), 4), np.nan)
        prev_planes = None if self._prev is None else self._prev.obstacle_planes
        # The spheres' distances all at once (a lost shard is hundreds of them, each near few
        # vehicles): the loop below then skips those near nobody.
        sphere_at = [o for o, obs in enumerate(everything) if isinstance(obs, Sphere)]
        d_spheres = (sphere_distances(p, [everything[o] for o in sphere_at])[0]
                     if sphere_at else None)
        column = {o: c for c, o in enumerate(sphere_at)}
        for o, obs in enumerate(everything):
            c = column.get(o)
            if c is not None:
                assert d_spheres is not None
                d_now = d_spheres[:, c]
            else:
                d_now, _ = obs.distance_normal(p)
            near = np.flatnonzero(d_now < d_obs + reach)
            dn = d_obs[near]
            if not len(near):
                continue
            pts = f[near].reshape(-1, 3)
            d, nrm = obs.distance_normal(pts)
            d = d.reshape(len(near), k_count)
            nrm = nrm.reshape(len(near), k_count, 3)
            k_star = np.argmin(d, axis=1)
            r = np.arange(len(near))
            normal = nrm[r, k_star]
            surface = f[near, k_star] - d[r, k_star, None] * normal
            offset = np.einsum("nd,nd->n", normal, surface)
            prev = np.full((len(near), 4), np.nan)
            if prev_planes is not None and o < len(prev_planes):
                back = rows_prev[near]
                seen = back >= 0
                prev[seen] = prev_planes[o, back[seen]]
            proj = np.einsum("nkd,nd->nk", f[near], normal) - offset[:, None]
            tol = float(margin[0])
            limit = dn[:, None] + tol + margin[None, :]
            if prev_planes is not None:
                _keep_braking_feasible(f[near], normal, proj, prev[:, :3], limit, offset,
                                       prev[:, 3])
            beta, bad = self._beta(proj, limit, tol)
            memory.obstacle_planes[o, near, :3] = normal
            memory.obstacle_planes[o, near, 3] = offset
            infeasible[near[bad]] = True
            keep = beta > -self.v_max
            cons.add(near[keep], normal[keep], beta[keep], 1, np.full(int(keep.sum()), o))

    def _wall_constraints(self, p: np.ndarray, f: np.ndarray, margin: np.ndarray,
                          d_wall: np.ndarray, reach: float, floor: bool, cons: _Constraints,
                          infeasible: np.ndarray) -> None:
        room = self.room
        if room is None:
            return
        lo, hi = np.asarray(room.lo, dtype=float), np.asarray(room.hi, dtype=float)
        for face in range(6):
            axis, upper = face % 3, face >= 3
            if axis == 2 and not upper and (not floor or not room.floor):
                continue
            sign = -1.0 if upper else 1.0  # the inward normal's component on the axis
            bound = hi[axis] if upper else lo[axis]
            near = np.flatnonzero(sign * (p[:, axis] - bound) < d_wall + reach)
            if not len(near):
                continue
            proj = sign * (f[near, :, axis] - bound)  # (n, K): distance inside the face
            tol = float(margin[0])
            beta, bad = self._beta(proj, d_wall[near][:, None] + tol + margin[None, :], tol)
            infeasible[near[bad]] = True
            keep = beta > -self.v_max
            normal = np.zeros((int(keep.sum()), 3))
            normal[:, axis] = sign
            cons.add(near[keep], normal, beta[keep], 2, np.full(int(keep.sum()), face))

    def _beta(self, proj: np.ndarray, limit: np.ndarray, tol: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """``max_k (limit_k - proj_k) / g_k`` over the check times the command reaches, and
        whether braking misses some ``limit`` by more than ``tol`` (the constraint cannot be
        met: the fallback); ``proj`` and ``limit`` (P, K) m, ``tol`` m. Returns (P,) each.

        ``limit`` carries ``tol`` on top of what the distance needs: when braking misses it by
        less (check times off the last step's, when a step came early or late, lose up to the
        chord margin of the last step's promise), the solution's exact-feasibility scaling still
        keeps the path no closer than braking's, which is within ``tol`` of ``limit``."""
        gp = self._g_pos
        # Every hold from the shortest to the longest allowed for: g grows with the hold, so
        # a constraint that asks for motion is tightest under the shortest, one that allows
        # some under the longest (the path is F + g u with one scalar g per hold).
        need = limit[:, gp] - proj[:, gp]
        g = np.where(need > 0, self._g_lo[gp], self._g_hi[gp])
        beta = (need / g).max(axis=1)
        early_ok = (np.ones(len(proj), dtype=bool) if gp.all()
                    else (proj[:, ~gp] >= limit[:, ~gp] - 1e-7).all(axis=1))
        bad = (beta > _INFEASIBLE) | ~early_ok
        if bad.any():
            bad &= (limit - proj).max(axis=1) > tol + 1e-9
        return beta, bad

    def _solve(self, solve: np.ndarray, rows: np.ndarray, a: np.ndarray, b: np.ndarray,
               u_nom: np.ndarray, infeasible: np.ndarray, speed: float) -> np.ndarray:
        """Each of the vehicles ``solve``: ``min |u - u_nom|^2`` s.t. its ``a . u >= b``."""
        sel = np.isin(rows, solve)
        r, aa, bb = rows[sel], a[sel], b[sel]
        local = np.searchsorted(solve, r)
        order = np.argsort(local, kind="stable")
        local, aa, bb = local[order], aa[order], bb[order]
        counts = np.bincount(local, minlength=len(solve))
        width = int(counts.max())
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(len(local)) - starts[local]
        a_pad = np.zeros((len(solve), width, 3))
        b_pad = np.full((len(solve), width), -1.0)
        a_pad[local, slot] = aa
        bad = infeasible[solve]
        if bad.any():  # infeasible: ask for escape at up to v_max instead of the impossible
            cap = _ESCAPE * speed * np.linalg.norm(aa, axis=1)
            bb = np.where(bad[local], np.minimum(bb, cap), bb)
        b_pad[local, slot] = bb
        u = _hildreth(u_nom[solve], a_pad, b_pad)
        ok = ~bad
        if ok.any():  # exactly feasible: scale towards 0 (feasible, since braking is)
            dots = np.einsum("vmd,vd->vm", a_pad[ok], u[ok])
            b_ok = np.minimum(b_pad[ok], 0.0)  # what braking misses is rounding (_INFEASIBLE)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(dots < b_ok - _TOL, b_ok / dots, 1.0)
            scale = np.clip(np.min(ratio, axis=1), 0.0, 1.0)
            u[ok] *= scale[:, None]
        return u

    def _report(self, ids: Sequence[str], u: np.ndarray, u_nom: np.ndarray, rows: np.ndarray,
                kind: np.ndarray, other: np.ndarray, active: np.ndarray,
                infeasible: np.ndarray) -> FilterReport:
        change = np.linalg.norm(u - u_nom, axis=1)
        named = []
        for c in np.flatnonzero(active)[:_REPORTED]:
            k, who, o = int(kind[c]), ids[int(rows[c])], int(other[c])
            if k == 0:
                named.append(("pair", who, ids[o]))
            elif k == 1:
                named.append(("obstacle", who, f"obstacles.{o}" if o < len(self.obstacles)
                              else "lost vehicle"))
            else:
                named.append(("wall", who, _FACES[o]))
        return FilterReport(float(change.max()), int((change > 1e-9).sum()), tuple(named),
                            int(active.sum()),
                            tuple(ids[r] for r in np.flatnonzero(infeasible)))


def _hildreth(u0: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Project each row of ``u0`` ((V, 3)) onto ``{u : a_m . u >= b_m}`` ((V, M, 3), (V, M)):
    Hildreth's dual coordinate ascent, the vehicles still unconverged at once; padding rows
    are ``a = 0, b < 0``."""
    u = u0.copy()
    lam = np.zeros(b.shape)
    norm2 = np.einsum("vmd,vmd->vm", a, a)
    norm2 = np.where(norm2 > 0, norm2, 1.0)
    todo = np.arange(len(u))
    for _ in range(_SWEEPS):
        uu, ll, aa, bb, nn = u[todo], lam[todo], a[todo], b[todo], norm2[todo]
        for m in range(b.shape[1]):
            am = aa[:, m]
            step = (bb[:, m] - np.einsum("vd,vd->v", am, uu)) / nn[:, m]
            delta = np.maximum(-ll[:, m], step)
            ll[:, m] += delta
            uu += delta[:, None] * am
        u[todo], lam[todo] = uu, ll
        open_ = (np.einsum("vmd,vd->vm", aa, uu) < bb - _CONVERGED).any(axis=1)
        if not open_.any():
            break
        todo = todo[open_]
    return u


def _normalized(v: np.ndarray, norm: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``v`` ((P, 3), norms ``norm``) as unit vectors; a zero row takes ``fallback``'s
    direction, or else x."""
    ok = norm > 1e-9
    if ok.all():
        return v / norm[:, None]
    out = np.tile([1.0, 0.0, 0.0], (len(v), 1))
    fb = np.linalg.norm(fallback, axis=1)
    use = ~ok & (fb > 1e-9)
    out[use] = fallback[use] / fb[use, None]
    out[ok] = v[ok] / norm[ok, None]
    return out


def _keep_braking_feasible(path: np.ndarray, normal: np.ndarray, proj: np.ndarray,
                           prev: np.ndarray, limit: np.ndarray, offset: np.ndarray | None = None,
                           prev_offset: np.ndarray | None = None) -> None:
    """Where the closest-approach plane would not admit braking (some check time of the
    braking ``path`` (P, K, 3) closer than ``limit`` to it) but the last step's plane (``prev``
    normals, NaN rows: none) admits more, use the last step's: in place on ``normal``, ``proj``
    (P, K) and ``offset``; ``limit`` (P, K) m. That keeps braking feasible from step to step
    (module docstring)."""
    worst = (proj - limit).min(axis=1)
    use = (worst < 0) & np.isfinite(prev[:, 0])
    if not use.any():
        return
    cand = np.einsum("pkd,pd->pk", path[use], prev[use])
    if prev_offset is not None:
        cand = cand - prev_offset[use, None]
    better = (cand - limit[use]).min(axis=1) > worst[use]
    rows = np.flatnonzero(use)[better]
    normal[rows] = prev[rows]
    proj[rows] = cand[better]
    if offset is not None and prev_offset is not None:
        offset[rows] = prev_offset[rows]
