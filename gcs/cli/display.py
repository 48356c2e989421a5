"""Terminal output: progress while a mission runs, and the summary table. rich, on stderr."""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Mapping, Sequence
from types import TracebackType
from typing import TYPE_CHECKING, Any

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from gcs.cli.terminal_view import (
    DEFAULT_MAX_ROWS,
    Margins,
    status_line,
    swarm_rows,
    vehicle_rows,
    vehicle_table,
)
from gcs.mission.status import OUTCOMES, Phase

if TYPE_CHECKING:
    from gcs.flight.supervisor import Supervisor
    from gcs.mission.status import (
        LiveGoal,
        MissionEvent,
        MissionStatus,
        MissionSummary,
        VehicleOutcome,
    )
    from links.base import VehicleHandle, VehicleTelemetry

__all__ = ["LiveStatus", "Margins", "SimProgress", "print_summary"]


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


def _vehicles_final_line(final: Mapping[str, VehicleOutcome], limit: int = 10) -> str:
    """``3/4 landed and disarmed; c (lost in the air, armed, last heard 12.3 s before the
    end)``: the others named with how each ended, at most ``limit`` of them."""
    others = [f"{vid} ({o.describe()})" for vid, o in final.items() if not o.down]
    text = f"{len(final) - len(others)}/{len(final)} landed and disarmed"
    if not others:
        return text
    listed = others[:limit] + ([f"and {len(others) - limit} more"] if len(others) > limit else [])
    return text + "; " + ", ".join(listed)


def _plain(value: object) -> str:
    """A summary figure for the operator: yes/no, ``-`` for nothing, never ``None``."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        return ", ".join(str(v) for v in value) if value else "none"
    return str(value)


def print_summary(summary: MissionSummary, console: Console | None = None) -> None:
    """The mission summary as a two-column table; ``vehicles_final`` as a landed count with how
    each other vehicle ended, the mission's goals apart from the live goals, one line per live
    goal, the outcome with what it means."""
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
            meaning = OUTCOMES.get(str(v))
            table.add_row(k, f"{v}: {meaning}" if meaning else str(v),
                          style=None if summary.completed else "bold yellow")
            continue
        if k == "failure":
            if v is not None and v != "interrupted":
                table.add_row(k, str(v), style="bold yellow")
            continue
        if k == "live_goals":
            lines = [_live_goal_line(g) for g in summary.live_goals]
            table.add_row(k, "\n".join(lines) if lines else "none")
            continue
        if k == "interrupted":
            if v:
                table.add_row(k, "yes: Ctrl-C; every vehicle was told to land", style="bold red")
            continue
        if k == "vehicles_final":
            if summary.vehicles_final is not None:
                final = summary.vehicles_final
                table.add_row(k, _vehicles_final_line(final),
                              style=None if all(o.down for o in final.values()) else "bold red")
            continue
        if k == "first_violation":
            if summary.first_violation is not None:
                table.add_row(k, summary.first_violation.describe(), style="bold red")
            continue
        if k == "safe":
            table.add_row(k, "yes" if v else "NO", style=None if v else "bold red")
            continue
        table.add_row(k, _plain(v))
    (console or Console(stderr=True)).print(table)


class LiveStatus:
    """The live display of ``gcs start``: elapsed time, phase, goal, vehicle counts, formation
    error, separation / obstacle / wall distance against the mission's safety margins, and one
    row per vehicle (position, slot, mode, armed, battery, link quality, telemetry age).

    :meth:`status` takes each :class:`~gcs.mission.status.MissionStatus` the service publishes
    and redraws at most every ``min_period_s`` (s); :meth:`attach` gives it the supervisor
    (whose vehicle handles hold each vehicle's telemetry); :meth:`event` keeps the last events
    under the table.

    On a terminal this is a rich Live table; otherwise (a pipe, a log file) it prints plain
    lines: every event as it comes, and the swarm's line at each phase change and at most every
    ``plain_period_s`` (s) in between. At most ``max_rows`` vehicle rows (default: what fits
    in the terminal, up to 20): the most interesting ones (lost, silent, low battery or poor
    link, closest to another vehicle) and ``... and N more``.
    """

    def __init__(self, enabled: bool, mission_name: str, vehicles: int,
                 min_period_s: float = 0.2, *, margins: Margins | None = None,
                 ids: Sequence[str] = (), console: Console | None = None,
                 max_rows: int | None = None, plain_period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        self.enabled = enabled
        self.mission_name = mission_name
        self.vehicles = vehicles
        self.min_period_s = min_period_s
        self.margins = margins or Margins()
        self.ids = list(ids)
        self.console = console or Console(stderr=True)
        self.plain = not self.console.is_terminal or self.console.is_dumb_terminal
        self.max_rows = max_rows
        self.plain_period_s = plain_period_s
        self._clock = clock
        self._t0: float | None = None
        self._live: Live | None = None
        self._last = float("-inf")
        self._last_plain = float("-inf")
        self._plain_phase: Phase | None = None
        self._events: list[str] = []
        self._latest: MissionStatus | None = None
        self._printed: MissionStatus | None = None
        self._handles: Mapping[str, VehicleHandle] = {}
        self._now: Callable[[], float] = time.monotonic

    def __enter__(self) -> LiveStatus:
        self._t0 = self._clock()
        if self.enabled and not self.plain:
            self._live = Live(self.renderable(None), console=self.console,
                              refresh_per_second=5, transient=False)
            self._live.start()
        elif self.enabled:
            self.console.print(f"gcs start: {self.mission_name}, {self.vehicles} vehicles",
                               markup=False, highlight=False, soft_wrap=True)
        return self

    def attach(self, supervisor: Supervisor) -> None:
        """Read the vehicles' telemetry from ``supervisor``'s handles, aged on its clock."""
        self.attach_handles(supervisor.handles, supervisor.clock.now)

    def attach_handles(self, handles: Mapping[str, VehicleHandle],
                       now: Callable[[], float]) -> None:
        """Read the vehicles' telemetry from ``handles``; ``now()`` is the telemetry's clock
        (``received_s``), s."""
        self._handles = handles
        self._now = now
        if not self.ids:
            self.ids = list(handles)

    def _elapsed(self) -> float | None:
        return None if self._t0 is None else self._clock() - self._t0

    def _telemetry(self) -> dict[str, VehicleTelemetry | None]:
        return {vid: h.telemetry() for vid, h in self._handles.items()}

    def _rows_that_fit(self) -> int:
        if self.max_rows is not None:
            return self.max_rows
        if self.plain:
            return DEFAULT_MAX_ROWS
        # The swarm's rows, the events, the borders and the header take about 20 lines.
        return max(3, min(DEFAULT_MAX_ROWS, self.console.size.height - 20))

    def renderable(self, st: MissionStatus | None) -> Group:
        """What the live table shows for ``st`` (None: nothing published yet)."""
        table = Table(title=f"gcs start: {self.mission_name}", show_header=False, min_width=50)
        table.add_column("", style="bold")
        table.add_column("")
        telemetry = self._telemetry()
        if st is None:
            elapsed = self._elapsed()
            if elapsed is not None:
                table.add_row("elapsed", f"{elapsed:.1f} s")
            table.add_row("phase", "starting")
        else:
            for label, value, style in swarm_rows(st, self.vehicles, self.margins,
                                                  self._elapsed(), telemetry):
                table.add_row(label, value, style=style)
        for e in self._events[-4:]:
            table.add_row("", Text(e, style="dim", no_wrap=True, overflow="ellipsis"))
        parts: list[RenderableType] = [table]
        ids = self.ids or list(telemetry)
        if ids:
            rows = vehicle_rows(ids, st, telemetry, self._now())
            parts.append(vehicle_table(rows, self._rows_that_fit()))
        return Group(*parts)

    def status(self, st: MissionStatus) -> None:
        now = self._clock()
        self._latest = st
        if not self.enabled:
            return
        if self.plain:
            if st.phase != self._plain_phase or now - self._last_plain >= self.plain_period_s:
                self._plain_phase = st.phase
                self._last_plain = now
                self._print_line(st)
            return
        if self._live is None or now - self._last < self.min_period_s:
            return
        self._last = now
        self._live.update(self.renderable(st))

    def _print_line(self, st: MissionStatus) -> None:
        self._printed = st
        self.console.print(status_line(st, self.vehicles, self.margins, self._elapsed(),
                                       self._telemetry()), markup=False, highlight=False,
                           soft_wrap=True)

    def event(self, event: MissionEvent | str, vehicle_id: str | None, detail: str) -> None:
        text = f"{_name(event)}: {vehicle_id + ': ' if vehicle_id else ''}{detail}"
        self._events.append(text)
        if self._live is None and self.enabled:
            elapsed = self._elapsed()
            prefix = "" if elapsed is None else f"[{elapsed:7.1f} s] "
            self.console.print(prefix + text, markup=False, highlight=False, soft_wrap=True)

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            if self._latest is not None:
                self._live.update(self.renderable(self._latest))
            self._live.stop()
        elif self.enabled and self._latest is not None and self._latest != self._printed:
            self._print_line(self._latest)  # the last state, whatever the period
