"""Landing spots clear of the vehicles on the floor: where a vehicle lands instead when the spot
under it (its horizontal position) is too close to a lost vehicle or to another one's spot.

The autopilots land the last :data:`gcs.flight.landing.LAND_HANDOVER_M` on their own, straight
down, so what keeps two vehicles apart on the floor is the horizontal distance between their
spots. A lost vehicle (silent, or landed or disarmed by itself) is on the floor where it was last
heard of, or on its way down there; a vehicle flying down over it is stopped by the safety filter
just above it and would then be landed on top of it. So, before it descends, a vehicle whose spot
is blocked moves aside horizontally to the nearest clear point, :func:`aside_point`:

- radially away from what blocks it, then along a few other directions (every 30 degrees), to
  the nearest point of each ray clear of every lost vehicle's footprint and every other
  vehicle's spot, inside the arena's walls and clear of the obstacles over its whole column
  (from the floor to its height);
- each of those distances with :attr:`SpotRules.margin_m` to spare, so that the spot stays clear
  while the vehicle gets there;
- with no clear point within :attr:`SpotRules.reach_m`, the candidate that is least short of
  clear (deterministic: the same inputs give the same spot).

Two vehicles flying down whose spots are closer than the separation (one over the other): the
higher one moves. :class:`LandingSpots` keeps each vehicle's new spot for the rest of the
landing (a new one only if that one is blocked in turn) and is cheap when nothing is blocked:
one distance test against the lost vehicles, one k-d tree query among the spots.

Positions are world ENU, m; spots are (x, y), m.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gcs.formation.obstacles import Obstacle
from gcs.formation.safety_settings import SafetySettings

__all__ = ["LandingSpots", "SpotRules", "aside_point", "blocked_spots"]

ASIDE_MARGIN_M = 0.1  # m: a new spot keeps this much more than the distances that block one
ASIDE_REACH_M = 2.0  # m: the farthest a vehicle is moved aside
_DIRECTIONS = 12  # rays tried, every 30 degrees, the radial one first
_RAY_STEP_M = 0.05  # m: samples along a ray (besides where it leaves each blocked disc)
_COLUMN_STEP_M = 0.1  # m: samples of a spot's column, floor to the vehicle's height


@dataclass(frozen=True)
class SpotRules:
    """The distances a landing spot keeps, m (horizontal, but for obstacles).

    Attributes:
        footprint_m: from a lost vehicle's last position.
        pair_m: from another vehicle's spot.
        wall_m: from the arena's walls (x and y).
        obstacle_m: from an obstacle's surface, anywhere on the spot's column.
        margin_m: a new spot keeps each of the above plus this.
        reach_m: the farthest a vehicle is moved aside.
    """

    footprint_m: float
    pair_m: float
    wall_m: float
    obstacle_m: float
    margin_m: float = ASIDE_MARGIN_M
    reach_m: float = ASIDE_REACH_M

    @classmethod
    def of(cls, safety: SafetySettings, lost_radius_m: float) -> SpotRules:
        """The rules of a mission's ``safety:`` section, for lost vehicles kept as spheres of
        ``lost_radius_m`` (m). A lost vehicle's spot is kept clear by the separation or by its
        sphere with the obstacle margin, whichever is more, plus a position error; two flying
        vehicles' spots by the separation alone (side by side at one height, the filter keeps
        them farther apart than that: only vehicles over one another are moved); walls and
        obstacles by their margins plus a position error."""
        err = safety.position_error_m
        return cls(footprint_m=max(safety.min_separation_m,
                                   lost_radius_m + safety.obstacle_margin_m) + err,
                   pair_m=safety.min_separation_m,
                   wall_m=safety.wall_margin_m + err,
                   obstacle_m=safety.obstacle_margin_m + err)


def _pair_movers(spots: np.ndarray, heights: np.ndarray, pair_m: float,
                 movers: np.ndarray) -> np.ndarray:
    """Of each pair of spots closer than ``pair_m``, the one that moves: one already moving
    aside (it takes another spot), else the higher one (at one height, the later one)."""
    out = np.zeros(len(spots), dtype=bool)
    if len(spots) < 2:
        return out
    pairs = cKDTree(spots).query_pairs(pair_m * (1 - 1e-9), output_type="ndarray")
    if not len(pairs):
        return out
    i, k = pairs.min(axis=1), pairs.max(axis=1)
    later = np.where(movers[k], k, np.where(movers[i], i, np.where(heights[i] > heights[k], i, k)))
    out[later] = True
    return out


def blocked_spots(spots: np.ndarray, heights: np.ndarray, footprints: np.ndarray,
                  rules: SpotRules, movers: np.ndarray | None = None) -> np.ndarray:
    """Which of the spots ((N, 2) m) of vehicles at ``heights`` ((N,) m) must move: closer
    than ``rules.footprint_m`` to a lost vehicle's footprint ((L, 2) m), or the one that moves
    of a pair closer than ``rules.pair_m`` (``movers`` (N,) bool: the ones already moving
    aside, which move again rather than another). (N,) bool."""
    spots = np.asarray(spots, dtype=float).reshape(-1, 2)
    n = len(spots)
    movers = np.zeros(n, dtype=bool) if movers is None else np.asarray(movers, dtype=bool)
    out = np.zeros(n, dtype=bool)
    fp = np.asarray(footprints, dtype=float).reshape(-1, 2)
    if len(fp) and n:
        rel = spots[:, None, :] - fp[None, :, :]
        out |= (np.einsum("nld,nld->nl", rel, rel) < rules.footprint_m ** 2).any(axis=1)
    return out | _pair_movers(spots, np.asarray(heights, dtype=float), rules.pair_m, movers)


def _rotations(d0: np.ndarray) -> np.ndarray:
    """``_DIRECTIONS`` unit vectors, (D, 2): ``d0``, then turned by +-30, +-60, ... 180 deg."""
    steps = [0] + [s * k for k in range(1, _DIRECTIONS // 2) for s in (1, -1)] + [
        _DIRECTIONS // 2]
    a = np.array(steps, dtype=float) * (2 * math.pi / _DIRECTIONS)
    c, s = np.cos(a), np.sin(a)
    return np.column_stack([c * d0[0] - s * d0[1], s * d0[0] + c * d0[1]])


def aside_point(spot: np.ndarray, height: float, floor: float, footprints: np.ndarray,
                others: np.ndarray, rules: SpotRules, lo: Sequence[float], hi: Sequence[float],
                obstacles: Sequence[Obstacle] = ()) -> np.ndarray:
    """The nearest clear landing spot (2,) m for a vehicle over ``spot`` ((2,) m) at ``height``
    (m, world z) above a floor at ``floor`` (m): at least ``rules.footprint_m`` plus the margin
    from every lost vehicle's footprint (``footprints`` (L, 2) m), ``rules.pair_m`` plus the
    margin from every other vehicle's spot (``others`` (M, 2) m), ``rules.wall_m`` plus the
    margin inside the arena's walls ``lo``..``hi`` (x, y; m) and ``rules.obstacle_m`` plus
    the margin from each obstacle along its column. Searched radially away from what blocks
    most first, then every 30 degrees (the module's docstring); ``spot`` itself if it is clear.
    """
    p = np.asarray(spot, dtype=float).reshape(2)
    m = rules.margin_m
    fp = np.asarray(footprints, dtype=float).reshape(-1, 2)
    ot = np.asarray(others, dtype=float).reshape(-1, 2)
    centres = np.concatenate([fp, ot])
    core = np.concatenate([np.full(len(fp), rules.footprint_m), np.full(len(ot), rules.pair_m)])
    # Only what a spot within reach could come near.
    rel = centres - p
    dist = np.sqrt(np.einsum("nd,nd->n", rel, rel))
    near = dist < rules.reach_m + core + m
    centres, core, rel, dist = centres[near], core[near], rel[near], dist[near]
    radius = core + m
    lo_xy = np.asarray(lo, dtype=float)[:2] + rules.wall_m
    hi_xy = np.asarray(hi, dtype=float)[:2] - rules.wall_m

    # Away from the disc this spot is deepest in; from its centre (or none), to the arena's.
    d0 = np.zeros(2)
    if len(centres):
        j = int(np.argmax(radius - dist))
        if radius[j] > dist[j] and dist[j] > 1e-9:
            d0 = -rel[j] / dist[j]
    if not d0.any():
        towards = 0.5 * (lo_xy + hi_xy) - p
        norm = float(np.hypot(*towards))
        d0 = towards / norm if norm > 1e-9 else np.array([1.0, 0.0])
    dirs = _rotations(d0)  # (D, 2)

    # Along each ray: samples, and where it leaves each disc (the nearest clear points).
    t = np.arange(0.0, rules.reach_m + 1e-9, _RAY_STEP_M)
    t = np.broadcast_to(t, (len(dirs), len(t)))
    if len(centres):
        b = dirs @ (centres - p).T  # (D, C): along the ray to each centre
        disc = b ** 2 - (dist ** 2 - radius ** 2)[None, :]
        leave = np.where(disc >= 0, b + np.sqrt(np.maximum(disc, 0.0)), np.nan) + 1e-6
        leave = np.where((leave > 0) & (leave <= rules.reach_m), leave, np.nan)
        t = np.concatenate([t, leave], axis=1)
    pts = p + t[..., None] * dirs[:, None, :]  # (D, T, 2)

    # How much each candidate has to spare (negative: short), m, before the margin.
    slack = np.full(t.shape, np.inf)
    if len(centres):
        rc = pts[:, :, None, :] - centres
        gap = np.sqrt(np.einsum("dtcx,dtcx->dtc", rc, rc)) - core
        slack = np.minimum(slack, gap.min(axis=2))
    wall = np.minimum(pts - lo_xy, hi_xy - pts).min(axis=2)
    slack = np.minimum(slack, wall)
    if obstacles:
        top = max(float(height), float(floor))
        zs = np.linspace(float(floor), top, max(2, math.ceil((top - floor) / _COLUMN_STEP_M) + 1))
        flat = pts.reshape(-1, 2)
        col = np.concatenate([np.repeat(flat, len(zs), axis=0),
                              np.tile(zs, len(flat))[:, None]], axis=1)
        for obs in obstacles:
            d, _ = obs.distance_normal(col)
            gap = d.reshape(len(flat), len(zs)).min(axis=1).reshape(t.shape) - rules.obstacle_m
            slack = np.minimum(slack, gap)
    slack = np.where(np.isnan(t), -np.inf, slack)

    clear = slack >= m - 1e-9
    if clear.any():
        cost = np.where(clear, t, np.inf)
        d, k = np.unravel_index(int(np.argmin(cost)), cost.shape)  # ties: the earlier ray
        return pts[d, k].copy()
    d, k = np.unravel_index(int(np.argmax(slack)), slack.shape)
    return pts[d, k].copy()


class LandingSpots:
    """Each landing vehicle's spot during one landing: its own position, or the spot it moves
    aside to (kept once chosen, unless it is blocked in turn).

    Args:
        rules: the distances kept.
        lo, hi: the arena's corners (m, world ENU).
        floor: the floor's height, m.
        obstacles: the mission's obstacles.
    """

    def __init__(self, rules: SpotRules, lo: Sequence[float], hi: Sequence[float],
                 floor: float, obstacles: Sequence[Obstacle] = ()) -> None:
        self.rules = rules
        self.lo, self.hi = tuple(lo), tuple(hi)
        self.floor = float(floor)
        self.obstacles = tuple(obstacles)
        self.targets: dict[str, np.ndarray] = {}  # vehicle -> (2,) spot it moves aside to

    def update(self, ids: Sequence[str], positions: np.ndarray,
               footprints: np.ndarray) -> np.ndarray | None:
        """The spots ((N, 2) m; NaN: where it is) the vehicles ``ids`` at ``positions``
        ((N, 3) m) move aside to, given the lost vehicles' footprints ((L, 2) m); None when
        none does (the usual landing: then nothing was computed beyond the tests)."""
        q = np.asarray(positions, dtype=float).reshape(-1, 3)
        spots = q[:, :2].copy()
        movers = np.zeros(len(ids), dtype=bool)
        if self.targets:
            row = {v: k for k, v in enumerate(ids)}
            for vid, spot in self.targets.items():
                k = row.get(vid)
                if k is not None:
                    spots[k], movers[k] = spot, True
        # A vehicle without an estimate (NaN) is neither blocked nor a blocker.
        known = np.isfinite(spots).all(axis=1) & np.isfinite(q[:, 2])
        kn = np.flatnonzero(known)
        fp = np.asarray(footprints, dtype=float).reshape(-1, 2)
        fp = fp[np.isfinite(fp).all(axis=1)]
        need = np.zeros(len(ids), dtype=bool)
        need[kn] = blocked_spots(spots[kn], q[kn, 2], fp, self.rules, movers[kn])
        for k in np.flatnonzero(need).tolist():  # in order: each keeps clear of those before
            others = np.delete(spots[kn], int(np.searchsorted(kn, k)), axis=0)
            spot = aside_point(spots[k], float(q[k, 2]), self.floor, fp, others, self.rules,
                               self.lo, self.hi, self.obstacles)
            spots[k], movers[k] = spot, True
            self.targets[ids[k]] = spot
        if not movers.any():
            return None
        return np.where(movers[:, None], spots, np.nan)
