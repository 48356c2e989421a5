"""Eq. (3): the ILP and the linear assignment agree; hysteresis stops flip-flopping (Fig. 4)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gcs.formation.allocation import Allocator, assignment_cost, cost_matrix, solve
from gcs.formation.shapes import formation


def test_ilp_and_lap_same_cost_on_1000_random_instances() -> None:
    rng = np.random.default_rng(1234)
    worst = 0.0
    for trial in range(1000):
        n = 1 + trial % 60
        q = rng.uniform(-5.0, 5.0, (n, 3))
        f = formation(
            str(rng.choice(["arrow", "grid", "circle", "line"])),
            n,
            rng.uniform(-np.pi, np.pi),
            rng.uniform(0.2, 1.0),
        )
        m = cost_matrix(q, f, q.mean(axis=0))
        c_lap = assignment_cost(m, solve(m, "lap"))
        c_ilp = assignment_cost(m, solve(m, "ilp"))
        worst = max(worst, abs(c_lap - c_ilp) / max(1.0, c_lap))
    assert worst < 1e-7


def test_brute_force_optimum_small() -> None:
    rng = np.random.default_rng(7)
    for n in range(1, 7):
        for _ in range(5):
            m = rng.uniform(0, 10, (n, n))
            best = min(sum(m[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n)))
            for method in ("lap", "ilp"):
                a = solve(m, method)
                assert sorted(a) == list(range(n))
                assert assignment_cost(m, a) == pytest.approx(best)


def test_cost_matrix_places_slots_on_barycenter() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 3))
    f = formation("arrow", 5, 0.3, 0.6)
    b = q.mean(axis=0)
    m = cost_matrix(q, f, b)
    direct = ((q[:, None, :] - (f[None, :, :] + b)) ** 2).sum(-1)
    assert np.allclose(m, direct)


def test_equal_cost_allocations_do_not_flip() -> None:
    """Fig. 4: two allocations of equal cost. Whichever the solver returns, the allocator keeps
    the previous one step after step, even as the tie is perturbed within the margin."""
    slots = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    q = np.array([[0.0, 1.0, 0], [0.0, -1.0, 0]])  # both allocations cost the same
    alloc = Allocator("lap", margin_m2=1e-3)
    first = alloc.step(cost_matrix(q, slots, np.zeros(3))).assign.copy()
    rng = np.random.default_rng(3)
    for _ in range(200):
        jitter = rng.normal(0, 1e-5, q.shape)
        res = alloc.step(cost_matrix(q + jitter, slots, np.zeros(3)))
        assert np.array_equal(res.assign, first)
        assert not res.changed


def test_better_allocation_is_taken() -> None:
    slots = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    alloc = Allocator("ilp", margin_m2=1e-3)
    q = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    assert list(alloc.step(cost_matrix(q, slots, np.zeros(3))).assign) == [0, 1]
    q_swapped = q[::-1].copy()
    res = alloc.step(cost_matrix(q_swapped, slots, np.zeros(3)))
    assert list(res.assign) == [1, 0] and res.changed


def test_frozen_allocator_keeps_first() -> None:
    slots = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    alloc = Allocator("lap", frozen=True)
    q = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    alloc.step(cost_matrix(q, slots, np.zeros(3)))
    res = alloc.step(cost_matrix(q[::-1].copy(), slots, np.zeros(3)))
    assert list(res.assign) == [0, 1] and res.cost > res.optimal_cost


def test_n_change_restarts() -> None:
    alloc = Allocator("lap")
    q = np.random.default_rng(0).normal(size=(4, 3))
    alloc.step(cost_matrix(q, formation("arrow", 4, 0, 0.6), q.mean(0)))
    res = alloc.step(cost_matrix(q[:3], formation("arrow", 3, 0, 0.6), q[:3].mean(0)))
    assert sorted(res.assign) == [0, 1, 2]


def test_bad_input() -> None:
    with pytest.raises(ValueError):
        solve(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        Allocator("greedy")  # type: ignore[arg-type]


def test_offloop_allocation_matches_synchronous_and_drops_stale_results() -> None:
    """gcs start's large-swarm path: Planner.allocate (in a worker) + adopt gives the same
    allocation as a synchronous step; a result for another set of vehicles is dropped."""
    from gcs.formation.planner import Planner, PlannerConfig

    rng = np.random.default_rng(4)
    n = 30
    q = formation("arrow", n, 0.0, 0.6) + rng.normal(0, 0.05, (n, 3))
    ids = [f"v{i}" for i in range(n)]
    goal_ahead, goal_behind = np.array([10.0, 0, 0]), np.array([-10.0, 0, 0])
    sync, offloop = Planner(PlannerConfig()), Planner(PlannerConfig())
    sync.step(q, goal_ahead, ids)
    offloop.step(q, goal_ahead, ids, allocate=False)  # no allocation yet: solved in the step
    assert np.array_equal(sync.allocator.previous, offloop.allocator.previous)
    # The goal jumps behind: the synchronous planner reallocates at once ...
    s = sync.step(q, goal_behind, ids)
    assert s.reallocated
    # ... the off-loop one keeps its allocation until the worker's result is adopted.
    before = offloop.allocator.previous.copy()
    kept = offloop.step(q, goal_behind, ids, allocate=False)
    assert np.array_equal(kept.assign, before) and not kept.reallocated
    key, result = offloop.allocate(q, goal_behind, ids)
    assert offloop.adopt(key, result)
    after = offloop.step(q, goal_behind, ids, allocate=False)
    assert after.reallocated and np.array_equal(after.assign, s.assign)
    # A result computed for other vehicles (one was lost meanwhile) is stale: dropped.
    key, result = offloop.allocate(q[:-1], goal_ahead, ids[:-1])
    assert not offloop.adopt(key, result)
