"""Many spheres at once (lost vehicles): the same forces and distances as one by one."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.formation.controller import Gains, obstacle_forces
from gcs.formation.obstacles import Box, Sphere, sphere_distances


def _one_by_one(positions: np.ndarray, goal: np.ndarray, obstacles: list, gains: Gains):
    rep = np.zeros_like(positions)
    rot = np.zeros_like(positions)
    d_min = np.full(len(positions), np.inf)
    for obs in obstacles:  # each obstacle alone, then summed: the law of Eq. (6) per obstacle
        r, w, d = obstacle_forces(positions, goal, [obs], gains)
        rep += r
        rot += w
        d_min = np.minimum(d_min, d)
    return rep, rot, d_min


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 30))
def test_spheres_at_once_equal_one_by_one(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0, 6, size=(25, 3))
    goal = np.array([5.0, 5.0, 1.5])
    spheres = [Sphere(tuple(rng.uniform(0, 6, 3)), 0.15,
                      influence=None if k % 2 else 0.6) for k in range(m)]
    spheres.append(Sphere(tuple(positions[3]), 0.15))  # a vehicle on a centre: the +x normal
    mixed = [*spheres, Box((2.0, 2.0, 0.0), (2.5, 2.5, 2.0))]
    gains = Gains()
    got = obstacle_forces(positions, goal, mixed, gains)
    want = _one_by_one(positions, goal, mixed, gains)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_sphere_distances_match_each_sphere() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, size=(10, 3))
    spheres = [Sphere((0.0, 0.0, 0.0), 0.2), Sphere(tuple(q[4]), 0.1)]
    d, n = sphere_distances(q, spheres)
    for c, s in enumerate(spheres):
        ds, ns = s.distance_normal(q)
        np.testing.assert_allclose(d[:, c], ds)
        np.testing.assert_allclose(n[:, c], ns)
