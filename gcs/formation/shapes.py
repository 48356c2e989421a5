"""Formation shapes, Eq. (2): ``F(N, alpha, d) -> (N, 3)`` slot positions.

Every shape is planar (z = 0), centred on the origin (the slots' mean is 0), has its closest pair
of slots exactly ``d`` metres apart, and points along ``alpha`` (rad, counter-clockwise from the
world ENU x axis), so that ``F(N, alpha, d) = R(alpha) F(N, 0, d)``.

The arrow (the paper's Figs. 2 and 3) is built on a triangular lattice of pitch ``d``: a tip, two
arms swept back at 60 degrees from the axis and a shaft behind the tip. Lattice points are never
closer than the pitch, so the closest pair is exactly ``d`` for every N; arms and shaft grow
together, so the shape reads as an arrow from N = 3 to N = 50 and beyond.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["SHAPES", "formation", "rotation_z", "shape_template"]

_SIN60 = math.sqrt(3.0) / 2.0


def _arrow(n: int) -> np.ndarray:
    """Arrow pointing along +x with unit pitch (not centred)."""
    if n <= 2:
        return np.array([[-float(k), 0.0] for k in range(n)])
    arm = max(1, round((n - 1) / 3))
    shaft = n - 1 - 2 * arm
    pts = [(0.0, 0.0)]
    for k in range(1, arm + 1):
        pts.append((-0.5 * k, _SIN60 * k))
        pts.append((-0.5 * k, -_SIN60 * k))
    pts.extend((-float(k), 0.0) for k in range(1, shaft + 1))
    return np.array(pts)


def _wedge(n: int) -> np.ndarray:
    """A chevron: tip and two arms swept back 60 degrees, no shaft."""
    pts = [(0.0, 0.0)]
    k = 1
    while len(pts) < n:
        pts.append((-0.5 * k, _SIN60 * k))
        if len(pts) < n:
            pts.append((-0.5 * k, -_SIN60 * k))
        k += 1
    return np.array(pts[:n])


def _line(n: int) -> np.ndarray:
    """Line abreast: slots side by side, across the direction of travel."""
    return np.array([[0.0, float(k)] for k in range(n)])


def _column(n: int) -> np.ndarray:
    """Single file along the direction of travel."""
    return np.array([[-float(k), 0.0] for k in range(n)])


def _grid(n: int) -> np.ndarray:
    """Square grid, rows across the direction of travel; a short last row is centred."""
    cols = math.ceil(math.sqrt(n))
    pts = []
    for i in range(n):
        row, col = divmod(i, cols)
        in_row = min(cols, n - row * cols)
        pts.append((-float(row), col - (in_row - 1) / 2.0))
    return np.array(pts)


def _circle(n: int) -> np.ndarray:
    """Regular polygon whose side (the closest pair) is the pitch; one vertex points ahead."""
    if n == 1:
        return np.zeros((1, 2))
    if n == 2:
        return np.array([[0.5, 0.0], [-0.5, 0.0]])
    radius = 0.5 / math.sin(math.pi / n)
    ang = 2.0 * math.pi * np.arange(n) / n
    return np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])


SHAPES: dict[str, Callable[[int], np.ndarray]] = {
    "arrow": _arrow,
    "wedge": _wedge,
    "line": _line,
    "column": _column,
    "grid": _grid,
    "circle": _circle,
}


def shape_template(shape: str, n: int, d: float) -> np.ndarray:
    """``F(n, 0, d)``: the shape pointing along +x, centred, closest pair ``d`` m. (n, 3)."""
    if n < 0:
        raise ValueError(f"number of slots must be >= 0, got {n}")
    if not d > 0:
        raise ValueError(f"slot spacing d must be > 0 m, got {d}")
    try:
        make = SHAPES[shape]
    except KeyError:
        raise ValueError(
            f"unknown formation shape {shape!r} (known: {', '.join(sorted(SHAPES))})"
        ) from None
    out = np.zeros((n, 3))
    if n == 0:
        return out
    xy = make(n) * d
    out[:, :2] = xy - xy.mean(axis=0)
    return out


def rotation_z(alpha: float) -> np.ndarray:
    """3x3 rotation by ``alpha`` rad about the ENU z axis."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def formation(shape: str, n: int, alpha: float, d: float) -> np.ndarray:
    """Eq. (2): slot positions ``F(n, alpha, d)``, (n, 3) m, world ENU axes, centred on 0."""
    return shape_template(shape, n, d) @ rotation_z(alpha).T
