"""The formation controller: Eqs. (1), (5), (6) and (7) of the paper, as pure numpy.

Positions are (N, 3) m and velocities (N, 3) m/s in the world ENU frame. Every function is pure
and vectorized; none returns NaN or infinity for finite input, whatever the positions (two
vehicles at one point, a vehicle on or inside an obstacle): divisions are guarded by a minimum
distance and the command is saturated to ``V_max``.

Corrections from NOTES.md that this code follows (the finite-difference test in
``tests/formation/test_controller.py`` checks the gradient):

- the pair repulsion term is ``1 / beta_ij^k`` (the printed ``1 / beta_ijl^k`` is a constant);
- ``Omega_ij = (q_i - q_j - l_ij)
  + delta k beta_ij^(k-1) (1/beta_ijl^(2k) - 1/beta_ij^(2k)) (q_i - q_j)``;
- ``C = c I_3``; the rotation's determinant uses the vector ``nOD``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import ConfigDict, Field

from gcs.formation.obstacles import Obstacle, Room, Sphere, sphere_distances

__all__ = [
    "Gains",
    "formation_angle",
    "formation_term",
    "formation_term_parts",
    "group_velocity",
    "obstacle_forces",
    "pair_omega",
    "pair_omega_parts",
    "pair_potential",
    "room_forces",
    "saturate",
    "velocity_command",
]

# Constraints on the gains, checked by pydantic when a mission file is loaded.
_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]


@dataclass(frozen=True)
class Gains:
    """Tuning parameters; defaults are the paper's Table 1 (6 x 5 x 2 m room).

    k_a: group attraction to the goal (1/s). k, delta: pair potential exponent and weight.
    c: formation weight (C = c I_3). k_r: obstacle repulsion weight. k_g: rotation weight.
    d0: obstacles' radius of influence (m). v_max: speed limit (m/s).
    k_alt: altitude hold gain (1/s); not in the paper, whose formation is planar.
    min_distance: guard (m) below which distances are clamped in every division.
    safety_priority: saturate the steering terms (u_d, formation attraction, rotation) to
      v_max *before* adding the repulsive terms (vehicle-vehicle 1/beta^k part of Omega,
      obstacles, walls), then saturate again. Eq. (7) is unchanged when nothing saturates; when
      something does, a large formation error can no longer drown a repulsion. Not in the paper
      (which saturates once): off by default, see the README for why missions/arrow.yaml uses it.

    This is also the mission file's ``gains:`` section: the field constraints are checked by
    pydantic when a mission is loaded (unknown fields refused); constructing ``Gains(...)`` in
    code does not check them.
    """

    __pydantic_config__ = ConfigDict(extra="forbid", allow_inf_nan=False)

    k_a: _Positive = 0.2
    k: _Positive = 1.0
    delta: _NonNegative = 0.002
    c: _NonNegative = 0.2
    k_r: _NonNegative = 0.02
    k_g: _NonNegative = 0.1
    d0: _Positive = 1.0
    v_max: _Positive = 0.5
    k_alt: _NonNegative = 1.0
    min_distance: _Positive = 0.01
    safety_priority: bool = False


def formation_angle(barycenter: np.ndarray, goal: np.ndarray, fallback: float = 0.0) -> float:
    """Eq. (1): angle (rad, from ENU x) of the goal seen from the barycenter, in the xy plane.

    Returns ``fallback`` (the previous angle) when the goal is straight above or below ``B``,
    where the angle is undefined.
    """
    dx, dy = float(goal[0] - barycenter[0]), float(goal[1] - barycenter[1])
    if math.hypot(dx, dy) < 1e-9:
        return fallback
    return math.atan2(dy, dx)


def group_velocity(barycenter: np.ndarray, goal: np.ndarray, k_a: float) -> np.ndarray:
    """``u_d = k_a (q_goal - B)``, (3,) m/s (Section III.C)."""
    return k_a * (np.asarray(goal, dtype=float) - barycenter)


def pair_omega(
    rel: np.ndarray, l: np.ndarray, delta: float, k: float, min_distance: float = 0.01
) -> np.ndarray:
    """``Omega_ij`` (corrected, NOTES.md) for P pairs, (P, 3); see :func:`pair_omega_parts`."""
    attract, repel = pair_omega_parts(rel, l, delta, k, min_distance)
    return attract + repel


def pair_omega_parts(
    rel: np.ndarray, l: np.ndarray, delta: float, k: float, min_distance: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """``Omega_ij`` (corrected, NOTES.md) for P pairs: (P, 3).

    ``rel = q_i - q_j`` and ``l = l_ij = q^f_pi(i) - q^f_pi(j)`` are (P, 3) m. This is the gradient
    of ``gamma_ij + delta (beta_ij^k / beta_ijl^(2k) + 1 / beta_ij^k)`` with respect to ``q_i``,
    returned in two parts that sum to it: the shape-keeping part ``(q_i - q_j - l_ij) +
    delta k beta_ij^(k-1) / beta_ijl^(2k) (q_i - q_j)`` and the collision part
    ``-delta k beta_ij^(-k-1) (q_i - q_j)``. Closer than ``min_distance`` the collision part is
    evaluated at ``min_distance`` (bounded); at coincidence it pushes along ``l_ij``.
    """
    rn = np.linalg.norm(rel, axis=1)
    ln = np.linalg.norm(l, axis=1)
    beta_l = 0.5 * np.maximum(ln, min_distance) ** 2
    close = rn < min_distance
    if close.any():
        direction = np.where(
            (rn > 1e-12)[:, None], rel / np.maximum(rn, 1e-12)[:, None], 0.0
        )
        l_dir = np.where((ln > 1e-12)[:, None], l / np.maximum(ln, 1e-12)[:, None], 0.0)
        l_dir[ln <= 1e-12] = (1.0, 0.0, 0.0)
        direction = np.where((rn > 1e-12)[:, None], direction, l_dir)
        rel_c = np.where(close[:, None], direction * min_distance, rel)
        rn_c = np.maximum(rn, min_distance)
    else:
        rel_c, rn_c = rel, rn
    beta = 0.5 * rn**2
    attract = (rel - l) + (delta * k * beta ** (k - 1.0) * beta_l ** (-2.0 * k))[:, None] * rel
    beta_c = 0.5 * rn_c**2
    repel = (-delta * k * beta_c ** (-k - 1.0))[:, None] * rel_c
    return attract, repel


def pair_potential(rel: np.ndarray, l: np.ndarray, delta: float, k: float) -> np.ndarray:
    """``gamma_ij + delta (beta_ij^k / beta_ijl^(2k) + 1 / beta_ij^k)`` for P pairs, (P,).

    The corrected pair potential of Section III.C (NOTES.md); :func:`pair_omega` is its gradient.
    """
    gamma = 0.5 * ((rel - l) ** 2).sum(1)
    beta = 0.5 * (rel**2).sum(1)
    beta_l = 0.5 * (l**2).sum(1)
    return gamma + delta * (beta**k / beta_l ** (2 * k) + 1.0 / beta**k)


def formation_term(
    positions: np.ndarray,
    slots: np.ndarray,
    pairs: np.ndarray,
    delta: float,
    k: float,
    min_distance: float = 0.01,
) -> np.ndarray:
    """``sum_{j in N_i} Omega_ij`` for every vehicle, (N, 3); see :func:`formation_term_parts`."""
    attract, repel = formation_term_parts(positions, slots, pairs, delta, k, min_distance)
    return attract + repel


def formation_term_parts(
    positions: np.ndarray,
    slots: np.ndarray,
    pairs: np.ndarray,
    delta: float,
    k: float,
    min_distance: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """``sum_{j in N_i} Omega_ij`` for every vehicle, split as in :func:`pair_omega_parts`.

    ``slots``: (N, 3) the slot assigned to each vehicle (``q^f_pi(i)``), so ``l_ij = slots[i] -
    slots[j]``. ``pairs``: (P, 2) unordered neighbour pairs (i < j); the neighbourhood is symmetric
    and ``Omega_ji = -Omega_ij``, so each pair is evaluated once.
    """
    n = len(positions)
    if len(pairs) == 0:
        return np.zeros((n, 3)), np.zeros((n, 3))
    i, j = pairs[:, 0], pairs[:, 1]
    parts = pair_omega_parts(positions[i] - positions[j], slots[i] - slots[j], delta, k,
                             min_distance)
    out = []
    for om in parts:
        acc = np.empty((n, 3))
        for axis in range(3):
            acc[:, axis] = np.bincount(i, om[:, axis], n) - np.bincount(j, om[:, axis], n)
        out.append(acc)
    return out[0], out[1]


def _repulsion(d: np.ndarray, d0: float, k_r: float, min_distance: float) -> np.ndarray:
    """``k_r (1/d - 1/d0) / d^2`` where ``d <= d0``, else 0 (magnitude, (N,))."""
    dc = np.maximum(d, min_distance)
    mag = k_r * (1.0 / dc - 1.0 / d0) / dc**2
    return np.where(d <= d0, mag, 0.0)


def obstacle_forces(
    positions: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[Obstacle],
    gains: Gains,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Repulsive and rotational forces of Section III.D, Eq. (6): ``(F_rep, F_rot, d_min)``.

    ``F_rep = k_r sum (1/d - 1/d0) (1/d^2) nOD`` over obstacles with ``d <= d0``;
    ``F_rot = k_g sum [[0,-w,0],[w,0,0],[0,0,0]] nOD`` with ``w = +pi V_max / d`` when
    ``det[nOD_xy, (q_goal - q)_xy] >= 0`` and ``d < d0``, ``-pi V_max / d`` when it is ``< 0``.
    Both (N, 3) m/s; ``d_min`` (N,) m is each vehicle's distance to its closest obstacle (inf when
    there are none). An obstacle's own ``influence`` overrides ``d0``.
    """
    n = len(positions)
    rep = np.zeros((n, 3))
    rot = np.zeros((n, 3))
    d_min = np.full(n, np.inf)
    to_goal = np.asarray(goal, dtype=float)[None, :2] - positions[:, :2]
    spheres = [o for o in obstacles if isinstance(o, Sphere)]
    if spheres:  # all at once (a lost shard is hundreds of them): the same sums
        d, nod = sphere_distances(positions, spheres)  # (N, M), (N, M, 3)
        d0 = np.array([gains.d0 if o.influence is None else o.influence for o in spheres])
        d_min = np.minimum(d_min, d.min(axis=1))
        dc = np.maximum(d, gains.min_distance)
        mag = np.where(d <= d0[None, :], gains.k_r * (1.0 / dc - 1.0 / d0[None, :]) / dc**2, 0.0)
        rep += np.einsum("nm,nmd->nd", mag, nod)
        det = nod[:, :, 0] * to_goal[:, 1, None] - nod[:, :, 1] * to_goal[:, 0, None]
        w = np.where(det >= 0.0, 1.0, -1.0) * math.pi * gains.v_max / dc
        w = np.where(d < d0[None, :], w, 0.0)
        rot[:, 0] += -(w * nod[:, :, 1]).sum(axis=1)
        rot[:, 1] += (w * nod[:, :, 0]).sum(axis=1)
    for obs in obstacles:
        if isinstance(obs, Sphere):
            continue
        d, nod = obs.distance_normal(positions)
        d_min = np.minimum(d_min, d)
        d0 = obs.influence if obs.influence is not None else gains.d0
        rep += _repulsion(d, d0, gains.k_r, gains.min_distance)[:, None] * nod
        det = nod[:, 0] * to_goal[:, 1] - nod[:, 1] * to_goal[:, 0]
        w = np.where(det >= 0.0, 1.0, -1.0) * math.pi * gains.v_max / np.maximum(
            d, gains.min_distance
        )
        w = np.where(d < d0, w, 0.0)
        rot[:, 0] += -w * nod[:, 1]
        rot[:, 1] += w * nod[:, 0]
    return rep, gains.k_g * rot, d_min


def room_forces(
    positions: np.ndarray, room: Room | None, gains: Gains
) -> tuple[np.ndarray, np.ndarray]:
    """Repulsion of the room's six faces (walls, floor, ceiling), the same law as ``F_rep``.

    Returns (N, 3) m/s and each vehicle's distance to the nearest wall or the ceiling (N,) m
    (the floor repels too, but is where vehicles take off and land). Walls get no
    rotational force: the goals sit near walls, and sliding along a wall is what repulsion does.
    """
    n = len(positions)
    if room is None:
        return np.zeros((n, 3)), np.full(n, np.inf)
    d, normals = room.faces(positions)
    d0 = room.influence if room.influence is not None else gains.d0
    mag = _repulsion(d, d0, gains.k_r, gains.min_distance)  # (N, 6)
    return mag @ normals, np.delete(d, 2, axis=1).min(axis=1)  # as metrics.wall_distance


def saturate(u: np.ndarray, v_max: float) -> np.ndarray:
    """Scale each row of ``u`` ((N, 3) m/s) down to norm ``v_max`` if it exceeds it."""
    u = np.where(np.isfinite(u), u, 0.0)
    norm = np.linalg.norm(u, axis=1)
    scale = np.where(norm > v_max, v_max / np.maximum(norm, 1e-300), 1.0)
    return u * scale[:, None]


def velocity_command(
    positions: np.ndarray,
    slots: np.ndarray,
    pairs: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[Obstacle],
    room: Room | None,
    gains: Gains,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (7), saturated: ``u_i = u_d - c sum Omega_ij + F_rep + F_rot`` (+ room, altitude).

    ``slots``: (N, 3) slot assigned to each vehicle (centred formation, no barycenter).
    The vertical part of ``u_d`` is replaced by per-vehicle altitude hold
    ``k_alt (goal_z - z_i)``. Returns the command (N, 3) m/s, and each vehicle's distance to the
    nearest obstacle and to the nearest room face (N,) m.
    """
    q = np.asarray(positions, dtype=float)
    goal = np.asarray(goal, dtype=float)
    b = q.mean(axis=0)
    u = np.broadcast_to(group_velocity(b, goal, gains.k_a), q.shape).copy()
    u[:, 2] = gains.k_alt * (goal[2] - q[:, 2])
    attract, repel = formation_term_parts(q, slots, pairs, gains.delta, gains.k,
                                          gains.min_distance)
    rep, rot, d_obs = obstacle_forces(q, goal, obstacles, gains)
    walls, d_room = room_forces(q, room, gains)
    u += rot - gains.c * attract
    safety = rep + walls - gains.c * repel
    if gains.safety_priority:
        u = saturate(u, gains.v_max)
    return saturate(u + safety, gains.v_max), d_obs, d_room
