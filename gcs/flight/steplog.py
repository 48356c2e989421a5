"""The per-step flight log: JSON Lines, one header then one record per control step.

Written by ``gcs simulate`` and ``gcs start`` alike and read by ``gcs report``. JSON Lines is
streamed and flushed as it goes, so an interrupted run loses nothing already flown, and any
language can read it. Record fields (units: s, m, m/s; world ENU):

- header: ``{"type": "header", "version": 1, "mission": name, "vehicle_ids": [...],
  "arena": {"lo": [..], "hi": [..]}, "obstacles": [...], "goals": [[x, y, z], ...],
  "formation": {...}, "safety": {"filter", "min_separation_m", "obstacle_margin_m",
  "wall_margin_m"}}`` (``safety`` since the figures draw the margins; older logs lack it)
- step: ``{"type": "step", "t": s, "phase": str, "goal_index": int | null, "goal": [x,y,z] | null,
  "ids": [...], "positions": [[x,y,z], ...], "velocities": [[vx,vy,vz], ...] (commanded),
  "assign": [slot, ...], "formation_error": m, "min_separation": m, "min_obstacle_distance": m,
  "safety": {"changed_max_mps", "changed", "active": [[kind, vehicle, other], ...],
  "active_count", "infeasible": [...]} (with the safety filter on), "telemetry_age": [s | null,
  ...] (parallel to "ids": each vehicle's newest telemetry's age when the step ingested it;
  null: never heard; live runs, since issue 13)}``
- event: ``{"type": "event", "t": s, "event": str, "detail": str}``

Numbers are rounded to 5 decimals, non-finite ones are null; the per-vehicle arrays
(positions, velocities, telemetry ages) are printed with a fixed format (``1.50000``), the same
values as before issue 13 with trailing zeros.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["FlightLog", "LogError", "StepLogWriter", "mission_header", "read_log"]


def mission_header(mission: Any) -> dict[str, Any]:
    """The header of a log of ``mission`` (a :class:`~gcs.mission.Mission`): what
    ``gcs report`` needs to draw it without the mission file."""
    room = mission.arena
    safe = mission.safety
    return {
        "mission": mission.name,
        "vehicle_ids": [v.id for v in mission.vehicle_list()],
        "arena": {"lo": list(room.lo), "hi": list(room.hi)},
        "obstacles": [o.model_dump() for o in mission.obstacles],
        "goals": [list(map(float, g)) for g in mission.flight_goals()],
        "formation": mission.formation.model_dump(),
        "safety": {"filter": bool(safe.filter), "min_separation_m": float(safe.min_separation_m),
                   "obstacle_margin_m": float(safe.obstacle_margin_m),
                   "wall_margin_m": float(safe.wall_margin_m)},
    }


def _num(x: float) -> float | None:
    x = float(x)
    return round(x, 5) if math.isfinite(x) else None


_TEMPLATES: dict[tuple[int, ...], str] = {}


def _floats_json(values: Any) -> str:
    """``values`` (an (N,) or (N, 3) array) as JSON text: numbers to 5 decimals, null for the
    non-finite ones. The same numbers as ``round(x, 5)`` (both correctly rounded), printed with
    one C format per step instead of a Python call per element (N = 1000: 6000 numbers a step).
    """
    a = np.asarray(values, dtype=float)
    finite = np.isfinite(a)
    if not finite.all():
        out = np.round(a, 5).astype(object)
        out[~finite] = None
        return json.dumps(out.tolist(), separators=(",", ":"))
    fmt = _TEMPLATES.get(a.shape)
    if fmt is None:
        if a.ndim == 1:
            fmt = "[" + ",".join(["%.5f"] * a.shape[0]) + "]"
        else:
            row = "[" + ",".join(["%.5f"] * a.shape[1]) + "]"
            fmt = "[" + ",".join([row] * a.shape[0]) + "]"
        if len(_TEMPLATES) > 64:  # one or two swarm sizes per run; a bound all the same
            _TEMPLATES.clear()
        _TEMPLATES[a.shape] = fmt
    return fmt % tuple(a.ravel().tolist())


class StepLogWriter:
    def __init__(self, path: str | Path, header: dict[str, Any]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = self.path.open("w", encoding="utf-8")
        self._write({"type": "header", "version": 1, **header})

    def _write(self, rec: dict[str, Any]) -> None:
        if self._f is None:
            return
        self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")

    def step(
        self,
        t: float,
        phase: str,
        goal_index: int | None,
        goal: np.ndarray | None,
        ids: Sequence[str],
        positions: np.ndarray,
        velocities: np.ndarray,
        assign: np.ndarray | None,
        formation_error: float,
        min_separation: float,
        min_obstacle_distance: float,
        safety: dict[str, Any] | None = None,
        telemetry_age: Sequence[float | None] | None = None,
    ) -> None:
        if self._f is None:
            return
        head = {
            "type": "step",
            "t": _num(t),
            "phase": phase,
            "goal_index": goal_index,
            "goal": None if goal is None else [_num(v) for v in goal],
            "ids": list(ids),
        }
        tail: dict[str, Any] = {
            "assign": None if assign is None else np.asarray(assign, dtype=int).tolist(),
            "formation_error": _num(formation_error),
            "min_separation": _num(min_separation),
            "min_obstacle_distance": _num(min_obstacle_distance),
        }
        if safety is not None:
            tail["safety"] = safety
        # The per-vehicle arrays are printed apart (see _floats_json), the record's fields
        # in the same order as ever.
        parts = [json.dumps(head, separators=(",", ":"))[:-1],
                 ',"positions":', _floats_json(np.asarray(positions, float).reshape(-1, 3)),
                 ',"velocities":', _floats_json(np.asarray(velocities, float).reshape(-1, 3)),
                 ",", json.dumps(tail, separators=(",", ":"))[1:-1]]
        if telemetry_age is not None:
            ages = [math.nan if a is None else a for a in telemetry_age]
            parts += [',"telemetry_age":', _floats_json(np.asarray(ages, float).reshape(-1))]
        parts.append("}\n")
        self._f.write("".join(parts))

    def event(self, t: float, event: str, detail: str = "") -> None:
        self._write({"type": "event", "t": _num(t), "event": event, "detail": detail})
        self.flush()

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class FlightLog:
    header: dict[str, Any]
    steps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    # Line numbers (1-based) that were not a JSON record: a run cut short leaves a partial
    # last line; the reader keeps everything else.
    skipped_lines: list[int] = field(default_factory=list)

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, value) arrays for a scalar step field; missing values are NaN."""
        t = np.array([s["t"] for s in self.steps], dtype=float)
        v = np.array([np.nan if s.get(key) is None else s[key] for s in self.steps], dtype=float)
        return t, v

    def tracks(self) -> dict[str, np.ndarray]:
        """Each vehicle's positions over the log, (T_i, 3) m."""
        out: dict[str, list[list[float]]] = {}
        for s in self.steps:
            for vid, p in zip(s["ids"], s["positions"], strict=False):
                if None not in p:
                    out.setdefault(vid, []).append(p)
        return {k: np.asarray(v, dtype=float) for k, v in out.items()}


class LogError(Exception):
    pass


_WHOSE = "written by `gcs start --log` or `gcs simulate --log`"
_WHAT = f"not a flight log (the JSON lines step log {_WHOSE})"


def _not_a_log(p: Path) -> LogError:
    if p.suffix.lower() == ".tlog":
        return LogError(f"{p} is {_WHAT}; a .tlog is MAVLink telemetry: open it with MAVProxy "
                        "or QGroundControl")
    return LogError(f"{p} is {_WHAT}; pass the file given to --log")


def _records(path: Path, skipped: list[int]) -> Iterator[dict[str, Any]]:
    """The JSON records of ``path``; numbers of lines that are not one go to ``skipped``.

    A file that is not UTF-8 text before its header (a .tlog, an image) is not a log at all:
    :class:`LogError`. After the header, a bad line (a partial last line of a run cut short)
    is skipped.
    """
    seen_header = False
    with path.open("rb") as f:
        for n, raw in enumerate(f, 1):
            try:
                line = raw.decode("utf-8").strip()
            except UnicodeDecodeError:
                if not seen_header:
                    raise _not_a_log(path) from None
                skipped.append(n)
                continue
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if not seen_header:
                    raise _not_a_log(path) from None
                skipped.append(n)
                continue
            if not isinstance(rec, dict):
                if not seen_header:
                    raise _not_a_log(path)
                skipped.append(n)
                continue
            seen_header = seen_header or rec.get("type") == "header"
            yield rec


def read_log(path: str | Path) -> FlightLog:
    """Read a step log. :class:`LogError` (one line: what is wrong; what to pass) for a missing
    file, a folder, an empty file, a file that is not a step log, one without a header."""
    p = Path(path)
    if p.is_dir():
        raise LogError(f"{p} is a folder, not a step log; pass the file {_WHOSE}")
    if not p.is_file():
        raise LogError(f"{p}: no such log file; pass the file {_WHOSE}")
    try:
        empty = p.stat().st_size == 0
    except OSError as exc:
        raise LogError(f"cannot read {p} ({exc.strerror}); pass a step log you can read") from None
    if empty:
        raise LogError(f"{p} is empty (the run wrote nothing); pass a step log {_WHOSE}")
    header: dict[str, Any] | None = None
    log = FlightLog(header={})
    try:
        for rec in _records(p, log.skipped_lines):
            kind = rec.get("type")
            if kind == "header":
                header = rec
            elif kind == "step":
                log.steps.append(rec)
            elif kind == "event":
                log.events.append(rec)
    except OSError as exc:
        raise LogError(f"cannot read {p} ({exc.strerror}); pass a step log you can read") from None
    if header is None:
        raise LogError(f"{p}: not a flight log (no header line); expected a --log file written "
                       "by gcs simulate or gcs start")
    log.header = header
    return log
