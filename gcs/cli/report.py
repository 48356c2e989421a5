"""The figures of ``gcs report`` and ``gcs formation --plot``; they live in
:mod:`gcs.cli.figures` (one module per figure). Importing this module loads matplotlib."""

from __future__ import annotations

from gcs.cli.figures import make_report, plot_formation

__all__ = ["make_report", "plot_formation"]
