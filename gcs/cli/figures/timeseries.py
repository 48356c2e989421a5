"""The paper's Figs. 9, 10 and 11: formation error, separation, and obstacle and wall distances
over the run's time (s), each safety distance against its margin from the mission's ``safety:``
section."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from gcs.cli.figures.common import (
    lowest,
    margin,
    margin_label,
    mark_events,
    mark_lowest,
    new_figure,
    time_legend,
)
from gcs.flight.steplog import FlightLog
from gcs.formation.metrics import wall_distance
from gcs.formation.obstacles import Room

__all__ = ["fig9_formation_error", "fig10_min_separation", "fig11_obstacles_and_walls",
           "wall_distance_series"]

_NO_MARGINS = "no safety margins in this log (written before logs carried them)"


def _axes(title: str, ylabel: str) -> tuple[Figure, object]:
    fig = new_figure(8.0, 5.0)
    ax = fig.add_subplot()
    ax.set_xlabel("time since the start of the run (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig, ax


def _margin_line(ax: object, value: float | None, key: str, color: str) -> None:
    if value is not None:
        ax.axhline(value, color=color, lw=1.2, ls="--", label=margin_label(value, key))


def fig9_formation_error(log: FlightLog) -> Figure:
    fig, ax = _axes("Formation error (Fig. 9)", "mean distance to the formation slot (m)")
    t, v = log.series("formation_error")
    ax.plot(t, v, lw=1.3, color="tab:blue",
            label="formation error: mean distance of the vehicles to their slots")
    mark_events(ax, log)
    ax.set_ylim(bottom=0)
    time_legend(fig, ax)
    return fig


def fig10_min_separation(log: FlightLog) -> Figure:
    fig, ax = _axes("Minimal distance between drones (Fig. 10)",
                    "smallest distance between two vehicles (m)")
    t, v = log.series("min_separation")
    ax.plot(t, v, lw=1.3, color="tab:blue",
            label=f"min separation, centre to centre ({lowest(t, v)})")
    mark_lowest(ax, t, v, "tab:blue")
    m = margin(log, "min_separation_m")
    _margin_line(ax, m, "min_separation_m", "tab:red")
    mark_events(ax, log)
    ax.set_ylim(bottom=0)
    time_legend(fig, ax, None if m is not None else _NO_MARGINS)
    return fig


def wall_distance_series(log: FlightLog) -> tuple[np.ndarray, np.ndarray]:
    """(t, smallest distance of a vehicle to a wall or the ceiling) per step, s and m, from
    the logged positions and the header's arena (as the run's verdict measures it: the floor,
    where vehicles take off and land, is left out). NaN without an arena or positions."""
    arena = log.header.get("arena") or {}
    t = np.array([np.nan if s.get("t") is None else s["t"] for s in log.steps], dtype=float)
    d = np.full(len(log.steps), np.nan)
    if "lo" not in arena or "hi" not in arena:
        return t, d
    room = Room(tuple(arena["lo"]), tuple(arena["hi"]))
    for k, s in enumerate(log.steps):
        q = np.array([[np.nan if c is None else c for c in p] for p in s.get("positions") or []],
                     dtype=float).reshape(-1, 3)
        q = q[np.isfinite(q).all(axis=1)]
        if len(q):
            d[k] = float(wall_distance(q, room).min())
    return t, d


def fig11_obstacles_and_walls(log: FlightLog) -> Figure:
    fig, ax = _axes("Minimal distance to the obstacles and walls (Fig. 11)",
                    "smallest distance of a vehicle (m)")
    t, v = log.series("min_obstacle_distance")
    if np.isfinite(v).any():
        ax.plot(t, v, lw=1.3, color="tab:blue",
                label=f"min distance to an obstacle's surface ({lowest(t, v)})")
        mark_lowest(ax, t, v, "tab:blue")
    tw, w = wall_distance_series(log)
    ax.plot(tw, w, lw=1.3, color="tab:green",
            label=f"min distance to a wall or the ceiling ({lowest(tw, w)})")
    mark_lowest(ax, tw, w, "tab:green")
    mo, mw = margin(log, "obstacle_margin_m"), margin(log, "wall_margin_m")
    _margin_line(ax, mo, "obstacle_margin_m", "tab:blue")
    if mw is not None and mw == mo and np.isfinite(v).any():
        # One line for two equal margins, labelled with both keys.
        ax.lines[-1].set_label(margin_label(mw, "obstacle_margin_m = safety.wall_margin_m"))
        ax.lines[-1].set_color("tab:red")
    else:
        _margin_line(ax, mw, "wall_margin_m", "tab:green")
    mark_events(ax, log)
    ax.set_ylim(bottom=0)
    time_legend(fig, ax, None if mo is not None or mw is not None else _NO_MARGINS)
    return fig
