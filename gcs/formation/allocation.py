"""Slot allocation, Eq. (3): which vehicle flies which formation slot.

The cost of giving slot j to vehicle i is ``M_ij = ||q_i - (q^f_j + B)||^2`` (slots placed on the
barycenter ``B``, as in the paper's cost J; NOTES.md: the printed ``M_ij`` drops ``B``). Eq. (3) is
the linear assignment problem. Its constraint matrix is totally unimodular, so two exact solvers
give the same optimum:

- ``"ilp"``: the paper's integer linear program, solved by HiGHS through ``scipy.optimize.milp``;
- ``"lap"``: a linear-assignment solver, orders of magnitude faster. The default. Below
  ``FAST_MIN_N`` vehicles, or without numba, it is ``scipy.optimize.linear_sum_assignment`` (a
  shortest augmenting path / Jonker-Volgenant method). From ``FAST_MIN_N`` on it is an auction
  (Bertsekas, epsilon-scaling) whose prices seed an exact Jonker-Volgenant finish, compiled by
  numba: scipy's solver takes 0.2-0.6 s on 1000 vehicles right after the formation turns (every
  vehicle far from its new slot), this route 50-90 ms. It is exact, not a heuristic: it returns
  only an assignment whose dual certificate it has checked (LP duality, see :func:`_solve_fast`),
  and falls back to scipy otherwise. docs/allocation.md has the measurements.

Equal or nearly equal allocations must not flip from step to step (the paper's Fig. 4, which it
handles by warm-starting the ILP at the previous solution). :class:`Allocator` keeps the previous
allocation unless the new optimum is better by more than a tolerance; this is solver-independent
and stronger than a warm start, which only breaks exact ties.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp

__all__ = [
    "FAST_MIN_N",
    "AllocationResult",
    "Allocator",
    "assignment_cost",
    "cost_matrix",
    "fast_backend",
    "solve",
    "warm_up",
]

Method = Literal["lap", "ilp"]

FAST_MIN_N = 200  # vehicles; below, scipy's solver takes at most ~10 ms even after a turn


def cost_matrix(positions: np.ndarray, slots: np.ndarray, barycenter: np.ndarray) -> np.ndarray:
    """Eq. (3) cost ``M_ij = ||q_i - (q^f_j + B)||^2``, (N, N) m^2.

    ``positions``: (N, 3) m, ENU; ``slots``: (N, 3) m, centred; ``barycenter``: (3,) m.
    Computed as ``|p|^2 + |f|^2 - 2 p.f`` with ``p = q - B``: from ``FAST_MIN_N`` vehicles in
    one compiled pass over the matrix (numpy's five passes over 8 MB take 15-20 ms at N = 1000,
    every step, in the allocation's worker thread), below with one matrix product (the same
    numbers to rounding: the product's fused multiply-adds differ in the last bit).
    """
    p = positions - barycenter
    pp, ff = (p * p).sum(1), (slots * slots).sum(1)
    kernel = _cost_kernel() if len(p) >= FAST_MIN_N else None
    if kernel is not None:
        m = np.empty((len(p), len(slots)))
        kernel(np.ascontiguousarray(p, dtype=np.float64), pp,
               np.ascontiguousarray(slots, dtype=np.float64), ff, m)
        return m
    m = pp[:, None] + ff[None, :] - 2.0 * (p @ slots.T)
    np.maximum(m, 0.0, out=m)
    return m


def _cost_into(p: np.ndarray, pp: np.ndarray, slots: np.ndarray, ff: np.ndarray,
               out: np.ndarray) -> None:
    """``out[i, j] = max(pp[i] + ff[j] - 2 p_i.f_j, 0)``: :func:`cost_matrix` in one pass."""
    n, m = out.shape
    for i in range(n):
        p0, p1, p2, a = p[i, 0], p[i, 1], p[i, 2], pp[i]
        for j in range(m):
            c = (a + ff[j]) - 2.0 * (p0 * slots[j, 0] + p1 * slots[j, 1] + p2 * slots[j, 2])
            out[i, j] = 0.0 if c < 0.0 else c  # NaN stays NaN, as numpy's maximum


@functools.lru_cache(maxsize=1)
def _cost_kernel() -> object | None:
    """:func:`_cost_into` compiled by numba (None without numba: numpy then)."""
    try:
        import numba  # on first use: needed (and compiled) only from FAST_MIN_N vehicles on
    except ImportError:
        return None
    return numba.njit(cache=True, nogil=True)(_cost_into)


def assignment_cost(cost: np.ndarray, assign: np.ndarray) -> float:
    """Total cost of ``assign`` (vehicle i -> slot ``assign[i]``)."""
    return float(cost[np.arange(len(assign)), assign].sum())


def _solve_scipy(cost: np.ndarray) -> np.ndarray:
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(rows), dtype=np.intp)
    out[rows] = cols
    return out


def _solve_lap(cost: np.ndarray, hint: np.ndarray | None = None,
               duals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The ``"lap"`` method: the compiled auction + exact finish from ``FAST_MIN_N`` vehicles
    when numba is there and the solve certifies, else scipy's solver (same optimum). Returns
    the assignment and, from the fast route, the slot duals that certify it (else None)."""
    if len(cost) >= FAST_MIN_N:
        kernels = fast_backend()
        if kernels is not None:
            out = _solve_fast(cost, kernels, hint, duals)
            if out is not None:
                return out
    return _solve_scipy(cost), None


# --- The fast exact route: kernels -------------------------------------------------------------
# Plain Python on numpy arrays, written so that numba compiles them (no calls between kernels,
# no Python objects); run uncompiled they are slow but correct, which the tests use. Costs are
# minimised; ``v`` are the column (slot) duals, ``prices = -v`` in the auction's words, and a
# row's dual is implicit: ``u_i = C[i, x_i] - v[x_i]`` for an assigned row.


def _auction_phase(cost: np.ndarray, prices: np.ndarray, owner: np.ndarray,
                   assigned: np.ndarray, eps: float, max_bids: int) -> int:
    """One epsilon phase of the Gauss-Seidel forward auction: every unassigned row bids for its
    cheapest column under ``cost + prices``, raising that price by its margin over the second
    cheapest plus ``eps`` (so each row ends within ``eps`` of its best). Returns the bids made,
    or -1 past ``max_bids`` (the caller then falls back to scipy)."""
    n = cost.shape[0]
    queue = np.empty(n, np.int64)
    head = 0
    count = 0
    for i in range(n):
        if assigned[i] < 0:
            queue[(head + count) % n] = i
            count += 1
    bids = 0
    while count > 0:
        if bids >= max_bids:
            return -1
        i = queue[head]
        head = (head + 1) % n
        count -= 1
        best = np.inf
        second = np.inf
        jbest = 0
        for j in range(n):
            c = cost[i, j] + prices[j]
            if c < second:  # rarely true: one predictable comparison per column
                if c < best:
                    second = best
                    best = c
                    jbest = j
                else:
                    second = c
        prices[jbest] += second - best + eps
        prev = owner[jbest]
        owner[jbest] = i
        assigned[i] = jbest
        if prev >= 0:
            assigned[prev] = -1
            queue[(head + count) % n] = prev
            count += 1
        bids += 1
    return bids


def _keep_tight(cost: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray) -> int:
    """Keep row i's column ``x[i]`` only where it is exactly the row's minimum of ``cost - v``
    (and not already taken); free the others (``x[i] = -1``). Fills ``y`` (column -> row).
    Afterwards ``(u, v)`` is dual feasible with every kept pair tight. Returns the kept count."""
    n = cost.shape[0]
    for j in range(n):
        y[j] = -1
    kept = 0
    for i in range(n):
        xi = x[i]
        if xi < 0:
            continue
        r0 = cost[i, xi] - v[xi]
        tight = True
        for j in range(n):
            if cost[i, j] - v[j] < r0:
                tight = False
                break
        if tight and y[xi] < 0:
            y[xi] = i
            kept += 1
        else:
            x[i] = -1
    return kept


def _augment_free_rows(cost: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray) -> int:
    """Jonker-Volgenant augmentation (dense Dijkstra on reduced costs) for every free row,
    keeping ``v`` dual feasible and the assignment tight; the result is optimal. With duals
    close to the optimum the shortest paths are short. Returns the columns scanned."""
    n = cost.shape[0]
    dist = np.empty(n)
    pred = np.empty(n, np.int64)
    done = np.zeros(n, np.bool_)
    scanned = np.empty(n, np.int64)
    scans = 0
    for i0 in range(n):
        if x[i0] >= 0:
            continue
        for j in range(n):
            dist[j] = cost[i0, j] - v[j]
            pred[j] = i0
            done[j] = False
        nscan = 0
        sink = -1
        mu = 0.0
        while True:
            m = np.inf
            jm = -1
            for j in range(n):
                if not done[j] and dist[j] < m:
                    m = dist[j]
                    jm = j
            if jm < 0:  # pragma: no cover - finite costs always reach a free column
                return -1
            done[jm] = True
            scanned[nscan] = jm
            nscan += 1
            if y[jm] < 0:
                sink = jm
                mu = m
                break
            i = y[jm]
            base = m - (cost[i, jm] - v[jm])
            for j in range(n):
                if not done[j]:
                    nd = base + cost[i, j] - v[j]
                    if nd < dist[j]:
                        dist[j] = nd
                        pred[j] = i
        scans += nscan
        for t in range(nscan):
            j = scanned[t]
            v[j] += dist[j] - mu
        j = sink
        while True:
            i = pred[j]
            nxt = x[i]
            x[i] = j
            y[j] = i
            if i == i0:
                break
            j = nxt
    return scans


def _certify(cost: np.ndarray, v: np.ndarray, x: np.ndarray, tol: float) -> bool:
    """LP duality check of ``x``: with ``u_i = C[i, x_i] - v[x_i]`` every reduced cost
    ``C_ij - u_i - v_j`` is >= ``-tol`` (m^2) and ``x`` is a permutation."""
    n = cost.shape[0]
    seen = np.zeros(n, np.bool_)
    for i in range(n):
        xi = x[i]
        if xi < 0 or seen[xi]:
            return False
        seen[xi] = True
        ui = cost[i, xi] - v[xi]
        for j in range(n):
            if cost[i, j] - v[j] - ui < -tol:
                return False
    return True


class FastKernels(NamedTuple):
    """The four kernels of :func:`_solve_fast`, compiled (numba) or plain Python (tests)."""

    auction_phase: object
    keep_tight: object
    augment_free_rows: object
    certify: object


PYTHON_KERNELS = FastKernels(_auction_phase, _keep_tight, _augment_free_rows, _certify)


@functools.lru_cache(maxsize=1)
def fast_backend() -> FastKernels | None:
    """The kernels compiled by numba (once per process; numba keeps the machine code in
    ``__pycache__``), or None when numba cannot be imported: ``"lap"`` then uses scipy's
    solver only. Imported here, on first use, because importing numba costs ~0.4 s and only
    swarms of ``FAST_MIN_N`` vehicles or more need it."""
    try:
        import numba  # on first use: ~0.4 s, needed only from FAST_MIN_N vehicles on
    except ImportError:
        return None
    # nogil: gcs start solves the allocation in a worker thread beside the control loop.
    jit = numba.njit(cache=True, nogil=True)
    return FastKernels(*(jit(f) for f in PYTHON_KERNELS))


def warm_up() -> bool:
    """Compile the fast route now (a few seconds the first time on a machine, ~0.5 s once
    cached) rather than on the first large allocation. Returns whether it is available."""
    kernels = fast_backend()
    if kernels is None:
        return False
    rng = np.random.default_rng(0)
    _solve_fast(rng.uniform(0.0, 1.0, (8, 8)), kernels, np.arange(8), np.zeros(8))
    cost_matrix(rng.uniform(0.0, 1.0, (FAST_MIN_N, 3)), np.zeros((FAST_MIN_N, 3)), np.zeros(3))
    return True


# Auction schedule: epsilon from a tenth of the cost range down to 1e-8 of it, divided by 4 per
# phase (measured in bench/bench_allocation.py; smaller final epsilons leave fewer rows for the
# exact finish, which matters on near-degenerate cases such as a line turning 90 degrees).
_EPS_START, _EPS_FINAL, _EPS_DIVISOR = 0.1, 1e-8, 4.0
# Take the hint's route when it leaves at most this share of rows free: with zero duals (only
# the previous allocation known) the free rows' shortest paths are long, with the previous
# solve's duals (flying towards the slots, step after step) they are short.
_HINT_FREE_MAX, _WARM_FREE_MAX = 0.05, 0.5
_MAX_BIDS_PER_ROW = 500  # per phase; past it, scipy (never seen; a guard against price wars)
_CERTIFY_REL = 1e-9  # of the cost range: the dual check tolerates only rounding


def _solve_fast(cost: np.ndarray, kernels: FastKernels, hint: np.ndarray | None,
                duals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Exact Eq. (3) by auction + Jonker-Volgenant finish: ``(assign, v)`` with ``v`` the slot
    duals (m^2) that certify it, or None where scipy should solve it.

    1. With a ``hint`` (the previous allocation) whose pairs are still exactly the cheapest
       under ``duals`` (the previous solve's; else zero) for all but a few vehicles (steady
       flight, or flying towards the slots), those pairs are kept and only the rest augmented;
       else the same with every vehicle's nearest slot, if few of them clash.
    2. Otherwise an epsilon-scaling auction gives every vehicle a slot within ``eps`` of its
       cheapest under the prices; its prices (negated: the slot duals ``v``) start the finish.
    3. The finish keeps the pairs that are exactly tight and runs Jonker-Volgenant shortest
       augmenting paths for the others; it keeps ``v`` dual feasible, so the result is optimal.
    4. The dual certificate is checked on the full matrix (:func:`_certify`); by LP duality no
       assignment is cheaper. It cannot fail unless a kernel is wrong; then scipy solves.
    """
    n = cost.shape[0]
    if n <= 1:
        return np.zeros(n, dtype=np.intp), cost.min(axis=0) if n else np.zeros(0)
    c = np.ascontiguousarray(cost, dtype=np.float64)
    lo, hi = float(c.min()), float(c.max())
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    span = hi - lo
    if span == 0.0:  # every assignment costs the same
        return np.arange(n, dtype=np.intp), np.zeros(n)
    y = np.full(n, -1, np.int64)
    x = None
    if hint is not None and len(hint) == n:
        warm = duals is not None and len(duals) == n and bool(np.all(np.isfinite(duals)))
        v = np.array(duals, dtype=np.float64) if warm else np.zeros(n)
        x = np.asarray(hint, dtype=np.int64).copy()
        kept = kernels.keep_tight(c, v, x, y)
        if n - kept > (_WARM_FREE_MAX if warm else _HINT_FREE_MAX) * n:
            x = None  # the formation turned: the hint is far off
    if x is None:
        # Every vehicle to its nearest slot is optimal when no two share one (a circle turning):
        # with zero duals those pairs are tight, the few clashes are augmented.
        v = np.zeros(n)
        x = np.argmin(c, axis=1).astype(np.int64)
        if n - kernels.keep_tight(c, v, x, y) > _HINT_FREE_MAX * n:
            x = None
    if x is None:
        prices = np.zeros(n)
        eps, eps_final = _EPS_START * span, _EPS_FINAL * span
        while True:
            owner = np.full(n, -1, np.int64)
            assigned = np.full(n, -1, np.int64)
            if kernels.auction_phase(c, prices, owner, assigned, eps,
                                     _MAX_BIDS_PER_ROW * n) < 0:
                return None
            if eps <= eps_final:
                break
            eps = max(eps / _EPS_DIVISOR, eps_final)
        v = -prices
        x = assigned
        kernels.keep_tight(c, v, x, y)
    if kernels.augment_free_rows(c, v, x, y) < 0:  # pragma: no cover - see the kernel
        return None
    if not kernels.certify(c, v, x, _CERTIFY_REL * span):  # pragma: no cover - a kernel bug
        return None
    return x.astype(np.intp), v


def _solve_ilp(cost: np.ndarray) -> np.ndarray:
    """Eq. (3) as printed: binary v_ij, each row and each column summing to one (HiGHS)."""
    n = cost.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    eye = sparse.identity(n, format="csr")
    ones = sparse.csr_matrix(np.ones((1, n)))
    a_rows = sparse.kron(eye, ones)  # sum_j v_ij = 1
    a_cols = sparse.kron(ones, eye)  # sum_i v_ij = 1
    a = sparse.vstack([a_rows, a_cols]).tocsr()
    res = milp(
        c=cost.ravel(),
        constraints=LinearConstraint(a, lb=1.0, ub=1.0),
        integrality=np.ones(n * n),
        bounds=Bounds(0.0, 1.0),
    )
    if res.x is None:  # pragma: no cover - Eq. (3) always has a solution
        raise RuntimeError(f"ILP allocation failed: {res.message}")
    v = res.x.reshape(n, n)
    return np.argmax(v, axis=1).astype(np.intp)


def solve(cost: np.ndarray, method: Method = "lap", hint: np.ndarray | None = None
          ) -> np.ndarray:
    """Optimal assignment for a square cost matrix; ``out[i]`` is vehicle i's slot.

    ``hint``: a guess of the answer (the previous allocation), which the ``"lap"`` method uses
    to skip work in steady flight; it never changes the optimum, only the time to find it.
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
        raise ValueError(f"cost matrix must be square, got shape {cost.shape}")
    if method == "lap":
        return _solve_lap(cost, hint)[0]
    if method == "ilp":
        return _solve_ilp(cost)
    raise ValueError(f"unknown allocation method {method!r} (expected 'lap' or 'ilp')")


@dataclass(frozen=True)
class AllocationResult:
    assign: np.ndarray  # (N,) slot of each vehicle
    cost: float  # m^2, cost of ``assign``
    optimal_cost: float  # m^2, the optimum of Eq. (3) this step
    changed: bool  # assign differs from the previous step's (same N)
    # (N,) m^2, slot duals certifying the optimum (the fast "lap" route only, else None); given
    # back to the allocator (step, commit) they make the next step's solve short.
    duals: np.ndarray | None = None


class Allocator:
    """Eq. (3) at every control step, with hysteresis against flip-flopping (Fig. 4).

    ``margin_m2``: keep the previous allocation while its cost exceeds the optimum by no more
    than ``margin_m2`` (m^2, absolute) plus ``rel_margin`` times the optimum. When N changes the
    previous allocation is meaningless and a fresh optimum is taken. ``frozen`` keeps the first
    allocation whatever happens (the paper's Fig. 1 "keeping positions" case; for comparison).
    """

    def __init__(
        self,
        method: Method = "lap",
        margin_m2: float = 1e-3,
        rel_margin: float = 1e-3,
        frozen: bool = False,
    ):
        if method not in ("lap", "ilp"):
            raise ValueError(f"unknown allocation method {method!r} (expected 'lap' or 'ilp')")
        self.method: Method = method
        self.margin_m2 = margin_m2
        self.rel_margin = rel_margin
        self.frozen = frozen  # keep the first allocation for good (the Fig. 1 baseline)
        self._prev: np.ndarray | None = None
        self._duals: np.ndarray | None = None  # of the last optimum: a warm start, never needed

    def reset(self) -> None:
        self._prev = None
        self._duals = None

    @property
    def previous(self) -> np.ndarray | None:
        return self._prev

    def step(self, cost: np.ndarray) -> AllocationResult:
        """Allocate for this step's cost matrix ((N, N) m^2) and keep the result."""
        res = self.propose(cost)
        self.commit(res.assign, res.duals)
        return res

    def propose(self, cost: np.ndarray, prev: np.ndarray | None = None) -> AllocationResult:
        """The allocation :meth:`step` would choose, without keeping it. ``prev`` defaults to
        the allocation in use; safe to call from a worker thread: it reads the allocation in
        use and writes only the warm start (the last duals, one reference swapped at once),
        which changes how long the next solve takes, never its result."""
        prev = self._prev if prev is None else prev
        hint = prev if prev is not None and len(prev) == len(cost) else None
        cost = np.asarray(cost, dtype=float)
        if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
            raise ValueError(f"cost matrix must be square, got shape {cost.shape}")
        if self.method == "lap":
            best, duals = _solve_lap(cost, hint, self._duals)
            if duals is not None:
                self._duals = duals
        else:
            best, duals = solve(cost, self.method), None
        best_cost = assignment_cost(cost, best)
        if self.frozen and prev is not None and len(prev) == len(cost):
            return AllocationResult(prev, assignment_cost(cost, prev), best_cost, changed=False,
                                    duals=duals)
        if prev is not None and len(prev) == len(best):
            prev_cost = assignment_cost(cost, prev)
            if prev_cost <= best_cost + self.margin_m2 + self.rel_margin * best_cost:
                return AllocationResult(prev, prev_cost, best_cost, changed=False, duals=duals)
            return AllocationResult(best, best_cost, best_cost,
                                    changed=bool(np.any(prev != best)), duals=duals)
        return AllocationResult(best, best_cost, best_cost, changed=prev is not None,
                                duals=duals)

    def commit(self, assign: np.ndarray, duals: np.ndarray | None = None) -> None:
        """Make ``assign`` the allocation in use (``duals``: ``AllocationResult.duals``, to warm
        the next solve; :meth:`propose` keeps them already)."""
        self._prev = np.asarray(assign, dtype=np.intp)
        if duals is not None:
            self._duals = duals
