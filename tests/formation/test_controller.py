"""The controller: Omega_ij is the gradient of phi_i; obstacle geometry; never NaN or inf."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.formation.controller import (
    Gains,
    formation_angle,
    formation_term,
    obstacle_forces,
    pair_omega,
    pair_potential,
    saturate,
    velocity_command,
)
from gcs.formation.obstacles import Box, Cylinder, Room, Sphere
from gcs.formation.shapes import formation


def _phi_i(q: np.ndarray, i: int, slots: np.ndarray, delta: float, k: float) -> float:
    """phi_i = sum_j gamma_ij + delta beta_i, with the corrected beta_i (NOTES.md)."""
    others = [j for j in range(len(q)) if j != i]
    rel = q[i] - q[others]
    l = slots[i] - slots[others]
    return float(pair_potential(rel, l, delta, k).sum())


@pytest.mark.parametrize("k", [1.0, 2.0, 0.5])
@pytest.mark.parametrize("seed", range(5))
def test_omega_is_finite_difference_gradient_of_phi(k: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, delta = 6, 0.002
    slots = formation("arrow", n, rng.uniform(-3, 3), 0.6)
    q = slots + rng.normal(0, 0.25, (n, 3)) + np.array([2.0, 1.0, 1.0])
    pairs = np.array(np.triu_indices(n, 1)).T
    total = formation_term(q, slots, pairs, delta, k, min_distance=1e-6)
    h = 1e-6
    for i in range(n):
        grad = np.zeros(3)
        for a in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, a] += h
            qm[i, a] -= h
            grad[a] = (_phi_i(qp, i, slots, delta, k) - _phi_i(qm, i, slots, delta, k)) / (2 * h)
        assert np.allclose(total[i], grad, rtol=1e-5, atol=1e-6), (i, total[i], grad)


def test_pair_term_minimum_at_desired_distance() -> None:
    """The corrected pair potential (NOTES.md: 1/beta_ij^k, not the printed constant) is
    smallest where ||q_i - q_j|| = ||l_ij||, and Omega vanishes there."""
    l = np.array([[0.6, 0.0, 0.0]])
    ds = np.linspace(0.1, 1.5, 2801)
    rel = np.column_stack([ds, np.zeros_like(ds), np.zeros_like(ds)])
    phi = pair_potential(rel, np.repeat(l, len(ds), axis=0), 0.002, 1.0)
    assert ds[np.argmin(phi)] == pytest.approx(0.6, abs=1e-3)
    # Its collision part grows without bound as the two meet (the printed constant
    # 1/beta_ijl^k would stay at delta / beta_ijl = 0.011 whatever the distance).
    close = np.array([[0.01, 0.0, 0.0], [0.05, 0.0, 0.0]])
    beta_part = pair_potential(close, np.repeat(l, 2, axis=0), 0.002, 1.0) - 0.5 * (
        (close - l) ** 2).sum(1)
    assert beta_part[1] > 1.0 and beta_part[0] > 20 * beta_part[1]
    om = pair_omega(np.array([[0.6, 0, 0]]), l, 0.002, 1.0)
    assert np.allclose(om, 0.0, atol=1e-12)


def test_coincident_vehicles_stay_finite_and_push_apart() -> None:
    slots = formation("line", 2, 0.0, 0.6)
    q = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    u, _, _ = velocity_command(
        q, slots, np.array([[0, 1]]), np.array([3.0, 1.0, 1.0]), (), None, Gains()
    )
    assert np.all(np.isfinite(u))
    assert np.linalg.norm(u[0] - u[1]) > 0.1  # they separate
    assert np.all(np.linalg.norm(u, axis=1) <= Gains().v_max + 1e-12)


OBSTACLES = [
    Sphere((3.0, 2.5, 1.0), 0.5),
    Box((1.0, 1.0, 0.0), (2.0, 1.5, 1.5)),
    Cylinder((4.0, 1.0), 0.3, 0.0, 2.0),
]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-1, 7), st.floats(-1, 6), st.floats(-1, 3)), min_size=1, max_size=12
    )
)
def test_never_nan_or_inf(points: list[tuple[float, float, float]]) -> None:
    q = np.array(points, dtype=float)
    # Pin some vehicles on surfaces, centres and on top of each other.
    q = np.concatenate(
        [
            q,
            [[3.0, 2.5, 1.0], [3.5, 2.5, 1.0], [1.0, 1.2, 0.5], [4.0, 1.0, 1.0], [4.3, 1.0, 1.0]],
            q[:1],
        ]
    )
    n = len(q)
    slots = formation("arrow", n, 0.7, 0.6)
    pairs = np.array(np.triu_indices(n, 1)).T
    room = Room((0.0, 0.0, 0.0), (6.0, 5.0, 2.0), 0.4)
    u, d_obs, d_room = velocity_command(
        q, slots, pairs, np.array([5.0, 4.0, 1.0]), OBSTACLES, room, Gains()
    )
    assert np.all(np.isfinite(u))
    assert np.all(np.linalg.norm(u, axis=1) <= Gains().v_max + 1e-9)
    assert np.all(np.isfinite(d_obs)) and np.all(np.isfinite(d_room))


@pytest.mark.parametrize("obs", OBSTACLES)
def test_distance_gradient_is_the_normal(obs) -> None:
    """Outside an obstacle, nOD is the gradient of the distance (finite differences)."""
    rng = np.random.default_rng(5)
    q = rng.uniform([0, 0, 0], [6, 5, 2], (200, 3))
    d, n = obs.distance_normal(q)
    out = d > 0.05
    h = 1e-6
    grad = np.zeros((out.sum(), 3))
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        grad[:, a] = (obs.distance_normal(q[out] + e)[0] - obs.distance_normal(q[out] - e)[0]) / (
            2 * h
        )
    assert np.allclose(grad, n[out], atol=1e-5)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_inside_points_have_negative_distance_and_exit_normal() -> None:
    box = Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    d, n = box.distance_normal(np.array([[0.9, 0.5, 0.5]]))
    assert d[0] == pytest.approx(-0.1)
    assert np.allclose(n[0], [1, 0, 0])
    s = Sphere((0.0, 0.0, 0.0), 1.0)
    d, n = s.distance_normal(np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]]))
    assert np.all(np.isfinite(n)) and d[1] == pytest.approx(-0.5)


def test_repulsion_and_rotation_directions() -> None:
    g = Gains()
    s = Sphere((0.0, 0.0, 1.0), 0.5)
    q = np.array([[-0.8, 0.0, 1.0]])  # 0.3 m from the surface, west of it
    goal_north = np.array([2.0, 0.5, 1.0])  # goal ahead and a bit to the left
    rep, rot, d = obstacle_forces(q, goal_north, [s], g)
    assert d[0] == pytest.approx(0.3)
    assert rep[0, 0] < 0 and abs(rep[0, 1]) < 1e-12  # pushed away (west)
    expected = g.k_r * (1 / 0.3 - 1 / g.d0) / 0.3**2
    assert np.linalg.norm(rep[0]) == pytest.approx(expected)
    # nOD = (-1, 0); det[nOD, goal - q] = -1 * 0.5 - 0 < 0 -> w < 0 -> rotate clockwise (+y).
    assert rot[0, 1] > 0 and rot[0, 2] == 0
    assert np.linalg.norm(rot[0]) == pytest.approx(g.k_g * math.pi * g.v_max / 0.3)
    far = np.array([[-2.0, 0.0, 1.0]])
    rep, rot, _ = obstacle_forces(far, goal_north, [s], g)
    assert np.allclose(rep, 0) and np.allclose(rot, 0)


def test_formation_angle_eq1() -> None:
    assert formation_angle(np.zeros(3), np.array([1.0, 1.0, 5.0])) == pytest.approx(math.pi / 4)
    assert formation_angle(np.zeros(3), np.array([0.0, 0.0, 5.0]), fallback=0.3) == 0.3


def test_saturate() -> None:
    u = np.array([[3.0, 4.0, 0.0], [0.1, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    s = saturate(u, 0.5)
    assert np.allclose(np.linalg.norm(s[0]), 0.5) and np.allclose(s[1], u[1])
    assert np.all(np.isfinite(s))
