"""The replay source: a step log (``gcs start --log``, ``gcs simulate --log``) played into the
web view, with play, pause, speed (0.25x to 8x) and seek.

The log has each control step's positions, commanded velocities, slot assignment, goal, phase
and the minimum separation and obstacle distance; the wall distance is computed here from the
positions and the arena (sides and ceiling, as the live status reports it). The geometry is the
header's (:meth:`gcs.bus.mission_info.MissionInfo.from_header`). Operator actions are refused.
Playback time runs on ``monotonic`` (s) times the speed; it stops at the log's end.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable
from typing import Any

from gcs.bus.mission_info import MissionInfo
from gcs.flight.steplog import FlightLog, LogError, read_log
from gcs.web.model import ViewModel, wall_distance
from gcs.web.source import ActionRefused, Source

__all__ = ["MAX_SPEED", "MIN_SPEED", "ReplaySource", "load_replay"]

MIN_SPEED, MAX_SPEED = 0.25, 8.0


def load_replay(path: str, model: ViewModel, **kwargs: Any) -> ReplaySource:
    """A :class:`ReplaySource` of the log at ``path``; raises :class:`LogError` for a file that
    is not a step log with a usable header and at least one step."""
    log = read_log(path)
    try:
        info = MissionInfo.from_header(log.header)
    except (ValueError, TypeError, KeyError) as e:
        raise LogError(f"{path}: the header does not describe the mission ({str(e)[:120]})"
                       ) from None
    steps = [s for s in log.steps if isinstance(s.get("t"), int | float)]
    if not steps:
        raise LogError(f"{path}: no control steps in the log (was the run cut short before "
                       "take-off?)")
    return ReplaySource(model, log, info, **kwargs)


class ReplaySource(Source):
    """Plays ``log`` into ``model``; starts paused at the first step."""

    def __init__(
        self,
        model: ViewModel,
        log: FlightLog,
        info: MissionInfo,
        *,
        speed: float = 1.0,
        metrics_every_s: float = 0.1,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(model)
        model.mode = "replay"
        model.read_only = True
        self.info = info
        model.set_mission(info.model_dump(mode="json"))
        self.steps = sorted((s for s in log.steps if isinstance(s.get("t"), int | float)),
                            key=lambda s: float(s["t"]))
        self.times = [float(s["t"]) for s in self.steps]
        self.events = sorted((e for e in log.events if isinstance(e.get("t"), int | float)),
                             key=lambda e: float(e["t"]))
        self.t0 = self.times[0] if self.times else 0.0
        self.t_end = self.times[-1] if self.times else 0.0
        self.speed = _clamp_speed(speed)
        self.metrics_every_s = metrics_every_s
        self.monotonic = monotonic
        self.playing = False
        self.position_t = self.t0  # log time, s
        self._last_wall = monotonic()
        self._reset()
        self._apply()

    def _reset(self) -> None:
        self.model.clear_tracks()
        self.model.status = None  # so that the phase and goal at the new time are events again
        self._done = -1  # steps applied
        self._events_done = 0
        self._last_metric_t = -math.inf
        self._lowest: dict[str, float] = {}

    # ---- playback -----------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.monotonic()
        if self.playing:
            self.position_t = min(self.t_end, self.position_t + (now - self._last_wall)
                                  * self.speed)
            if self.position_t >= self.t_end:
                self.playing = False
        self._last_wall = now
        self._apply()

    def control(self, message: dict[str, Any]) -> bool:
        kind = message.get("type")
        self.tick()  # time played so far counts at the old speed
        if kind == "play":
            if self.position_t >= self.t_end:  # from the start again
                self._seek(self.t0)
                self.playing = True
                return True
            self.playing = True
        elif kind == "pause":
            self.playing = False
        elif kind == "speed":
            self.speed = _clamp_speed(_number(message.get("value"), "speed"))
        elif kind == "seek":
            t = _number(message.get("t"), "seek time")
            self._seek(self.t0 + min(max(t, 0.0), self.t_end - self.t0))
            return True
        else:
            raise ActionRefused(f"unknown control {kind!r}")
        self._publish_replay()
        return False

    async def goal(self, x: float, y: float, z: float) -> dict[str, Any]:
        raise ActionRefused("a replay sends no goals")

    async def land(self) -> dict[str, Any]:
        raise ActionRefused("a replay sends no land requests")

    def _seek(self, t: float) -> None:
        self.position_t = t
        self._reset()
        self._apply()

    # ---- the model at position_t --------------------------------------------------------------
    def _apply(self) -> None:
        m = self.model
        m.t = self.position_t - self.t0
        upto = bisect.bisect_right(self.times, self.position_t) - 1
        lo, hi = self.info.arena_lo, self.info.arena_hi
        for k in range(self._done + 1, upto + 1):
            step = self.steps[k]
            pts = _points(step.get("positions"))
            for vid, p in zip(step.get("ids", ()), pts, strict=False):
                if p is not None:
                    m.add_path_point(str(vid), p)
            wall = wall_distance([p for p in pts if p is not None], lo, hi)
            step["_wall"] = wall
            for key, v in (("sep", step.get("min_separation")),
                           ("obs", step.get("min_obstacle_distance")), ("wall", wall)):
                if isinstance(v, int | float) and math.isfinite(v):
                    self._lowest[key] = min(self._lowest.get(key, math.inf), v)
            t = float(step["t"])
            if t - self._last_metric_t >= self.metrics_every_s:
                self._last_metric_t = t
                m.add_metrics(t - self.t0, step.get("min_separation"),
                              step.get("min_obstacle_distance"), wall)
        self._done = max(self._done, upto)
        while (self._events_done < len(self.events)
               and float(self.events[self._events_done]["t"]) <= self.position_t):
            e = self.events[self._events_done]
            m.add_event(str(e.get("event", "?")), None, str(e.get("detail", "")),
                        t=float(e["t"]) - self.t0)
            self._events_done += 1
        if upto >= 0:
            self._show_step(self.steps[upto])
        self._publish_replay()

    def _show_step(self, step: dict[str, Any]) -> None:
        m = self.model
        ids = [str(v) for v in step.get("ids", ())]
        pts = _points(step.get("positions"))
        vels = _points(step.get("velocities"))
        phase = str(step.get("phase", ""))
        for k, vid in enumerate(ids):
            p = pts[k] if k < len(pts) else None
            m.set_vehicle({"id": vid, "ok": p is not None, "position": p,
                           "velocity": vels[k] if k < len(vels) else None, "mode": phase,
                           "armed": None, "battery_v": None, "battery_remaining": None,
                           "link_quality": None, "age_s": None})
        assign = step.get("assign") or []
        gi = step.get("goal_index")
        m.set_status({
            "mission": self.info.mission,
            "phase": phase,
            "goal": step.get("goal"),
            "goal_index": gi,
            "goals_total": len(self.info.goals),
            "allocation": {vid: a for vid, a in zip(ids, assign, strict=False)},
            "formation_error_m": step.get("formation_error"),
            "min_separation_m": step.get("min_separation"),
            "lowest_separation_m": self._lowest.get("sep"),
            "obstacle_distance_m": step.get("min_obstacle_distance"),
            "lowest_obstacle_distance_m": self._lowest.get("obs"),
            "wall_distance_m": step.get("_wall"),
            "lowest_wall_distance_m": self._lowest.get("wall"),
            "slots": {},
            "vehicles_connected": ids,
            "vehicles_active": [v for v, p in zip(ids, pts, strict=False) if p is not None],
            "vehicles_lost": [v for v, p in zip(ids, pts, strict=False) if p is None],
            "detail": "",
            "goal_source": "",
        })

    def _publish_replay(self) -> None:
        self.model.replay = {"t": round(self.position_t - self.t0, 2),
                             "duration": round(self.t_end - self.t0, 2),
                             "playing": self.playing, "speed": self.speed}


def _points(rows: Any) -> list[list[float] | None]:
    out: list[list[float] | None] = []
    for r in rows or ():
        if (isinstance(r, list) and len(r) == 3
                and all(isinstance(v, int | float) and math.isfinite(v) for v in r)):
            out.append([float(v) for v in r])
        else:
            out.append(None)
    return out


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ActionRefused(f"{what}: expected a number, got {v!r}")
    return float(v)


def _clamp_speed(v: float) -> float:
    return min(MAX_SPEED, max(MIN_SPEED, float(v)))
