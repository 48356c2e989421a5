"""``gcs report LOG --out DIR``: the paper's Figs. 9, 10 and 11 and a top-down trajectory plot
(Fig. 7) from a flight log, as PNG files; and a formation's slots (``gcs formation --plot``).

Matplotlib figures without pyplot, saved by the non-interactive Agg backend. Importing this module
loads matplotlib (~0.5 s): only the commands that draw import it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from gcs.flight.steplog import FlightLog, read_log

__all__ = ["make_report", "plot_formation"]


def _figure() -> Figure:
    return Figure(figsize=(8, 4.5), dpi=110)


def _time_plot(log: FlightLog, key: str, ylabel: str, title: str, path: Path,
               threshold: float | None = None) -> None:
    fig = _figure()
    ax = fig.add_subplot()
    t, v = log.series(key)
    ax.plot(t, v, lw=1.2)
    for e in log.events:
        if e.get("event") in ("goal_reached", "goal"):
            ax.axvline(e["t"], color="0.7", lw=0.8, ls="--")
    if threshold is not None:
        ax.axhline(threshold, color="tab:red", lw=1, ls=":", label=f"{threshold} m")
        ax.legend(loc="upper right")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def _trajectories(log: FlightLog, path: Path) -> None:
    fig = _figure()
    ax = fig.add_subplot()
    arena = log.header.get("arena")
    if arena:
        lo, hi = arena["lo"], arena["hi"]
        ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False,
                               ec="k", lw=1.5))
    for o in log.header.get("obstacles", []):
        kind = o.get("type")
        if kind == "sphere":
            ax.add_patch(Circle(o["center"][:2], o["radius"], color="tab:gray", alpha=0.5))
        elif kind == "cylinder":
            ax.add_patch(Circle(o["center"], o["radius"], color="tab:gray", alpha=0.5))
        elif kind == "box":
            ax.add_patch(Rectangle(o["min"][:2], o["max"][0] - o["min"][0],
                                   o["max"][1] - o["min"][1], color="tab:gray", alpha=0.5))
    for vid, track in log.tracks().items():
        line, = ax.plot(track[:, 0], track[:, 1], lw=1, label=vid)
        ax.plot(track[-1, 0], track[-1, 1], "o", color=line.get_color(), ms=4)
    goals = log.header.get("goals", [])
    for k, g in enumerate(goals):
        ax.plot(g[0], g[1], "*", color="tab:red", ms=14)
        ax.annotate(f"goal {k + 1}", (g[0], g[1]), textcoords="offset points", xytext=(6, 6))
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title("Trajectories, top view (Fig. 7)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    fig.savefig(path)


def make_report(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the four PNG figures for ``log_path`` into ``out_dir``; returns their paths."""
    log = read_log(log_path)
    if not log.steps:
        raise ValueError(f"{log_path}: the log has no control steps to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / n for n in ("fig9_formation_error.png", "fig10_min_separation.png",
                               "fig11_min_obstacle_distance.png", "fig7_trajectories.png")]
    _time_plot(log, "formation_error", "average distance to formation position (m)",
               "Formation error (Fig. 9)", paths[0])
    _time_plot(log, "min_separation", "minimal distance between drones (m)",
               "Minimal distance between drones (Fig. 10)", paths[1], threshold=0.2)
    _time_plot(log, "min_obstacle_distance", "minimal distance to the obstacles (m)",
               "Minimal distance to the obstacles (Fig. 11)", paths[2], threshold=0.2)
    _trajectories(log, paths[3])
    return paths


def plot_formation(slots: np.ndarray, path: str | Path, title: str) -> None:
    """Draw formation slots ((N, 3) m) with their indices and the heading arrow."""
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(slots[:, 0], slots[:, 1], "o", ms=10)
    for k, (x, y, _) in enumerate(slots):
        ax.annotate(str(k), (x, y), ha="center", va="center", color="white", fontsize=7)
    ax.plot(0, 0, "+", color="k")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.margins(0.15)
    fig.tight_layout()
    fig.savefig(path)
