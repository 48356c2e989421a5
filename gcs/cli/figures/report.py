"""``gcs report LOG --out DIR``: the four PNG figures of a step log."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from gcs.cli.figures.common import output_folder, save
from gcs.cli.figures.timeseries import (
    fig9_formation_error,
    fig10_min_separation,
    fig11_obstacles_and_walls,
)
from gcs.cli.figures.topview import fig7_top_view
from gcs.flight.steplog import FlightLog, LogError, read_log

__all__ = ["FIGURE_FILES", "make_report", "report_figures"]

# File name -> figure. The names are the ones the README links to.
FIGURE_FILES: dict[str, Callable[[FlightLog], Figure]] = {
    "fig9_formation_error.png": fig9_formation_error,
    "fig10_min_separation.png": fig10_min_separation,
    "fig11_min_obstacle_distance.png": fig11_obstacles_and_walls,
    "fig7_trajectories.png": fig7_top_view,
}


def report_figures(log: FlightLog) -> dict[str, Figure]:
    """The figures of ``log``, by file name (not saved)."""
    return {name: draw(log) for name, draw in FIGURE_FILES.items()}


def make_report(log_path: str | Path, out_dir: str | Path,
                log: FlightLog | None = None) -> list[Path]:
    """Write the four PNG figures of the step log ``log_path`` into ``out_dir`` (created if
    missing); their paths. :class:`~gcs.flight.steplog.LogError` for a file that is not a
    usable log, :class:`~gcs.cli.figures.common.ReportError` when a figure cannot be written.
    ``log``: the log already read from ``log_path``."""
    log = log if log is not None else read_log(log_path)
    if not log.steps:
        raise LogError(f"{log_path} has no control steps to plot (the run ended before "
                       "take-off); pass the log of a run that flew")
    out = output_folder(out_dir)
    paths = []
    for name, draw in FIGURE_FILES.items():
        path = out / name
        try:
            fig = draw(log)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            # A record with a field missing or of the wrong kind: a damaged or foreign file.
            raise LogError(f"{log_path}: a record lacks what {name} needs ({type(exc).__name__}: "
                           f"{exc}); pass a step log {_WHOSE}") from None
        save(fig, path)
        paths.append(path)
    return paths


_WHOSE = "written by `gcs start --log` or `gcs simulate --log`"
