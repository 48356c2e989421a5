"""Obstacle geometry: distance to the closest surface point and the outward unit normal.

For every obstacle kind, :meth:`distance_normal` maps positions ``q`` ((N, 3) m, world ENU) to
``d`` ((N,) m, positive outside, negative inside) and ``nOD`` ((N, 3), unit vectors from the
closest surface point to the vehicle, Section III.D). Inside an obstacle ``nOD`` points to the
nearest way out, so the repulsion of Eq. (7) still pushes the right way. At a degenerate point
(a sphere's centre, a cylinder's axis) a fixed direction is used: never NaN.

Kinds: sphere, axis-aligned box, vertical cylinder, and the room (walls, floor and ceiling of an
axis-aligned box that vehicles must stay inside: each face is its own surface, since a vehicle in a
corner must feel both walls).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Box", "Cylinder", "Obstacle", "Room", "Sphere", "sphere_distances"]

_EPS = 1e-12
_BOX_NORMALS = np.concatenate([-np.eye(3), np.eye(3)])  # faces x-, y-, z-, x+, y+, z+
_ROOM_NORMALS = -_BOX_NORMALS  # inward


def _unit(v: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise norms and unit vectors of ``v`` ((N, 3)); zero rows get ``fallback``."""
    norm = np.sqrt(np.einsum("ij,ij->i", v, v))
    ok = norm > _EPS
    unit = np.empty_like(v)
    unit[ok] = v[ok] / norm[ok, None]
    unit[~ok] = fallback
    return norm, unit


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float]
    radius: float
    influence: float | None = None  # d_0 override, m

    def distance_normal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = q - np.asarray(self.center)
        norm, n = _unit(rel, np.array([1.0, 0.0, 0.0]))
        return norm - self.radius, n


def sphere_distances(q: np.ndarray, spheres: list[Sphere]) -> tuple[np.ndarray, np.ndarray]:
    """Every sphere at once: ``d`` ((N, M) m) and ``nOD`` ((N, M, 3)), as each sphere's
    :meth:`Sphere.distance_normal` gives them column by column (the centre: +x).

    A swarm that lost a shard has hundreds of lost vehicles, each a sphere
    (:data:`gcs.flight.losses.LOST_RADIUS_M`): one call per sphere was a third of a
    1000-vehicle planner's step."""
    centers = np.array([s.center for s in spheres], dtype=float).reshape(-1, 3)
    radii = np.array([s.radius for s in spheres], dtype=float)
    rel = np.asarray(q, dtype=float)[:, None, :] - centers[None, :, :]
    norm = np.sqrt(np.einsum("nmd,nmd->nm", rel, rel))
    ok = norm > _EPS
    unit = np.empty_like(rel)
    unit[ok] = rel[ok] / norm[ok][:, None]
    unit[~ok] = (1.0, 0.0, 0.0)
    return norm - radii[None, :], unit


@dataclass(frozen=True)
class Box:
    """Axis-aligned box between corners ``lo`` and ``hi`` (m, ENU)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    influence: float | None = None

    def distance_normal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        closest = np.clip(q, lo, hi)
        rel = q - closest
        norm, n = _unit(rel, np.array([1.0, 0.0, 0.0]))
        inside = norm <= _EPS
        d = norm.copy()
        if inside.any():
            qi = q[inside]
            # Depth to each of the six faces; leave through the nearest one.
            depths = np.concatenate([qi - lo, hi - qi], axis=1)  # (M, 6)
            face = np.argmin(depths, axis=1)
            d[inside] = -depths[np.arange(len(qi)), face]
            n[inside] = _BOX_NORMALS[face]
        return d, n


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder: axis through ``center`` (x, y), ``radius``, ``z_min`` to ``z_max`` (m)."""

    center: tuple[float, float]
    radius: float
    z_min: float = 0.0
    z_max: float = 1e9
    influence: float | None = None

    def distance_normal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cx, cy = self.center
        rel_xy = q[:, :2] - np.array([cx, cy])
        r = np.linalg.norm(rel_xy, axis=1)
        safe = r > _EPS
        radial = np.zeros((len(q), 2))
        radial[safe] = rel_xy[safe] / r[safe, None]
        radial[~safe] = (1.0, 0.0)
        # Closest point of the solid cylinder.
        r_c = np.minimum(r, self.radius)
        z_c = np.clip(q[:, 2], self.z_min, self.z_max)
        closest = np.column_stack(
            [cx + radial[:, 0] * r_c, cy + radial[:, 1] * r_c, z_c]
        )
        rel = q - closest
        norm, n = _unit(rel, np.array([1.0, 0.0, 0.0]))
        inside = norm <= _EPS
        d = norm.copy()
        if inside.any():
            side = self.radius - r[inside]
            below = q[inside, 2] - self.z_min
            above = self.z_max - q[inside, 2]
            depths = np.column_stack([side, below, above])
            face = np.argmin(depths, axis=1)
            d[inside] = -depths[np.arange(int(inside.sum())), face]
            choices = np.stack(
                [
                    np.column_stack([radial[inside], np.zeros(int(inside.sum()))]),
                    np.tile([0.0, 0.0, -1.0], (int(inside.sum()), 1)),
                    np.tile([0.0, 0.0, 1.0], (int(inside.sum()), 1)),
                ],
                axis=1,
            )
            n[inside] = choices[np.arange(int(inside.sum())), face]
        return d, n


@dataclass(frozen=True)
class Room:
    """The arena's walls, floor and ceiling: vehicles stay inside ``lo``..``hi`` (m, ENU).

    Unlike the other obstacles a room is six surfaces; :meth:`faces` gives each face's distance
    and inward normal so that a vehicle near a corner is pushed off both walls.
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    influence: float | None = None
    floor: bool = True  # a floor surface (vehicles take off from it; no repulsion when landed)

    def faces(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (N, 6) to the faces x-, y-, z-, x+, y+, z+ (negative outside), and their
        inward normals (6, 3)."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        d = np.concatenate([q - lo, hi - q], axis=1)
        if not self.floor:
            d[:, 2] = np.inf
        return d, _ROOM_NORMALS

    def distance_normal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the nearest face and its inward normal."""
        d, normals = self.faces(q)
        face = np.argmin(d, axis=1)
        return d[np.arange(len(q)), face], normals[face]


Obstacle = Sphere | Box | Cylinder
