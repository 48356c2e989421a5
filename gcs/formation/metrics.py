"""Safety and formation figures of a swarm snapshot (the paper's Figs. 9-11). Pure numpy."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from gcs.formation.obstacles import Obstacle, Room

__all__ = ["min_separation", "min_separation_series", "obstacle_distance", "wall_distance"]

_DENSE = 64  # up to this many vehicles all pairs are compared at once; above, a k-d tree


def min_separation(positions: np.ndarray) -> float:
    """Smallest distance between two vehicles (m), inf for fewer than two. (N, 3) m, ENU."""
    return min_separation_series(np.asarray(positions, dtype=float)[None])


def min_separation_series(positions: np.ndarray) -> float:
    """Smallest vehicle distance over several snapshots, (S, N, 3) m -> m."""
    q = np.asarray(positions, dtype=float)
    n = q.shape[1]
    if n < 2:
        return float("inf")
    if n > _DENSE:
        return float(min(cKDTree(snap).query(snap, k=2)[0][:, 1].min() for snap in q))
    diff = q[:, :, None, :] - q[:, None, :, :]
    d2 = (diff * diff).sum(-1)
    iu = np.triu_indices(n, 1)
    return float(np.sqrt(d2[:, iu[0], iu[1]].min()))


def obstacle_distance(positions: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Each vehicle's distance to its nearest obstacle surface, (N,) m (inf without any)."""
    d = np.full(len(positions), np.inf)
    for obs in obstacles:
        d = np.minimum(d, obs.distance_normal(positions)[0])
    return d


def wall_distance(positions: np.ndarray, room: Room | None) -> np.ndarray:
    """Each vehicle's distance to the nearest wall or the ceiling, (N,) m. The floor is left
    out: it is where vehicles take off and land."""
    if room is None:
        return np.full(len(positions), np.inf)
    return np.delete(room.faces(positions)[0], 2, axis=1).min(axis=1)
