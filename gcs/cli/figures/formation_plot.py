"""``gcs formation --plot``: a formation's slots seen from above, to scale.

Slots are (N, 3) m in world ENU axes relative to the formation's centre (what
:func:`gcs.formation.shapes.formation` returns). Every shape, including the one-dimensional
``line`` and ``column``, is drawn at equal scale in both axes inside a box at least one spacing
larger than the slots on every side, so no axis can collapse to zero height.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from gcs.cli.figures.common import new_figure

__all__ = ["formation_figure", "plot_formation"]

_AXES_IN = 5.5  # the longer side of the plotting box, inches


def _pad(slots: np.ndarray) -> float:
    """How far the box reaches past the outermost slots, m: the closest pair's distance."""
    xy = slots[:, :2]
    if len(xy) < 2:
        return 0.5
    d = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1))
    d = d[np.triu_indices(len(xy), 1)]
    d = d[d > 1e-9]
    return float(d.min()) if len(d) else 0.5


def _limits(slots: np.ndarray, heading_rad: float | None) -> tuple[tuple[float, float],
                                                                   tuple[float, float]]:
    """x and y limits (m): the slots' box (and the origin, where the heading arrow starts)
    plus the pad; the shorter side at least a third of the longer so a line still reads as one
    drawn in a plane."""
    pad = _pad(slots)
    pts = np.vstack([slots[:, :2], [[0.0, 0.0]]])
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    if heading_rad is not None:
        h = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        tip = _arrow_length(slots, heading_rad) * h
        lo, hi = np.minimum(lo, tip - 0.6 * pad), np.maximum(hi, tip + 0.6 * pad)
    span = hi - lo
    need = max(span.max() / 3.0, 2.0 * pad)
    for i in range(2):
        if span[i] < need:
            mid = (lo[i] + hi[i]) / 2.0
            lo[i], hi[i] = mid - need / 2.0, mid + need / 2.0
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _arrow_length(slots: np.ndarray, heading_rad: float) -> float:
    """From the centre to just past the formation's front (m), so the head shows."""
    h = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    front = float((slots[:, :2] @ h).max()) if len(slots) else 0.0
    return max(front + 0.8 * _pad(slots), _pad(slots))


def formation_figure(slots: np.ndarray, title: str,
                     heading_rad: float | None = None) -> Figure:
    """The figure of ``slots`` ((N, 3) m): each slot a numbered dot, the formation centre,
    and, with ``heading_rad`` (rad, counter-clockwise from east), the direction of travel."""
    slots = np.asarray(slots, dtype=float).reshape(-1, 3)
    (x0, x1), (y0, y1) = _limits(slots, heading_rad)
    # The figure takes the box's shape, so a line is not a thin strip in a square of white.
    ratio = (y1 - y0) / (x1 - x0)
    aw, ah = (_AXES_IN, _AXES_IN * ratio) if ratio <= 1 else (_AXES_IN / ratio, _AXES_IN)
    width = max(aw + 1.3, 4.8)
    fig = new_figure(width, ah + 1.9)
    ax = fig.add_subplot()
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_autoscale_on(False)
    if heading_rad is not None:
        length = _arrow_length(slots, heading_rad)
        tip = (length * math.cos(heading_rad), length * math.sin(heading_rad))
        ax.annotate("", tip, (0.0, 0.0), zorder=1,
                    arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 2.0,
                                "alpha": 0.6, "mutation_scale": 18})
        ax.plot([], [], color="tab:red", lw=2.0, alpha=0.6,
                label=f"heading {math.degrees(heading_rad):g} deg from east")
    ax.plot(slots[:, 0], slots[:, 1], "o", ms=14, color="tab:blue", zorder=3,
            label="slot (number = slot index)")
    for k, (x, y, _) in enumerate(slots):
        ax.annotate(str(k), (x, y), ha="center", va="center", color="white", fontsize=7,
                    zorder=4)
    ax.plot(0.0, 0.0, "+", color="k", ms=10, mew=1.5, zorder=5,
            label="formation centre (where the goal is)")
    ax.set_xlabel("x, east of the centre (m)")
    ax.set_ylabel("y, north of the centre (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncols=3 if width > 6.5 else 1, fontsize=8,
               frameon=False)
    return fig


def plot_formation(slots: np.ndarray, path: str | Path, title: str,
                   heading_rad: float | None = None) -> None:
    """Write :func:`formation_figure` of ``slots`` ((N, 3) m) as a PNG at ``path``; an
    :class:`OSError` if it cannot be written (the caller names the option)."""
    formation_figure(slots, title, heading_rad).savefig(Path(path))
