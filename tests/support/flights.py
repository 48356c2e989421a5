"""Velocity set-point histories for estimator tests and benches (m/s, world ENU)."""

from __future__ import annotations

import numpy as np

__all__ = ["curving_commands"]


def curving_commands(n: int, steps: int, rng: np.random.Generator, dt: float,
                     vmax: float = 0.5) -> np.ndarray:
    """(steps, n, 3) set points, one every ``dt`` s: curves whose turn rate and speed change
    every 1-3 s, a slow vertical weave, saturated at ``vmax``."""
    heading = rng.uniform(-np.pi, np.pi, n)
    rate, speed = rng.uniform(-1, 1, n), rng.uniform(0.2, vmax, n)
    change = rng.uniform(1, 3, n)
    out = np.zeros((steps, n, 3))
    for k in range(steps):
        t = k * dt
        due = t >= change
        if due.any():
            rate[due] = rng.uniform(-1.2, 1.2, due.sum())
            speed[due] = rng.uniform(0.1, vmax, due.sum())
            change[due] = t + rng.uniform(1, 3, due.sum())
        heading += rate * dt
        out[k, :, 0], out[k, :, 1] = speed * np.cos(heading), speed * np.sin(heading)
        out[k, :, 2] = 0.15 * np.sin(0.7 * t + np.arange(n))
    norm = np.linalg.norm(out, axis=2, keepdims=True)
    return out * np.minimum(1.0, vmax / np.maximum(norm, 1e-12))
