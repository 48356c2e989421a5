"""What the figures share: the figure itself, saving it, the output folder, the safety margins a
log carries, and the marks of a flight's events on a time axis (s)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gcs.flight.steplog import FlightLog

__all__ = [
    "LIVE_GOAL_COLOUR",
    "ReportError",
    "lowest",
    "margin",
    "margin_label",
    "mark_events",
    "mark_lowest",
    "new_figure",
    "output_folder",
    "save",
    "time_legend",
]


class ReportError(Exception):
    """A figure could not be written (the output folder, the disk); one line for the user."""


def new_figure(width_in: float = 8.0, height_in: float = 4.5) -> Figure:
    # Constrained layout makes room for legends placed outside the axes.
    return Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")


def output_folder(out_dir: str | Path) -> Path:
    """``out_dir``, created with its parents if missing; :class:`ReportError` if it cannot be."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out {out} is a file, not a folder; pass a folder for the figures")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ReportError(f"cannot create the folder --out {out} ({why}); pass a folder you "
                          "can write to") from None
    return out


def save(fig: Figure, path: Path) -> None:
    try:
        fig.savefig(path)
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ReportError(f"cannot write {path} ({why}); pass --out a folder you can "
                          "write to") from None


def margin(log: FlightLog, key: str) -> float | None:
    """A safety distance (m) of the mission, from the log's header; None in logs from before
    the header carried the ``safety`` section."""
    v = (log.header.get("safety") or {}).get(key)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def margin_label(value: float, key: str) -> str:
    return f"safety margin {value:.2f} m (safety.{key})"


LIVE_GOAL_COLOUR = "darkgoldenrod"  # in every figure; apart from the vehicles' tab10 colours

# Event -> (legend label, line style, colour).
_EVENT_STYLE: dict[str, tuple[str, str, str]] = {
    "goal_reached": ("goal reached", "--", "0.55"),
    "goal": ("live goal set (operator)", ":", LIVE_GOAL_COLOUR),
    "vehicle_lost": ("vehicle lost", "-.", "tab:red"),
    "safety_fallback": ("safety filter fallback", (0, (1, 3)), "tab:orange"),
}


def _phase_spans(log: FlightLog) -> list[tuple[float, float, str]]:
    """Runs of consecutive steps out of the goal phase: (t0, t1, phase), s."""
    spans: list[tuple[float, float, str]] = []
    for s in log.steps:
        t, phase = s.get("t"), s.get("phase")
        if t is None or phase == "goals":
            continue
        if spans and spans[-1][2] == phase:
            spans[-1] = (spans[-1][0], t, phase)
        else:
            spans.append((t, t, phase))
    return spans


def mark_events(ax: Axes, log: FlightLog) -> None:
    """Vertical lines at goals reached, live goals set and vehicles lost; shading where the
    swarm was not flying its goals (take-off, landing), each with a legend entry."""
    labelled: set[str] = set()
    for t0, t1, phase in _phase_spans(log):
        label = ("take-off / landing (no formation control)" if phase in ("takeoff", "land")
                 else phase)
        ax.axvspan(t0, t1, color="0.92", zorder=0,
                   label=None if label in labelled else label)
        labelled.add(label)
    for e in log.events:
        style = _EVENT_STYLE.get(str(e.get("event")))
        t = e.get("t")
        if style is None or t is None:
            continue
        label, ls, color = style
        ax.axvline(t, color=color, lw=0.9, ls=ls, label=None if label in labelled else label)
        labelled.add(label)


def lowest(t: Any, v: Any) -> str:
    """``lowest 0.213 m at t = 31.2 s`` for a series with a finite value, else ``no data``."""
    ok = np.isfinite(v)
    if not ok.any():
        return "no data"
    k = int(np.nanargmin(np.where(ok, v, np.nan)))
    return f"lowest {v[k]:.3f} m at t = {t[k]:.1f} s"


def mark_lowest(ax: Axes, t: Any, v: Any, color: str) -> None:
    """A marker on the lowest finite value of a series (the figure's point of interest)."""
    ok = np.isfinite(v)
    if ok.any():
        k = int(np.nanargmin(np.where(ok, v, np.nan)))
        first = not any(ln.get_label() == _LOWEST for ln in ax.lines)
        ax.plot(t[k], v[k], "v", color=color, ms=7, zorder=5, label=_LOWEST if first else None)


_LOWEST = "lowest point of a curve"


def time_legend(fig: Figure, ax: Axes, note: str | None = None) -> None:
    """The legend under the axes, never on the curves."""
    handles, labels = ax.get_legend_handles_labels()
    if note:
        handles.append(ax.plot([], [], " ")[0])
        labels.append(note)
    # Two columns when the labels fit side by side in the figure's width (~0.07 in a letter).
    width_in = fig.get_figwidth()
    two = 2 * max((len(s) for s in labels), default=0) * 0.07 + 1.0 < width_in
    fig.legend(handles, labels, loc="outside lower center", ncols=2 if two else 1, fontsize=8,
               frameon=False)
