"""Terminal output: progress while a mission runs, and the summary table. rich, on stderr."""

from __future__ import annotations

import enum
import time
from collections.abc import Mapping
from types import TracebackType
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

if TYPE_CHECKING:
    from gcs.mission.status import LiveGoal, MissionEvent, MissionStatus, MissionSummary

__all__ = ["LiveStatus", "SimProgress", "print_summary"]


def _name(value: object) -> str:
    """An enum member's value (``Phase.GOALS`` -> ``goals``), anything else as ``str``."""
    return str(value.value) if isinstance(value, enum.Enum) else str(value)


class SimProgress:
    """Goals reached as a bar, with simulated time, phase and safety figures beside it.

    :meth:`update` takes the fast-time simulator's progress record: ``t`` (s, simulated),
    ``phase``, ``goal`` (goals reached), ``goals_total``, ``min_separation`` and
    ``formation_error`` (m, or None).
    """

    def __init__(self, enabled: bool, goals: int):
        self.enabled = enabled
        self._goals = goals
        self._progress: Progress | None = None
        self._task: TaskID | None = None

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

    def update(self, info: Mapping[str, Any]) -> None:
        if self._progress is None or self._task is None:
            return
        sep = info.get("min_separation")
        err = info.get("formation_error")
        text = f"t={info['t']:6.1f}s {_name(info['phase']):<7}"
        if sep is not None and sep != float("inf"):
            text += f" min sep {sep:.2f} m"
        if err is not None:
            text += f" form err {err:.2f} m"
        self._progress.update(self._task, completed=info.get("goal", 0), info=text)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()


def _live_goal_line(g: LiveGoal) -> str:
    """One live goal of the summary: who, where, when, and what became of it."""
    when = time.strftime("%H:%M:%S", time.localtime(g.received_s))
    where = "[" + ", ".join(f"{v:g}" for v in g.position) + "]"
    text = f"{g.number}. {where} from {g.sender or '-'} at {when}: "
    if not g.accepted:
        return text + f"refused: {g.reason}"
    text += f"accepted, {g.outcome.value}"
    if g.replaced:
        text += f" (replaced {g.replaced})"
    return text


def _goals_line(summary: MissionSummary) -> str:
    text = f"{summary.goals_reached}/{summary.goals_total} of the mission's"
    if summary.mission_goals_skipped:
        text += f", {summary.mission_goals_skipped} replaced by live goals (not flown)"
    return text


def print_summary(summary: MissionSummary) -> None:
    """The mission summary as a two-column table; ``vehicles_final`` as a landed count, the
    mission's goals apart from the live goals, one line per live goal."""
    table = Table(title="mission summary", show_header=False)
    table.add_column("figure", style="bold")
    table.add_column("value")
    for k, v in summary.as_dict().items():
        if k in ("goals_total", "mission_goals_skipped"):
            continue  # in goals_reached's line
        if k == "goals_reached":
            table.add_row(k, _goals_line(summary))
            continue
        if k == "outcome":
            table.add_row(k, str(v), style=None if summary.completed else "bold yellow")
            continue
        if k == "live_goals":
            lines = [_live_goal_line(g) for g in summary.live_goals]
            table.add_row(k, "\n".join(lines) if lines else "none")
            continue
        if k == "interrupted":
            if v:
                table.add_row(k, "yes: Ctrl-C; every vehicle was told to land", style="bold red")
            continue
        if k == "vehicles_final" and isinstance(v, dict):
            down = [vid for vid, f in v.items()
                    if f.get("armed") is False and f.get("landed") == "on_ground"]
            others = [f"{vid} ({f.get('landed')}, armed={f.get('armed')})"
                      for vid, f in v.items() if vid not in down]
            text = f"{len(down)}/{len(v)} landed and disarmed"
            table.add_row(k, text + ("; " + ", ".join(others) if others else ""))
            continue
        if k == "first_violation":
            if summary.first_violation is not None:
                table.add_row(k, summary.first_violation.describe(), style="bold red")
            continue
        if k == "safe":
            table.add_row(k, "yes" if v else "NO", style=None if v else "bold red")
            continue
        table.add_row(k, "" if v is None else str(v))
    Console(stderr=True).print(table)


def _metres(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} m"


class LiveStatus:
    """The live display of ``gcs start``: phase, goal, vehicles, formation error, separation.

    :meth:`status` takes each :class:`~gcs.mission.status.MissionStatus` the service publishes
    and redraws at most every ``min_period_s`` (s); :meth:`event` keeps the last events under
    the table (or prints them when the table is off but the display is on).
    """

    def __init__(self, enabled: bool, mission_name: str, vehicles: int, min_period_s: float = 0.2):
        self.enabled = enabled
        self.mission_name = mission_name
        self.vehicles = vehicles
        self.min_period_s = min_period_s
        self._live: Live | None = None
        self._last = 0.0
        self._events: list[str] = []
        self._latest: MissionStatus | None = None

    def __enter__(self) -> LiveStatus:
        if self.enabled:
            self._live = Live(self._render(None), console=Console(stderr=True),
                              refresh_per_second=5, transient=False)
            self._live.start()
        return self

    def _render(self, st: MissionStatus | None) -> Table:
        table = Table(title=f"gcs start: {self.mission_name}", show_header=False, min_width=50)
        table.add_column("", style="bold")
        table.add_column("")
        if st is None:
            table.add_row("phase", "starting")
            return table
        goal = "-" if st.goal is None else "(" + ", ".join(f"{v:.1f}" for v in st.goal) + ")"
        table.add_row("phase", _name(st.phase))
        if st.goal_source:  # a live goal: say who sent it, never count it as the mission's
            table.add_row("goal", f"live, from {st.goal_source} {goal} (mission goals passed: "
                                  f"{min(st.goal_index, st.goals_total)}/{st.goals_total})",
                          style="yellow")
        else:
            table.add_row("goal",
                          f"{min(st.goal_index + 1, st.goals_total)}/{st.goals_total} {goal}")
        table.add_row("vehicles", f"{len(st.connected)}/{self.vehicles} connected, "
                                  f"{len(st.active)} in formation"
                                  + (f", lost: {', '.join(st.lost)}" if st.lost else ""))
        table.add_row("formation error", _metres(st.formation_error_m))
        table.add_row("min separation", "-" if st.min_separation_m is None
                      else f"{st.min_separation_m:.3f} m now, "
                           f"{_metres(st.lowest_separation_m)} lowest")
        table.add_row("status", st.message)
        for e in self._events[-4:]:
            table.add_row("", f"[dim]{e}[/dim]")
        return table

    def status(self, st: MissionStatus) -> None:
        now = time.monotonic()
        self._latest = st
        if self._live is None or now - self._last < self.min_period_s:
            return
        self._last = now
        self._live.update(self._render(st))

    def event(self, event: MissionEvent | str, vehicle_id: str | None, detail: str) -> None:
        text = f"{_name(event)}: {vehicle_id + ': ' if vehicle_id else ''}{detail}"
        self._events.append(text)
        if self._live is None and self.enabled:
            Console(stderr=True).print(text)

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            if self._latest is not None:
                self._live.update(self._render(self._latest))
            self._live.stop()
