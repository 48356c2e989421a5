"""Slot allocation, Eq. (3): which vehicle flies which formation slot.

The cost of giving slot j to vehicle i is ``M_ij = ||q_i - (q^f_j + B)||^2`` (slots placed on the
barycenter ``B``, as in the paper's cost J; NOTES.md: the printed ``M_ij`` drops ``B``). Eq. (3) is
the linear assignment problem. Its constraint matrix is totally unimodular, so two exact solvers
give the same optimum:

- ``"ilp"``: the paper's integer linear program, solved by HiGHS through ``scipy.optimize.milp``;
- ``"lap"``: a linear-assignment solver (``scipy.optimize.linear_sum_assignment``, a shortest
  augmenting path / Jonker-Volgenant method), orders of magnitude faster. The default.

Equal or nearly equal allocations must not flip from step to step (the paper's Fig. 4, which it
handles by warm-starting the ILP at the previous solution). :class:`Allocator` keeps the previous
allocation unless the new optimum is better by more than a tolerance; this is solver-independent
and stronger than a warm start, which only breaks exact ties.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp

__all__ = ["AllocationResult", "Allocator", "assignment_cost", "cost_matrix", "solve"]

Method = Literal["lap", "ilp"]


def cost_matrix(positions: np.ndarray, slots: np.ndarray, barycenter: np.ndarray) -> np.ndarray:
    """Eq. (3) cost ``M_ij = ||q_i - (q^f_j + B)||^2``, (N, N) m^2.

    ``positions``: (N, 3) m, ENU; ``slots``: (N, 3) m, centred; ``barycenter``: (3,) m.
    Computed as ``|p|^2 + |f|^2 - 2 p.f`` (one matrix product) with ``p = q - B``.
    """
    p = positions - barycenter
    m = (p * p).sum(1)[:, None] + (slots * slots).sum(1)[None, :] - 2.0 * (p @ slots.T)
    np.maximum(m, 0.0, out=m)
    return m


def assignment_cost(cost: np.ndarray, assign: np.ndarray) -> float:
    """Total cost of ``assign`` (vehicle i -> slot ``assign[i]``)."""
    return float(cost[np.arange(len(assign)), assign].sum())


def _solve_lap(cost: np.ndarray) -> np.ndarray:
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(rows), dtype=np.intp)
    out[rows] = cols
    return out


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


def solve(cost: np.ndarray, method: Method = "lap") -> np.ndarray:
    """Optimal assignment for a square cost matrix; ``out[i]`` is vehicle i's slot."""
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
        raise ValueError(f"cost matrix must be square, got shape {cost.shape}")
    if method == "lap":
        return _solve_lap(cost)
    if method == "ilp":
        return _solve_ilp(cost)
    raise ValueError(f"unknown allocation method {method!r} (expected 'lap' or 'ilp')")


@dataclass(frozen=True)
class AllocationResult:
    assign: np.ndarray  # (N,) slot of each vehicle
    cost: float  # m^2, cost of ``assign``
    optimal_cost: float  # m^2, the optimum of Eq. (3) this step
    changed: bool  # assign differs from the previous step's (same N)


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

    def reset(self) -> None:
        self._prev = None

    @property
    def previous(self) -> np.ndarray | None:
        return self._prev

    def step(self, cost: np.ndarray) -> AllocationResult:
        """Allocate for this step's cost matrix ((N, N) m^2) and keep the result."""
        res = self.propose(cost)
        self.commit(res.assign)
        return res

    def propose(self, cost: np.ndarray, prev: np.ndarray | None = None) -> AllocationResult:
        """The allocation :meth:`step` would choose, without keeping it. ``prev`` defaults to
        the allocation in use; safe to call from a worker thread (it only reads)."""
        prev = self._prev if prev is None else prev
        best = solve(cost, self.method)
        best_cost = assignment_cost(cost, best)
        if self.frozen and prev is not None and len(prev) == len(cost):
            return AllocationResult(prev, assignment_cost(cost, prev), best_cost, changed=False)
        if prev is not None and len(prev) == len(best):
            prev_cost = assignment_cost(cost, prev)
            if prev_cost <= best_cost + self.margin_m2 + self.rel_margin * best_cost:
                return AllocationResult(prev, prev_cost, best_cost, changed=False)
            return AllocationResult(best, best_cost, best_cost,
                                    changed=bool(np.any(prev != best)))
        return AllocationResult(best, best_cost, best_cost, changed=prev is not None)

    def commit(self, assign: np.ndarray) -> None:
        """Make ``assign`` the allocation in use."""
        self._prev = np.asarray(assign, dtype=np.intp)
