"""Safety and formation figures of a swarm snapshot (the paper's Figs. 9-11). Pure numpy."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

__all__ = ["min_separation", "min_separation_series"]

_DENSE = 300


def min_separation(positions: np.ndarray) -> float:
    """Smallest distance between two vehicles (m), inf for fewer than two. (N, 3) m, ENU."""
    q = np.asarray(positions, dtype=float)
    if len(q) < 2:
        return float("inf")
    if len(q) <= 64:
        return min_separation_series(q[None])
    if len(q) <= _DENSE:
        return float(pdist(q).min())
    d, _ = cKDTree(q).query(q, k=2)
    return float(d[:, 1].min())


def min_separation_series(positions: np.ndarray) -> float:
    """Smallest vehicle distance over several snapshots, (S, N, 3) m -> m."""
    q = np.asarray(positions, dtype=float)
    n = q.shape[1]
    if n < 2:
        return float("inf")
    if n > 64:
        return min(min_separation(snap) for snap in q)
    diff = q[:, :, None, :] - q[:, None, :, :]
    d2 = (diff * diff).sum(-1)
    iu = np.triu_indices(n, 1)
    return float(np.sqrt(d2[:, iu[0], iu[1]].min()))
