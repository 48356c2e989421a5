"""The pictures ``gcs`` draws: the paper's Figs. 9, 10, 11 and the Fig. 7 top view from a step
log (``gcs report``), and a formation's slots (``gcs formation --plot``).

One module per figure. Matplotlib figures without pyplot, saved by the non-interactive Agg
backend; importing this package loads matplotlib (~0.5 s), so only the commands that draw do.
"""

from __future__ import annotations

from gcs.cli.figures.common import ReportError
from gcs.cli.figures.formation_plot import formation_figure, plot_formation
from gcs.cli.figures.report import FIGURE_FILES, make_report, report_figures

__all__ = ["FIGURE_FILES", "ReportError", "formation_figure", "make_report", "plot_formation",
           "report_figures"]
