"""The compiled cost matrix of large swarms is numpy's to rounding, and the allocation on it is
the optimum of Eq. (3) all the same."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from gcs.formation.allocation import FAST_MIN_N, Allocator, assignment_cost, cost_matrix


def _numpy_cost(q: np.ndarray, f: np.ndarray, b: np.ndarray) -> np.ndarray:
    p = q - b
    return np.maximum((p * p).sum(1)[:, None] + (f * f).sum(1)[None, :] - 2.0 * (p @ f.T), 0)


def test_large_cost_matrix_matches_numpy_and_keeps_nan():
    rng = np.random.default_rng(3)
    q = rng.normal(0.0, 15.0, (FAST_MIN_N + 7, 3))
    f = rng.normal(0.0, 15.0, (FAST_MIN_N + 7, 3))
    b = q.mean(axis=0)
    m = cost_matrix(q, f, b)
    np.testing.assert_allclose(m, _numpy_cost(q, f, b), rtol=1e-12, atol=1e-9)
    assert m.min() >= 0.0
    q[4] = math.nan
    m = cost_matrix(q, f, b)
    assert np.isnan(m[4]).all() and np.isfinite(np.delete(m, 4, axis=0)).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_allocation_on_the_large_cost_matrix_is_optimal(seed: int):
    rng = np.random.default_rng(seed)
    n = FAST_MIN_N + 50
    q, f = rng.uniform(-20.0, 20.0, (n, 3)), rng.uniform(-20.0, 20.0, (n, 3))
    m = cost_matrix(q, f, q.mean(axis=0))
    rows, cols = linear_sum_assignment(m)
    res = Allocator("lap").step(m)
    assert assignment_cost(m, res.assign) == pytest.approx(float(m[rows, cols].sum()),
                                                           rel=1e-12)
