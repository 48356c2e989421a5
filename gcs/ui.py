"""Terminal output: progress while a mission runs, and the summary table. rich, on stderr."""

from __future__ import annotations

from types import TracebackType
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

__all__ = ["SimProgress", "print_summary"]


class SimProgress:
    """Goals reached as a bar, with simulated time, phase and safety figures beside it."""

    def __init__(self, enabled: bool, goals: int):
        self.enabled = enabled
        self._goals = goals
        self._progress: Progress | None = None
        self._task: Any = None

    def __enter__(self) -> SimProgress:
        if self.enabled:
            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("goal {task.completed:.0f}/{task.total:.0f}"),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task("simulating", total=self._goals, info="")
        return self

    def update(self, info: dict[str, Any]) -> None:
        if self._progress is None:
            return
        sep = info.get("min_separation")
        err = info.get("formation_error")
        text = f"t={info['t']:6.1f}s {info['phase']:<7}"
        if sep is not None and sep != float("inf"):
            text += f" min sep {sep:.2f} m"
        if err is not None:
            text += f" form err {err:.2f} m"
        self._progress.update(self._task, completed=info.get("goal", 0), info=text)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()


def print_summary(summary: dict[str, Any]) -> None:
    table = Table(title="mission summary", show_header=False)
    table.add_column("figure", style="bold")
    table.add_column("value")
    for k, v in summary.items():
        table.add_row(k, "" if v is None else str(v))
    Console(stderr=True).print(table)
