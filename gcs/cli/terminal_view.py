"""What the live display of ``gcs start`` shows, as text: the swarm's figures against the
mission's safety margins, and one row per vehicle (the most interesting ones first when they do
not all fit). Pure: a :class:`~gcs.mission.status.MissionStatus`, the vehicles' telemetry and
the time in, strings and rich tables out. Distances m, positions world ENU, times s.

Nothing here prints Python's ``None``: an unknown figure is ``-``, a vehicle never heard says so.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from rich.table import Table
from rich.text import Text

from gcs.mission.status import MissionStatus, Phase
from links.base import LandedState, VehicleTelemetry

__all__ = ["DEFAULT_MAX_ROWS", "Margins", "VehicleRow", "distance_line", "status_line",
           "swarm_rows", "vehicle_counts", "vehicle_rows", "vehicle_table"]

DEFAULT_MAX_ROWS = 20  # vehicle rows shown at most; the rest are counted in one line
LOW_BATTERY = 0.2  # remaining share under which a vehicle is worth a look
POOR_LINK = 0.5  # link quality under which a vehicle is worth a look
_TOLERANCE_M = 5e-5  # as the safety verdict rounds (gcs.flight.verdict)


@dataclass(frozen=True)
class Margins:
    """The distances of the mission's ``safety:`` section, m; ``obstacles``/``walls``: the
    mission has obstacles / walls (else their distance is "none", not "-")."""

    min_separation_m: float = 0.2
    obstacle_margin_m: float = 0.1
    wall_margin_m: float = 0.1
    obstacles: bool = True
    walls: bool = True

    @classmethod
    def of(cls, mission: object) -> Margins:
        """From a :class:`gcs.mission.Mission` (its ``safety``, ``obstacles`` and arena)."""
        s = mission.safety  # type: ignore[attr-defined]
        return cls(float(s.min_separation_m), float(s.obstacle_margin_m), float(s.wall_margin_m),
                   obstacles=bool(mission.obstacles),  # type: ignore[attr-defined]
                   walls=mission.room() is not None)  # type: ignore[attr-defined]


def _m(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f} m"


def _vec(v: Sequence[float] | np.ndarray | None) -> str:
    if v is None:
        return "-"
    return " ".join(f"{float(x):5.2f}" for x in v)


def _names(ids: Sequence[str], limit: int = 8) -> str:
    if len(ids) <= limit:
        return ", ".join(ids)
    return ", ".join(ids[:limit]) + f" and {len(ids) - limit} more"


def distance_line(now: float | None, lowest: float | None, limit: float, what: str,
                  present: bool = True) -> tuple[str, str | None]:
    """``0.412 m now, 0.350 m lowest (limit 0.2 m)`` and its style (red once the limit was
    broken); ``none`` when the mission has no such thing (no obstacle, no walls)."""
    if not present:
        return "none", None
    text = (f"{_m(now)} now, {_m(lowest)} lowest" if now is not None or lowest is not None
            else "-")
    text += f" ({what} {limit:g} m)"
    broken = lowest is not None and lowest < limit - _TOLERANCE_M
    return text, "bold red" if broken else None


def vehicle_counts(st: MissionStatus, total: int,
                   telemetry: Mapping[str, VehicleTelemetry | None] | None = None) -> str:
    """How many vehicles are connected, and what the others do in this phase: nobody is "in
    formation" before take-off; after the flight, how many are landed and disarmed."""
    text = f"{len(st.connected)}/{total} connected"
    flying = {Phase.TAKEOFF: "taking off", Phase.GOALS: "in formation", Phase.LAND: "landing"}
    if st.phase in flying:
        text += f", {len(st.active)} {flying[st.phase]}"
    elif st.phase in (Phase.DONE, Phase.FAILED) and telemetry:
        down = sum(1 for t in telemetry.values() if t is not None and _down(t))
        text += f", {down}/{total} landed and disarmed"
    if st.lost:
        text += f", lost: {_names(list(st.lost))}"
    return text


def _down(t: VehicleTelemetry) -> bool:
    return not t.armed and t.landed in (LandedState.ON_GROUND, LandedState.UNKNOWN)


def swarm_rows(st: MissionStatus, total: int, margins: Margins, elapsed_s: float | None,
               telemetry: Mapping[str, VehicleTelemetry | None] | None = None,
               ) -> list[tuple[str, str, str | None]]:
    """The swarm's rows of the live table: (label, value, style)."""
    rows: list[tuple[str, str, str | None]] = []
    if elapsed_s is not None:
        rows.append(("elapsed", f"{elapsed_s:.1f} s", None))
    rows.append(("phase", st.phase.value, None))
    goal = "" if st.goal is None else "(" + ", ".join(f"{v:.1f}" for v in st.goal) + ")"
    if st.goal_source:  # a live goal: say who sent it, never count it as the mission's
        rows.append(("goal", f"live, from {st.goal_source} {goal} (mission goals passed: "
                             f"{min(st.goal_index, st.goals_total)}/{st.goals_total})", "yellow"))
    elif st.goal is None and st.phase in (Phase.CONNECT, Phase.ARM, Phase.TAKEOFF):
        rows.append(("goal", f"1/{st.goals_total} after take-off", None))
    else:
        rows.append(("goal", f"{min(st.goal_index + 1, st.goals_total)}/{st.goals_total} {goal}"
                     .rstrip(), None))
    rows.append(("vehicles", vehicle_counts(st, total, telemetry), "yellow" if st.lost else None))
    rows.append(("formation error", _m(st.formation_error_m), None))
    rows.append(("separation", *distance_line(st.min_separation_m, st.lowest_separation_m,
                                              margins.min_separation_m, "limit")))
    rows.append(("obstacle", *distance_line(st.obstacle_distance_m, st.lowest_obstacle_distance_m,
                                            margins.obstacle_margin_m, "margin",
                                            margins.obstacles)))
    rows.append(("wall", *distance_line(st.wall_distance_m, st.lowest_wall_distance_m,
                                        margins.wall_margin_m, "margin", margins.walls)))
    rows.append(("status", st.message or "-", None))
    return rows


def status_line(st: MissionStatus, total: int, margins: Margins, elapsed_s: float | None,
                telemetry: Mapping[str, VehicleTelemetry | None] | None = None) -> str:
    """The swarm's rows as one line (the display when stderr is not a terminal)."""
    rows = swarm_rows(st, total, margins, elapsed_s, telemetry)
    parts = [f"{label} {value}" for label, value, _ in rows if label not in ("elapsed",)]
    prefix = "" if elapsed_s is None else f"[{elapsed_s:7.1f} s] "
    return prefix + "; ".join(parts)


@dataclass(frozen=True)
class VehicleRow:
    """One vehicle's row; ``rank`` orders by interest (0 lost, 1 silent or never heard, 2 a
    low battery or a poor link, 3 the rest), then ``nearest_m`` (to another vehicle, m)."""

    vehicle_id: str
    state: str
    cells: tuple[str, ...]
    rank: int
    nearest_m: float


COLUMNS = ("vehicle", "state", "position m", "slot m", "mode", "armed", "battery", "lq",
           "age s", "nearest m")
_STATE_STYLE = {"OK": "green", "LOST": "bold red", "silent": "yellow", "never heard": "yellow"}


def _nearest(ids: Sequence[str], telemetry: Mapping[str, VehicleTelemetry | None]
             ) -> dict[str, float]:
    """Each placed vehicle's distance to the nearest other one, m."""
    placed = [(v, t.position) for v in ids if (t := telemetry.get(v)) is not None
              and t.position is not None and np.all(np.isfinite(t.position))]
    if len(placed) < 2:
        return {}
    q = np.array([p for _, p in placed], dtype=float)
    from scipy.spatial import cKDTree  # (the display is imported by commands without scipy)

    d, _ = cKDTree(q).query(q, k=2)
    return {v: float(d[k, 1]) for k, (v, _) in enumerate(placed)}


def vehicle_rows(ids: Sequence[str], st: MissionStatus | None,
                 telemetry: Mapping[str, VehicleTelemetry | None],
                 now_s: float) -> list[VehicleRow]:
    """One row per vehicle of ``ids`` (in that order); ``now_s`` on the telemetry's clock
    (``received_s``), for the age."""
    lost = set(st.lost) if st is not None else set()
    connected = set(st.connected) if st is not None else None
    # A slot is the formation's: shown while the goals are flown (landing forgets it).
    flying = st is not None and st.phase is Phase.GOALS
    slots = st.slots if flying else {}
    allocation = st.allocation if flying else {}
    nearest = _nearest(ids, telemetry)
    rows = []
    for vid in ids:
        t = telemetry.get(vid)
        slot = slots.get(vid)
        slot_text = "-" if slot is None else (
            f"#{allocation[vid]} " if vid in allocation else "") + _vec(slot)
        near = nearest.get(vid)
        if t is None:
            state = "LOST" if vid in lost else "never heard"
            rows.append(VehicleRow(vid, state, (vid, state, "-", slot_text, "-", "-", "-", "-",
                                                "-", "-"), 0 if vid in lost else 1, np.inf))
            continue
        if vid in lost:
            state, rank = "LOST", 0
        elif connected is not None and vid not in connected:
            state, rank = "silent", 1
        else:
            state, rank = "OK", 3
        battery = []
        if t.battery_v is not None:
            battery.append(f"{t.battery_v:.1f} V")
        if t.battery_remaining is not None:
            battery.append(f"{t.battery_remaining * 100:.0f}%")
        if rank == 3 and ((t.battery_remaining is not None and t.battery_remaining < LOW_BATTERY)
                          or t.link_quality < POOR_LINK):
            rank = 2
        cells = (vid, state, _vec(t.position), slot_text, t.mode or "-",
                 "yes" if t.armed else "no", " ".join(battery) or "-",
                 f"{t.link_quality * 100:.0f}%", f"{max(0.0, now_s - t.received_s):.1f}",
                 "-" if near is None else f"{near:.2f}")
        rows.append(VehicleRow(vid, state, cells, rank, np.inf if near is None else near))
    return rows


def pick_rows(rows: Sequence[VehicleRow], max_rows: int) -> tuple[list[VehicleRow], int]:
    """The rows to show and how many are left out: all of them in their order if they fit,
    else the ``max_rows`` most interesting (lost, silent, low battery or poor link, closest)."""
    if len(rows) <= max_rows:
        return list(rows), 0
    order = sorted(range(len(rows)), key=lambda k: (rows[k].rank, rows[k].nearest_m, k))
    return [rows[k] for k in order[:max_rows]], len(rows) - max_rows


def vehicle_table(rows: Sequence[VehicleRow], max_rows: int = DEFAULT_MAX_ROWS) -> Table:
    """The per-vehicle table; when they do not all fit, the most interesting rows first and
    a last line ``... and N more``."""
    shown, more = pick_rows(rows, max_rows)
    table = Table(show_edge=False, pad_edge=False, box=None, header_style="bold")
    for col in COLUMNS:
        table.add_column(col, no_wrap=True,
                         justify="right" if col in ("lq", "age s", "nearest m") else "left")
    for r in shown:
        cells: list[str | Text] = list(r.cells)
        cells[1] = Text(r.state, style=_STATE_STYLE.get(r.state, ""))
        table.add_row(*cells)
    if more:
        lost = sum(1 for r in rows if r.rank == 0) - sum(1 for r in shown if r.rank == 0)
        note = f"... and {more} more" + (f" ({lost} lost)" if lost else "")
        table.add_row(Text(note, style="dim"), *([""] * (len(COLUMNS) - 1)))
    return table
