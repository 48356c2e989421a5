"""Fig. 7: the trajectories seen from above (world ENU x east, y north, m), with the arena's
walls and their margin, the obstacles, where each vehicle started, snapshots of the formation at
the instants the goal changed, the mission's goals and the live goals an operator set."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle
from scipy.spatial import ConvexHull

from gcs.cli.figures.common import LIVE_GOAL_COLOUR, margin, new_figure
from gcs.flight.steplog import FlightLog

__all__ = ["GoalLeg", "fig7_top_view", "goal_legs", "snapshot_steps"]

_SAME_M = 1e-3  # two logged goals this close are the same goal
_MAX_SNAPSHOTS = 7


@dataclass(frozen=True)
class GoalLeg:
    """A stretch of the run flown towards one goal: from step ``first`` (at ``t_s``, s)."""

    first: int
    t_s: float
    goal: tuple[float, float, float]
    live: bool  # set by an operator (not one of the mission file's goals)
    mission_index: int | None  # which of the header's goals, for a mission goal


def goal_legs(log: FlightLog) -> list[GoalLeg]:
    """Each change of the goal flown, in order. A goal is live when it is not the mission goal
    the step's ``goal_index`` names, or a ``goal`` event (a live goal set) came at that step."""
    mission_goals = [np.asarray(g, dtype=float) for g in log.header.get("goals", [])]
    live_times = [e["t"] for e in log.events if e.get("event") == "goal" and e.get("t") is not None]
    # A live goal's event and the first step flown towards it are at most a step apart.
    times = np.array([s["t"] for s in log.steps if s.get("t") is not None], dtype=float)
    step_dt = 1e-6 + (float(np.median(np.diff(times))) if len(times) > 1 else 0.0)
    legs: list[GoalLeg] = []
    prev: np.ndarray | None = None
    for k, s in enumerate(log.steps):
        g = s.get("goal")
        if g is None or None in g or s.get("t") is None:
            prev = None
            continue
        goal = np.asarray(g, dtype=float)
        if prev is not None and np.linalg.norm(goal - prev) < _SAME_M:
            continue
        prev = goal
        t = float(s["t"])
        i = s.get("goal_index")
        named = (isinstance(i, int) and 0 <= i < len(mission_goals)
                 and np.linalg.norm(mission_goals[i] - goal) < _SAME_M)
        live = not named or any(abs(t - lt) <= step_dt for lt in live_times)
        legs.append(GoalLeg(k, t, (float(goal[0]), float(goal[1]), float(goal[2])), live,
                            i if named and not live else None))
    return legs


def snapshot_steps(log: FlightLog, legs: list[GoalLeg]) -> list[int]:
    """Steps to draw the formation at: the first step flown towards each goal (the first one is
    the formation as it leaves after take-off) and the last step before landing; at most
    :data:`_MAX_SNAPSHOTS`, spread evenly."""
    picks = [leg.first for leg in legs]
    flown = [k for k, s in enumerate(log.steps) if s.get("goal") is not None]
    if flown and flown[-1] not in picks:
        picks.append(flown[-1])
    if not picks and log.steps:
        picks = [len(log.steps) - 1]
    if len(picks) > _MAX_SNAPSHOTS:
        keep = np.linspace(0, len(picks) - 1, _MAX_SNAPSHOTS).round().astype(int)
        picks = [picks[i] for i in sorted(set(keep))]
    return picks


def _arena(ax: Axes, log: FlightLog) -> None:
    arena = log.header.get("arena")
    if not arena:
        return
    lo, hi = arena["lo"], arena["hi"]
    ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="k",
                           lw=1.8, label="walls (arena)"))
    wm = margin(log, "wall_margin_m")
    if wm:
        ax.add_patch(Rectangle((lo[0] + wm, lo[1] + wm), hi[0] - lo[0] - 2 * wm,
                               hi[1] - lo[1] - 2 * wm, fill=False, ec="k", lw=0.8, ls="--",
                               label=f"wall margin {wm:.2f} m (safety.wall_margin_m)"))


def _obstacles(ax: Axes, log: FlightLog) -> None:
    om = margin(log, "obstacle_margin_m")
    first = True
    for k, o in enumerate(log.header.get("obstacles", [])):
        kind = o.get("type")
        label = "obstacle" if first else None
        if kind in ("sphere", "cylinder"):
            c, r = o["center"][:2], float(o["radius"])
            ax.add_patch(Circle(c, r, color="tab:gray", alpha=0.5, label=label))
            if om:
                ax.add_patch(Circle(c, r + om, fill=False, ec="tab:gray", ls="--", lw=0.8,
                                    label=(f"obstacle margin {om:.2f} m "
                                           "(safety.obstacle_margin_m)") if first else None))
        elif kind == "box":
            lo, hi = o["min"], o["max"]
            ax.add_patch(Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], color="tab:gray",
                                   alpha=0.5, label=label))
            c = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
        else:
            continue
        ax.annotate(f"obstacles.{k}", c, ha="center", va="center", fontsize=7)
        first = False


def _outline(q: np.ndarray) -> np.ndarray:
    """The snapshot's outline, (M, 2): its convex hull, or the points in order along their
    main direction when they are (nearly) on a line."""
    if len(q) >= 3:
        c = q - q.mean(axis=0)
        vt = np.linalg.svd(c, full_matrices=False)[2]
        if _is_area(q):
            return q[ConvexHull(q).vertices]
        return q[np.argsort(c @ vt[0])]
    return q


def _snapshots(ax: Axes, log: FlightLog, picks: list[int]) -> None:
    for n, k in enumerate(picks):
        s = log.steps[k]
        q = np.array([p[:2] for p in s["positions"] if None not in p], dtype=float)
        if not len(q):
            continue
        shape = _outline(q)
        closed = len(q) >= 3 and _is_area(q)
        ax.add_patch(Polygon(shape, closed=closed, fill=closed, fc="0.2", alpha=0.12 if closed
                             else 0.6, ec="0.2", lw=0.8,
                             label="formation snapshot (time in s)" if n == 0 else None))
        ax.plot(q[:, 0], q[:, 1], "o", ms=3.5, color="0.15", zorder=4)
        top = q[np.argmax(q[:, 1])]
        ax.annotate(f"t = {s['t']:.1f} s", top, textcoords="offset points", xytext=(0, 6),
                    ha="center", fontsize=7, color="0.15",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.7})


def _is_area(q: np.ndarray) -> bool:
    c = q - q.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[1] > 1e-3 * max(sv[0], 1e-9))


def _mission_goals_reached(log: FlightLog, legs: list[GoalLeg]) -> set[int]:
    """Indices of the mission goals reached: the goal of the leg flown when a
    ``goal_reached`` event came (its detail counts goals reached, not their index)."""
    out = set()
    for e in log.events:
        t = e.get("t")
        if e.get("event") != "goal_reached" or t is None:
            continue
        flying = [leg for leg in legs if leg.t_s <= t + 1e-6]
        if flying and flying[-1].mission_index is not None:
            out.add(flying[-1].mission_index)
    return out


def _goals(ax: Axes, log: FlightLog, legs: list[GoalLeg]) -> None:
    goals = log.header.get("goals", [])
    reached = _mission_goals_reached(log, legs)
    for k, g in enumerate(goals):
        done = k in reached
        ax.plot(g[0], g[1], "*", ms=15, mec="tab:red", mfc="tab:red" if done else "white",
                mew=1.5, zorder=5, label=("mission goal (reached)" if done else
                                          "mission goal (not reached: skipped or replaced)"))
        ax.annotate(f"goal {k + 1}", (g[0], g[1]), textcoords="offset points", xytext=(7, 5),
                    fontsize=8, color="tab:red")
    number = 0
    for leg in legs:
        if not leg.live:
            continue
        number += 1
        ax.plot(leg.goal[0], leg.goal[1], "D", ms=10, mfc="gold", mec=LIVE_GOAL_COLOUR,
                mew=1.5, zorder=5, label="live goal (set by an operator in flight)")
        ax.annotate(f"live goal {number}\nset at t = {leg.t_s:.1f} s", leg.goal[:2],
                    textcoords="offset points", xytext=(8, -16), fontsize=8,
                    color=LIVE_GOAL_COLOUR)


# tab10 without its red (the mission goals) and grey (the obstacles), for the vehicles.
_VEHICLE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown",
                    "tab:pink", "tab:olive", "tab:cyan")


_NAMED_PATHS = 10  # above this many vehicles the legend has one entry for all paths


def _tracks(ax: Axes, log: FlightLog) -> None:
    tracks = log.tracks()
    named = len(tracks) <= _NAMED_PATHS
    for k, (vid, track) in enumerate(tracks.items()):
        colour = _VEHICLE_COLOURS[k % len(_VEHICLE_COLOURS)]
        label = f"{vid} path" if named else ("vehicle paths" if k == 0 else None)
        ax.plot(track[:, 0], track[:, 1], lw=1 if named else 0.6, color=colour, label=label)
        ax.plot(track[0, 0], track[0, 1], "s", mfc="none", mec=colour, ms=7, mew=1.5, zorder=4)
        ax.plot(track[-1, 0], track[-1, 1], "o", color=colour, ms=4, zorder=4)
    # Legend entries for the markers, once each rather than per vehicle.
    ax.plot([], [], "s", mfc="none", mec="k", ms=7, mew=1.5, label="start (one per vehicle)")
    ax.plot([], [], "o", color="k", ms=4, label="end (one per vehicle)")


def _dedupe_legend(fig: Figure, ax: Axes) -> None:
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, object] = {}
    for h, lab in zip(handles, labels, strict=True):
        seen.setdefault(lab, h)
    fig.legend(list(seen.values()), list(seen), loc="outside right upper", fontsize=7)


def fig7_top_view(log: FlightLog) -> Figure:
    fig = new_figure(10.0, 6.5)
    ax = fig.add_subplot()
    _arena(ax, log)
    _obstacles(ax, log)
    _tracks(ax, log)
    legs = goal_legs(log)
    _snapshots(ax, log, snapshot_steps(log, legs))
    _goals(ax, log, legs)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.03)
    ax.set_xlabel("x, east (m)")
    ax.set_ylabel("y, north (m)")
    ax.set_title(f"Trajectories, top view (Fig. 7): {log.header.get('mission', '')}")
    ax.grid(alpha=0.2)
    _dedupe_legend(fig, ax)
    return fig
