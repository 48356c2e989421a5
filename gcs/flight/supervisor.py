"""The mission supervisor: preflight, arm, take-off, goals, landing, vehicle loss, failsafes.

It flies :class:`links.base.VehicleHandle` objects and nothing else, so the same code drives
vehicles reached directly through a link or across the zenoh bus. Every control step
(Algorithm 1 at the mission's rate): newest telemetry -> estimator -> planner -> one velocity set
point per vehicle. Time comes from an injected :class:`~links.clock.Clock`.

Vehicle loss (issue 3 item 5): a vehicle that is not ``connected()`` (silent for the link's
timeout) or whose estimator track ended leaves the formation at once, and the planner reallocates
the others to an N-1 formation on the same step. Its failsafe makes it hold and land where it
is, so until it is heard again the spot where it was last seen is an obstacle to the others (a
small sphere). If it is heard again it is told to hold and land, or rejoins when the mission
says ``timeouts.rejoin: true``.

On cancellation (Ctrl-C) and on any failure after take-off, everyone still flying is told to land.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.estimation.swarm import SwarmEstimator
from gcs.flight.steplog import StepLogWriter
from gcs.flight.tracker import MissionTracker
from gcs.formation.obstacles import Sphere
from gcs.formation.planner import Planner
from gcs.mission.model import Mission
from links.base import CommandError, LandedState, VehicleHandle, VehicleTelemetry
from links.clock import Clock

__all__ = ["MissionAborted", "Phase", "Status", "Supervisor"]

log = logging.getLogger(__name__)

LOST_RADIUS_M = 0.15  # a lost vehicle, as an obstacle: about a Crazyflie's size plus margin
LOST_INFLUENCE_M = 0.6  # its d_0


class Phase(str, enum.Enum):
    CONNECT = "connect"
    ARM = "arm"
    TAKEOFF = "takeoff"
    GOALS = "goals"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


class MissionAborted(Exception):
    """The mission cannot go on; the message says why (names the vehicles concerned)."""


@dataclass
class Status:
    """What the live display, the bus status publisher and the status query show."""

    phase: Phase = Phase.CONNECT
    goal_index: int = 0
    goals_total: int = 0
    goal: list[float] | None = None
    connected: list[str] = field(default_factory=list)
    active: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    formation_error: float | None = None
    min_separation: float | None = None  # now, m
    lowest_separation: float | None = None  # over the run so far, m
    allocation: dict[str, int] = field(default_factory=dict)
    message: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase.value, "goal_index": self.goal_index,
            "goals_total": self.goals_total, "goal": self.goal,
            "connected": list(self.connected),
            "active": list(self.active), "lost": list(self.lost),
            "formation_error": self.formation_error, "min_separation": self.min_separation,
            "lowest_separation": self.lowest_separation,
            "allocation": dict(self.allocation), "message": self.message,
        }


StatusListener = Callable[[Status], None]
EventListener = Callable[[str, str | None, str], None]  # (event, vehicle id or None, detail)


class Supervisor:
    def __init__(
        self,
        mission: Mission,
        handles: Mapping[str, VehicleHandle],
        clock: Clock,
        *,
        log_writer: StepLogWriter | None = None,
        on_status: StatusListener | None = None,
        on_event: EventListener | None = None,
    ):
        self.mission = mission
        self.handles = dict(handles)
        self.clock = clock
        self.planner = Planner(mission.planner_config())
        self.estimator = SwarmEstimator(mission.estimator_settings())
        self.tracker = MissionTracker(goals=list(mission.flight_goals()),
                                      tolerance=mission.goals.tolerance,
                                      vehicles=len(self.handles))
        self.status = Status(goals_total=self.tracker.goals_total)
        self._log = log_writer
        self._on_status = on_status
        self._on_event = on_event
        self.active: list[str] = list(self.handles)
        self.lost: set[str] = set()
        self._landing_requested = asyncio.Event()
        self._pending_goal: np.ndarray | None = None
        self._airborne: set[str] = set()
        self._seen: dict[str, tuple[float, float]] = {}  # last ingested (stamp, arrival)
        self._t0: float | None = None
        self._tasks: set[asyncio.Future[None]] = set()
        self._alloc_job: asyncio.Future[Any] | None = None

    # ----- inputs from outside (bus, CLI) ---------------------------------------------------
    def request_goal(self, goal: np.ndarray) -> None:
        """A live goal (the paper's sudden target change): flown from the next control step."""
        g = np.asarray(goal, dtype=float).reshape(3)
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be three finite numbers, got {goal!r}")
        if not self.mission.arena.contains(g):
            raise ValueError(f"goal {g.tolist()} is outside the arena")
        self._pending_goal = g

    def request_land(self) -> None:
        self._landing_requested.set()

    # ----- helpers -----------------------------------------------------------------------------
    def _t(self) -> float:
        now = self.clock.now()
        if self._t0 is None:
            self._t0 = now
        return now - self._t0

    def _event(self, event: str, detail: str, vehicle_id: str | None = None) -> None:
        text = f"{vehicle_id}: {detail}" if vehicle_id else detail
        log.info("%s: %s", event, text)
        if self._log:
            self._log.event(self._t(), event, text)
        if self._on_event:
            self._on_event(event, vehicle_id, detail)

    def _publish(self, **changes: Any) -> None:
        for k, v in changes.items():
            setattr(self.status, k, v)
        self.status.connected = [v for v, h in self.handles.items() if h.connected()]
        self.status.active = list(self.active)
        self.status.lost = sorted(self.lost)
        if self._on_status:
            self._on_status(self.status)

    def _telemetry(self, vid: str) -> VehicleTelemetry | None:
        return self.handles[vid].telemetry()

    def _ingest(self) -> None:
        for vid, h in self.handles.items():
            tel = h.telemetry()
            if tel is not None and tel.position is not None and self._seen.get(vid) != (
                    tel.stamp_s, tel.received_s):
                self._seen[vid] = (tel.stamp_s, tel.received_s)
                self.estimator.ingest(tel)

    async def _all(self, what: str, ids: list[str],
                   call: Callable[[VehicleHandle], Awaitable[None]]) -> dict[str, Exception]:
        """Run one command on several vehicles at once; returns the failures by vehicle."""
        results = await asyncio.gather(*(call(self.handles[v]) for v in ids),
                                       return_exceptions=True)
        failures = {}
        for vid, r in zip(ids, results, strict=True):
            if isinstance(r, BaseException):
                if not isinstance(r, Exception):
                    raise r
                failures[vid] = r
                self._event("command_failed", f"{what}: {r}", vid)
        return failures

    async def _wait(self, phase: str, timeout_s: float, ids: list[str],
                    ok: Callable[[str], bool]) -> None:
        deadline = self.clock.now() + timeout_s
        while True:
            missing = [v for v in ids if not ok(v)]
            if not missing:
                return
            if self.clock.now() > deadline:
                raise MissionAborted(f"{phase}: timed out after {timeout_s:g} s waiting for "
                                     f"{', '.join(missing)}")
            self._publish()
            await self.clock.sleep_until(self.clock.now() + 0.05)

    # ----- phases --------------------------------------------------------------------------------
    async def connect(self) -> None:
        self._publish(phase=Phase.CONNECT, message="waiting for vehicles")

        def healthy(v: str) -> bool:
            # Heard, placed, and its autopilot known (MAVLink: a HEARTBEAT came), since the
            # commands that follow depend on which autopilot it is.
            tel = self._telemetry(v)
            return (self.handles[v].connected() and tel is not None
                    and tel.position is not None and tel.autopilot != "unknown")

        await self._wait("connect", self.mission.timeouts.connect_s, self.active, healthy)

    async def arm_and_takeoff(self) -> None:
        alt = self.mission.formation.altitude
        self._publish(phase=Phase.ARM, message="arming")
        failed = await self._all("arm", self.active, lambda h: h.arm())
        if failed:
            raise MissionAborted("arming refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))
        self._publish(phase=Phase.TAKEOFF, message=f"taking off to {alt:g} m")
        self._airborne.update(self.active)
        failed = await self._all("takeoff", self.active, lambda h: h.takeoff(alt))
        if failed:
            raise MissionAborted("takeoff refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))
        floor = float(self.mission.arena.lo[2])

        def at_altitude(v: str) -> bool:
            tel = self._telemetry(v)
            return tel is not None and tel.position is not None and (
                tel.position[2] >= floor + alt - 0.15)

        await self._wait("takeoff", self.mission.timeouts.takeoff_s, self.active, at_altitude)
        failed = await self._all("velocity control", self.active,
                                 lambda h: h.start_velocity_control())
        if failed:
            raise MissionAborted("velocity control refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))

    def _check_losses(self, now: float) -> None:
        ended = set(self.estimator.ended(now))
        for vid in list(self.active):
            if not self.handles[vid].connected() or vid in ended:
                self.active.remove(vid)
                self.lost.add(vid)
                self.tracker.vehicles_lost.append(vid)
                self._event("vehicle_lost", "left the formation", vid)
        for vid in sorted(self.lost):
            h = self.handles[vid]
            tel = h.telemetry()
            if h.connected() and tel is not None and now - tel.received_s < 0.5:
                self.lost.discard(vid)
                self.estimator.forget(vid)  # its old track ended; the next sample starts anew
                if self.mission.timeouts.rejoin:
                    self.active.append(vid)
                    self._event("vehicle_back", "rejoins the formation", vid)
                    self._background(self._guard(h.start_velocity_control(), vid))
                else:
                    self._event("vehicle_back", "told to hold and land", vid)
                    self._background(self._hold_and_land(h))

    def _plan(self, q: np.ndarray, goal: np.ndarray, ids: list[str]) -> Any:
        """One planner step; for large swarms the allocation is solved in a worker thread
        (scipy's assignment releases the GIL) and adopted when it lands."""
        obstacles = self._lost_obstacles()
        if len(ids) <= self.mission.control.offloop_allocation_above:
            return self.planner.step(q, goal, ids, obstacles)
        job = self._alloc_job
        if job is not None and job.done():
            self._alloc_job = None
            try:
                self.planner.adopt(*job.result())
            except Exception as exc:  # a solver failure must not stop the flight
                log.warning("allocation failed: %s", exc)
        if self._alloc_job is None:
            self._alloc_job = asyncio.get_running_loop().run_in_executor(
                None, self.planner.allocate, q.copy(), np.array(goal, dtype=float), tuple(ids))
        return self.planner.step(q, goal, ids, obstacles, allocate=False)

    def _lost_obstacles(self) -> tuple[Sphere, ...]:
        """Where each lost vehicle was last seen, as a sphere the others keep away from."""
        out = []
        for vid in sorted(self.lost):
            tel = self.handles[vid].telemetry()
            if tel is not None and tel.position is not None and np.all(np.isfinite(tel.position)):
                out.append(Sphere(tuple(float(x) for x in tel.position), LOST_RADIUS_M,
                                  influence=LOST_INFLUENCE_M))
        return tuple(out)

    def _background(self, coro: Awaitable[None]) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _guard(self, coro: Awaitable[None], vid: str) -> None:
        try:
            await coro
        except CommandError as exc:
            self._event("command_failed", str(exc), vid)

    async def _hold_and_land(self, h: VehicleHandle) -> None:
        with contextlib.suppress(CommandError):
            await h.hold()
        with contextlib.suppress(CommandError):
            await h.land()

    async def fly_goals(self) -> None:
        rate = self.mission.control.rate_hz
        period = 1.0 / rate
        self._publish(phase=Phase.GOALS, message="flying")
        goal_started = self.clock.now()
        next_tick = self.clock.now()
        while not self.tracker.done:
            if self._landing_requested.is_set():
                self._event("land_requested", "landing before the last goal")
                return
            await self.clock.sleep_until(next_tick)
            now = self.clock.now()
            next_tick += period
            if now > next_tick:  # a stall: skip missed ticks rather than bursting
                next_tick = now + period
            if self._pending_goal is not None:
                self.tracker.add_goal_now(self._pending_goal)
                self._event("goal", str(self._pending_goal.tolist()))
                self._pending_goal = None
                goal_started = now
            self._ingest()
            self._check_losses(now)
            if not self.active:
                raise MissionAborted("every vehicle was lost")
            pred = self.estimator.predict(self.active, now)
            ids = [v for v, ok in zip(self.active, pred.valid, strict=True) if ok]
            q = pred.positions[pred.valid]
            if len(ids) == 0:
                continue
            goal = self.tracker.current_goal
            plan = self._plan(q, goal, ids)
            for vid, u in zip(ids, plan.velocity, strict=True):
                self.handles[vid].set_velocity(u)
            sep = self.tracker.observe(self._t(), ids, q, plan.obstacle_distance,
                                       plan.wall_distance, plan.reallocated,
                                       plan.formation_error)
            if self._log:
                self._log.step(self._t(), Phase.GOALS.value, self.tracker.goal_index, goal, ids,
                               q, plan.velocity, plan.assign, plan.formation_error, sep,
                               float(plan.obstacle_distance.min()))
            if self.tracker.check_arrival(q):
                self._event("goal_reached", f"{self.tracker.goals_reached}/"
                                            f"{self.tracker.goals_total}")
                goal_started = now
            elif now - goal_started > self.mission.goals.timeout_s:
                raise MissionAborted(f"goal {self.tracker.goal_index + 1} not reached within "
                                     f"{self.mission.goals.timeout_s:g} s")
            self._publish(goal_index=self.tracker.goal_index,
                          goal=None if goal is None else [float(x) for x in goal],
                          formation_error=plan.formation_error, min_separation=sep,
                          lowest_separation=self.tracker.min_separation,
                          allocation={v: int(a) for v, a in zip(ids, plan.assign, strict=True)})

    async def land_all(self) -> None:
        ids = [v for v in self.handles if v in self._airborne and v not in self.lost]
        if not ids:
            return
        self._publish(phase=Phase.LAND, message="landing")
        await self._all("land", ids, lambda h: h.land())
        floor = float(self.mission.arena.lo[2])

        def landed(v: str) -> bool:
            tel = self._telemetry(v)
            if tel is None or not self.handles[v].connected():
                return True  # nothing more we can do for a silent vehicle
            if not tel.armed or tel.landed == LandedState.ON_GROUND:
                return True
            # Without a landed state (some autopilots), the floor decides.
            return tel.landed == LandedState.UNKNOWN and tel.position is not None and (
                tel.position[2] <= floor + 0.05)

        try:
            await self._wait("land", self.mission.timeouts.land_s, ids, landed)
        finally:
            self._airborne.difference_update(ids)
        # Autopilots disarm by themselves after landing (PX4 COM_DISARM_LAND); give them a
        # moment, then ask the ones still armed.
        def disarmed(v: str) -> bool:
            tel = self._telemetry(v)
            return tel is None or not tel.armed or not self.handles[v].connected()

        with contextlib.suppress(MissionAborted):
            await self._wait("disarm", 3.0, ids, disarmed)
        armed = [v for v in ids if not disarmed(v)]
        if armed:
            await self._all("disarm", armed, lambda h: h.disarm())
            await self._wait("disarm", 5.0, armed, disarmed)

    async def run(self) -> dict[str, Any]:
        """Fly the whole mission; returns the summary. Lands everyone on failure and on
        cancellation (the cancellation is re-raised after landing)."""
        try:
            await self.connect()
            await self.arm_and_takeoff()
            await self.fly_goals()
            await self.land_all()
            self.tracker.completed = self.tracker.goals_reached == self.tracker.goals_total
            self._publish(phase=Phase.DONE, message="mission complete"
                          if self.tracker.completed else "landed before the last goal")
        except MissionAborted as exc:
            self.tracker.failure = str(exc)
            self._event("mission_aborted", str(exc))
            self._publish(phase=Phase.FAILED, message=str(exc))
            await self._safe_land()
        except asyncio.CancelledError:
            self.tracker.failure = "interrupted"
            self._event("interrupted", "landing everyone")
            await asyncio.shield(self._safe_land())
            raise
        return self.summary()

    async def _safe_land(self) -> None:
        try:
            await self.land_all()
        except MissionAborted as exc:
            self._event("land_timeout", str(exc))

    def summary(self) -> dict[str, Any]:
        landed = {}
        for vid, h in self.handles.items():
            tel = h.telemetry()
            landed[vid] = {
                "armed": None if tel is None else tel.armed,
                "landed": None if tel is None else tel.landed.value,
            }
        return self.tracker.summary(vehicles_final=landed)
