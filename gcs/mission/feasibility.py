"""Load-time clearance checks: refuse a mission that invites contact before anything flies.

A mission whose sections are each valid can still ask for contact: two starts closer than the
``safety:`` section's ``min_separation_m``, an obstacle over a start (vehicles take off
vertically), a goal on the floor, a formation wider than the room at a goal.
:func:`check_clearances` refuses such a mission with one line naming the field and what to
change. The distances are those of the ``safety:`` section
(:class:`gcs.formation.safety_settings.SafetySettings`), which the flight verdict
(:mod:`gcs.flight.verdict`) judges a run by: so walls and ceiling count only when the arena has
walls (``arena.walls``; without a room there is nothing to hit and nothing is judged), the floor
always (the ground is there either way).

Starts are those of the vehicles whose start is known: given in the file, or the default grid of
:meth:`Mission.start_positions` for simulated (``sim://``) vehicles; a real vehicle without a
``start`` is wherever it is. Lengths are metres, points world ENU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from gcs.formation.controller import formation_angle
from gcs.formation.obstacles import Box, Cylinder, Obstacle, Sphere
from gcs.formation.shapes import formation
from gcs.mission.sections import VehicleGrid, VehicleSpec

if TYPE_CHECKING:
    from gcs.mission.model import Mission

__all__ = ["check_clearances", "live_goal_refusal", "takeoff_clearance"]

# A value written in the file exactly at a limit is not a breach once float arithmetic has
# rounded it (6.0 - 5.9 < 0.1).
_TOL_M = 1e-6
_WALLS = ("x", "y", "x", "y")  # the axis of each side wall: x-, y-, x+, y+


def check_clearances(mission: Mission) -> None:
    """Raise ValueError (one line, naming the field) if the mission invites contact.

    In order: the formation's and the vehicle grid's spacing against ``min_separation_m``; the
    take-off altitude against floor and ceiling; the starts (against each other horizontally, the
    walls, and each obstacle along the vertical take-off); the goals (floor, ceiling, walls,
    obstacles); the formation's slots at each goal (Eq. (2) at the heading of Eq. (1)) against
    the walls. Expects the mission's other checks (points inside the arena, altitude under the
    ceiling) to have passed.
    """
    vehicles = mission.vehicle_list()
    known = [k for k, v in enumerate(vehicles)
             if v.start is not None or v.link.split("://", 1)[0].lower() == "sim"]
    fleet = _Fleet(mission, vehicles, mission.start_positions(), known)
    checks: tuple[Callable[[_Fleet], str | None], ...] = (
        _spacing, _altitude, _starts_apart, _starts_clear, _goals_clear, _formation_fits)
    for check in checks:
        msg = check(fleet)
        if msg is not None:
            raise ValueError(msg)


@dataclass(frozen=True)
class _Fleet:
    """The mission with its vehicles expanded once (a grid can hold 5000)."""

    mission: Mission
    vehicles: list[VehicleSpec]
    starts: np.ndarray  # (N, 3) m: Mission.start_positions()
    known: list[int]  # indices of the vehicles whose start is known, file order


def takeoff_clearance(obstacle: Obstacle, xy: np.ndarray, z_lo: np.ndarray,
                      z_hi: np.ndarray) -> np.ndarray:
    """Distance (M,) m from each vertical segment ``(x, y, z_lo..z_hi)`` to the solid
    ``obstacle``, 0 where they meet; ``xy`` is (M, 2) m, ``z_lo <= z_hi`` (M,) m.

    Exact: along a vertical segment the distance to a box or a vertical cylinder splits into a
    fixed horizontal part and the gap between z intervals; to a sphere it is the distance to the
    segment's point nearest the centre, less the radius.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if isinstance(obstacle, Sphere):
        c = np.asarray(obstacle.center, dtype=float)
        dz = np.clip(c[2], z_lo, z_hi) - c[2]
        d = np.sqrt(np.sum((xy - c[:2]) ** 2, axis=1) + dz**2) - obstacle.radius
        return np.maximum(d, 0.0)
    if isinstance(obstacle, Box):
        lo, hi = np.asarray(obstacle.lo, dtype=float), np.asarray(obstacle.hi, dtype=float)
        beyond = np.maximum(np.maximum(lo[:2] - xy, xy - hi[:2]), 0.0)
        horizontal = np.linalg.norm(beyond, axis=1)
        z_min, z_max = lo[2], hi[2]
    elif isinstance(obstacle, Cylinder):
        r = np.linalg.norm(xy - np.asarray(obstacle.center, dtype=float), axis=1)
        horizontal = np.maximum(r - obstacle.radius, 0.0)
        z_min, z_max = obstacle.z_min, obstacle.z_max
    else:
        raise TypeError(f"unknown obstacle kind {type(obstacle).__name__}")
    vertical = np.maximum(np.maximum(z_min - np.asarray(z_hi), np.asarray(z_lo) - z_max), 0.0)
    return np.hypot(horizontal, vertical)


def _m(x: float) -> str:
    """A length for a message: mm resolution, no trailing zeros (``0.12``); never ``-0``."""
    return f"{round(float(x), 3) + 0.0:g}"


def _pt(p: object) -> str:
    return "[" + ", ".join(_m(v) for v in np.asarray(p, dtype=float)) + "]"


def _start_field(fleet: _Fleet, k: int) -> tuple[str, str, str, str]:
    """Vehicle ``k``'s start in a message: (field path, what it is, how another vehicle's
    message names it, what to change)."""
    v, p = fleet.vehicles[k], fleet.starts[k]
    if isinstance(fleet.mission.vehicles, VehicleGrid):
        return ("vehicles", f"{v.id}'s start {_pt(p)} on the grid", f"{v.id}'s start",
                "move the grid (vehicles.origin, vehicles.spacing)")
    if v.start is None:
        return (f"vehicles.{k}", f"its default start {_pt(p)} (no start given)",
                f"vehicles.{k}'s default start", f"give vehicles.{k} a start")
    return f"vehicles.{k}.start", f"start {_pt(p)}", f"vehicles.{k}'s start", "move the start"


def _spacing(fleet: _Fleet) -> str | None:
    mission = fleet.mission
    s = mission.safety.min_separation_m
    if len(fleet.vehicles) < 2:
        return None
    d = mission.formation.spacing
    if d < s - _TOL_M:
        return (f"formation.spacing: {_m(d)} m is below safety.min_separation_m ({_m(s)} m), so "
                f"neighbouring slots are closer than vehicles may be; raise formation.spacing to "
                f"at least {_m(s)} m")
    grid = mission.vehicles
    if isinstance(grid, VehicleGrid) and grid.spacing < s - _TOL_M:
        return (f"vehicles.spacing: the grid's {_m(grid.spacing)} m is below "
                f"safety.min_separation_m ({_m(s)} m); raise vehicles.spacing to at least "
                f"{_m(s)} m")
    return None


def _altitude(fleet: _Fleet) -> str | None:
    """The take-off altitude (above the floor) keeps ``wall_margin_m`` from floor and ceiling."""
    mission = fleet.mission
    alt, wm = mission.formation.altitude, mission.safety.wall_margin_m
    height = mission.arena.size[2]
    if alt < wm - _TOL_M:
        return (f"formation.altitude: {_m(alt)} m is closer to the floor than "
                f"safety.wall_margin_m ({_m(wm)} m); raise it to at least {_m(wm)} m")
    if mission.arena.walls and height - alt < wm - _TOL_M:
        return (f"formation.altitude: {_m(alt)} m is {_m(height - alt)} m under the ceiling "
                f"(arena height {_m(height)} m, safety.wall_margin_m is {_m(wm)} m); lower it "
                f"to at most {_m(height - wm)} m")
    return None


def _starts_apart(fleet: _Fleet) -> str | None:
    """No two known starts closer than ``min_separation_m`` horizontally: the vehicles climb
    vertically side by side, so their xy distance is their distance all the way up."""
    known, pos = fleet.known, fleet.starts
    if len(known) < 2:
        return None
    s = fleet.mission.safety.min_separation_m
    xy = pos[known, :2]
    pairs = cKDTree(xy).query_pairs(r=s, output_type="ndarray")
    if len(pairs) == 0:
        return None
    d = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1)
    close = pairs[d < s - _TOL_M]
    if len(close) == 0:
        return None
    d = np.linalg.norm(xy[close[:, 0]] - xy[close[:, 1]], axis=1)
    # The first vehicle in file order that is too close to an earlier one.
    later, earlier = close.max(axis=1), close.min(axis=1)
    w = int(np.lexsort((earlier, later))[0])
    j, i = known[int(later[w])], known[int(earlier[w])]
    loc, what, _, _ = _start_field(fleet, j)
    other = _start_field(fleet, i)[2]
    return (f"{loc}: {what} is {_m(d[w])} m from {other} {_pt(pos[i])} horizontally "
            f"(safety.min_separation_m is {_m(s)} m); move them at least {_m(s)} m apart")


def _starts_clear(fleet: _Fleet) -> str | None:
    """Known starts keep ``wall_margin_m`` from the walls (horizontally) and their vertical
    take-off, from the start up to the formation altitude, keeps ``obstacle_margin_m`` from
    every obstacle."""
    mission, known = fleet.mission, fleet.known
    if not known:
        return None
    p = fleet.starts[known]
    arena, safety = mission.arena, mission.safety
    if arena.walls:
        wm = safety.wall_margin_m
        gaps = np.column_stack([p[:, :2] - arena.lo[:2], arena.hi[:2] - p[:, :2]])  # x-,y-,x+,y+
        bad = np.flatnonzero(gaps.min(axis=1) < wm - _TOL_M)
        if len(bad):
            m = int(bad[0])
            face = int(np.argmin(gaps[m]))
            loc, what, _, fix = _start_field(fleet, known[m])
            wall = (arena.lo if face < 2 else arena.hi)[face % 2]
            return (f"{loc}: {what} is {_m(gaps[m, face])} m from the wall {_WALLS[face]} = "
                    f"{_m(wall)} (safety.wall_margin_m is {_m(wm)} m); {fix} at least "
                    f"{_m(wm)} m inside")
    obstacles = mission.obstacle_models()
    if not obstacles:
        return None
    om = safety.obstacle_margin_m
    top = float(arena.lo[2]) + mission.formation.altitude
    z_lo, z_hi = np.minimum(p[:, 2], top), np.maximum(p[:, 2], top)
    seg = np.stack([takeoff_clearance(o, p[:, :2], z_lo, z_hi) for o in obstacles])  # (O, M)
    breach = (seg <= 0.0) | (seg < om - _TOL_M)
    if not breach.any():
        return None
    m = int(np.flatnonzero(breach.any(axis=0))[0])
    j = int(np.flatnonzero(breach[:, m])[0])
    loc, what, _, fix = _start_field(fleet, known[m])
    at = float(obstacles[j].distance_normal(p[m:m + 1])[0][0])
    if at <= 0.0:
        return f"{loc}: {what} is inside obstacles.{j}; {fix} out of it"
    if at < om - _TOL_M:
        return (f"{loc}: {what} is {_m(at)} m from obstacles.{j} (safety.obstacle_margin_m is "
                f"{_m(om)} m); {fix} further from it")
    passes = "through" if seg[j, m] <= 0.0 else f"{_m(seg[j, m])} m from"
    return (f"{loc}: the vertical take-off from {what} to z = {_m(top)} m passes {passes} "
            f"obstacles.{j} (safety.obstacle_margin_m is {_m(om)} m); {fix} out from under it")


def _goals_clear(fleet: _Fleet) -> str | None:
    """Each goal of the file keeps its margins (:func:`_goal_margins`)."""
    for k, point in enumerate(fleet.mission.goals.points):
        msg = _goal_margins(fleet.mission, np.asarray(point, dtype=float))
        if msg is not None:
            return f"goals.points.{k}: {msg}"
    return None


def _goal_margins(mission: Mission, g: np.ndarray) -> str | None:
    """Goal ``g`` (3,) keeps ``wall_margin_m`` from the floor (and, with walls, the ceiling and
    walls) and ``obstacle_margin_m`` from every obstacle; else why not, as ``goal [x, y, z] is
    ...``. The one rule for the file's goals and the live ones (:func:`live_goal_refusal`)."""
    arena, safety = mission.arena, mission.safety
    wm, om = safety.wall_margin_m, safety.obstacle_margin_m
    lo, hi = arena.lo, arena.hi
    where = f"goal {_pt(g)}"
    if g[2] - lo[2] < wm - _TOL_M:
        return (f"{where} is {_m(g[2] - lo[2])} m above the floor (safety.wall_margin_m is "
                f"{_m(wm)} m); raise its z to at least {_m(lo[2] + wm)} m")
    if arena.walls:
        if hi[2] - g[2] < wm - _TOL_M:
            return (f"{where} is {_m(hi[2] - g[2])} m under the ceiling z = {_m(hi[2])} "
                    f"(safety.wall_margin_m is {_m(wm)} m); lower its z to at most "
                    f"{_m(hi[2] - wm)} m")
        gaps = np.concatenate([g[:2] - lo[:2], hi[:2] - g[:2]])
        face = int(np.argmin(gaps))
        if gaps[face] < wm - _TOL_M:
            wall = (lo if face < 2 else hi)[face % 2]
            return (f"{where} is {_m(gaps[face])} m from the wall {_WALLS[face]} = "
                    f"{_m(wall)} (safety.wall_margin_m is {_m(wm)} m); move it at least "
                    f"{_m(wm)} m inside")
    for j, obs in enumerate(mission.obstacle_models()):
        d = float(obs.distance_normal(g[None, :])[0][0])
        if d <= 0.0:
            return f"{where} is inside obstacles.{j}"
        if d < om - _TOL_M:
            return (f"{where} is {_m(d)} m from obstacles.{j} (safety.obstacle_margin_m is "
                    f"{_m(om)} m); move it further away")
    return None


def live_goal_refusal(mission: Mission, point: object,
                      came_from: np.ndarray | None = None) -> str | None:
    """Why the swarm may not be sent to the live goal ``point`` (m, world ENU), as one line, or
    None if it may: the rules a goal of the file meets at load, applied to one goal.

    In order: three finite numbers; inside the arena; the margins of :func:`_goal_margins`
    (floor, ceiling, walls, obstacles); with walls, the formation's slots at the goal, at the
    heading of Eq. (1) from ``came_from`` ((3,) m: where the swarm is; default the starts'
    barycenter), as :func:`_formation_fits` checks each goal of the file. Every vehicle of the
    mission counts, flying or not, as at load.
    """
    try:
        g = np.asarray(point, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return f"goal must be three numbers [x, y, z] in metres, got {point!r}"
    if not np.all(np.isfinite(g)):
        return f"goal must be three finite numbers, got {g.tolist()}"
    arena = mission.arena
    if not arena.contains(g):
        return f"goal {_pt(g)} is outside the arena {_pt(arena.lo)}..{_pt(arena.hi)}"
    msg = _goal_margins(mission, g)
    if msg is not None or not arena.walls:
        return msg
    vehicles = mission.vehicle_list()
    start = mission.start_positions().mean(axis=0) if came_from is None else came_from
    alpha = formation_angle(np.asarray(start, dtype=float), g, 0.0)
    return _formation_at(mission, len(vehicles), g, alpha)


def _formation_fits(fleet: _Fleet) -> str | None:
    """At each goal, the formation's slots (Eq. (2), centred on the goal, at the heading of
    Eq. (1) from the previous goal in flight order, or from the starts' barycenter for the
    first) keep ``wall_margin_m`` from the walls (:func:`_formation_at`). Only with walls; the
    formation is planar, so the goal's own check covers floor and ceiling."""
    mission = fleet.mission
    if not mission.arena.walls:
        return None
    n = len(fleet.vehicles)
    came_from = fleet.starts.mean(axis=0)
    alpha = 0.0
    for k in mission.goals.order_indices():
        goal = np.asarray(mission.goals.points[k], dtype=float)
        alpha = formation_angle(came_from, goal, alpha)
        came_from = goal
        msg = _formation_at(mission, n, goal, alpha)
        if msg is not None:
            return f"goals.points.{k}: {msg}"
    return None


def _formation_at(mission: Mission, n: int, goal: np.ndarray, alpha: float) -> str | None:
    """The formation of ``n`` vehicles centred on ``goal`` at heading ``alpha`` (rad) keeps
    ``wall_margin_m`` from the walls; else why not, as ``the <shape> formation ...``."""
    arena = mission.arena
    shape, spacing = mission.formation.shape, mission.formation.spacing
    wm = mission.safety.wall_margin_m
    lo, hi = arena.lo[:2] + wm, arena.hi[:2] - wm
    slots = formation(shape, n, alpha, spacing)[:, :2] + goal[:2]
    over = np.concatenate([lo - slots.min(axis=0), slots.max(axis=0) - hi])  # x-,y-,x+,y+
    face = int(np.argmax(over))
    if over[face] <= _TOL_M:
        return None
    axis = face % 2
    wall = (arena.lo if face < 2 else arena.hi)[axis]
    what = (f"the {shape} formation of {n} vehicles (formation.spacing "
            f"{_m(spacing)} m) at goal {_pt(goal)}, heading {math.degrees(alpha):.0f} deg "
            f"(Eq. (1))")
    width = float(np.ptp(slots[:, axis]))
    room = float(hi[axis] - lo[axis])
    if width > room + _TOL_M:
        return (f"{what}, is {_m(width)} m across along {_WALLS[face]}, more than the "
                f"{_m(room)} m the arena leaves inside safety.wall_margin_m ({_m(wm)} m); "
                f"lower formation.spacing or enlarge the arena")
    clearance = wm - float(over[face])
    named = f"the wall {_WALLS[face]} = {_m(wall)}"
    reach = (f"comes {_m(clearance)} m from {named}" if clearance >= 0
             else f"crosses {named} by {_m(-clearance)} m")
    shift = math.ceil(float(over[face]) * 1000.0) / 1000.0
    return (f"{what}, {reach} (safety.wall_margin_m is {_m(wm)} m); move the goal at least "
            f"{_m(shift)} m away from that wall")
