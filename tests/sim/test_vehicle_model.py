"""Eq. (8): steady-state gain, dead time, second-order response, determinism, ground contact."""

from __future__ import annotations

import numpy as np
import pytest

from sim.vehicle_model import ModelParams, VehicleModel, noisy_positions


def test_step_response_matches_eq8() -> None:
    p = ModelParams()
    m = VehicleModel(0.001, floor_z=None)
    s = m.initial(np.zeros((3, 3)))
    u = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.2]])
    v_hist = []
    for _ in range(3000):
        s = m.step(s, u)
        v_hist.append(s.velocity.copy())
    v = np.array(v_hist)
    # Steady state K_p u.
    assert np.allclose(v[-1], p.gain * u, atol=1e-4)
    # Dead time: nothing moves before theta.
    assert np.allclose(v[: int(p.dead_time_s / 0.001) - 1], 0.0)
    # Underdamped (xi = 0.64): overshoot exp(-pi xi / sqrt(1 - xi^2)) ~ 7.3%.
    overshoot = v[:, 0, 0].max() / (p.gain * 1.0) - 1
    assert overshoot == pytest.approx(np.exp(-np.pi * 0.64 / np.sqrt(1 - 0.64**2)), abs=2e-3)


def test_exact_discretization_independent_of_dt() -> None:
    u = np.array([[0.3, -0.2, 0.1]])
    out = []
    for dt in (0.001, 0.005, 0.01):
        m = VehicleModel(dt, floor_z=None)
        s = m.initial(np.zeros((1, 3)))
        for _ in range(round(1.0 / dt)):
            s = m.step(s, u)
        out.append(s.position[0])
    assert np.allclose(out[0], out[1], atol=1e-9) and np.allclose(out[0], out[2], atol=1e-9)


def test_advance_equals_repeated_step() -> None:
    m = VehicleModel(0.005)
    rng = np.random.default_rng(0)
    a = b = m.initial(rng.uniform(0, 1, (4, 3)))
    for _ in range(6):
        u = rng.normal(size=(4, 3))
        for _ in range(7):
            a = m.step(a, u)
        b, trace = m.advance(b, u, 7)
        assert np.allclose(trace[-1, 0], b.position) and np.allclose(trace[-1, 1], b.velocity)
    assert np.allclose(a.position, b.position) and np.allclose(a.velocity, b.velocity)


def test_ground_contact() -> None:
    m = VehicleModel(0.005, floor_z=0.0)
    s = m.initial(np.array([[0.0, 0.0, 0.05]]))
    for _ in range(400):
        s = m.step(s, np.array([[0.0, 0.0, -1.0]]))
    assert s.position[0, 2] == 0.0 and s.velocity[0, 2] >= 0.0


def test_noise_deterministic_for_seed() -> None:
    q = np.zeros((5, 3))
    a = noisy_positions(q, 0.01, np.random.default_rng(9))
    b = noisy_positions(q, 0.01, np.random.default_rng(9))
    assert np.array_equal(a, b) and np.std(a) > 0


def test_non_finite_command_is_hold() -> None:
    m = VehicleModel(0.005)
    s = m.step(m.initial(np.ones((1, 3))), np.array([[np.nan, np.inf, 0.0]]))
    assert np.all(np.isfinite(s.position))
