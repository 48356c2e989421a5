"""The mission supervisor: preflight, arm, take-off, goals, landing, vehicle loss, failsafes.

It flies :class:`links.base.VehicleHandle` objects and nothing else, so the same code drives
vehicles reached directly through a link, across the zenoh bus, or simulated in fast time
(``gcs simulate``). Time comes from an injected :class:`links.clock.Clock`; every phase runs as
control steps at the mission's rate, each one the same :class:`~gcs.flight.step.ControlStep`
(telemetry -> estimate -> plan -> observe -> log).

Vehicle loss (:mod:`gcs.flight.losses`): a vehicle that falls silent, whose track ends, or that
leaves by itself (its autopilot or link lands or disarms it in flight,
:mod:`gcs.flight.departures`) leaves the formation at once; the others reallocate to N-1 on the
same step and keep away from where it was last seen. With none left the mission aborts.

What the operator is told (events, the live status) is :mod:`gcs.flight.reporting`.

On cancellation (Ctrl-C) and on any failure after take-off, everyone still flying is told to land.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.estimation import SwarmEstimator
from gcs.flight.departures import DepartureWatch, FlightStateSource, HandleStates
from gcs.flight.landing import VERTICAL_GAIN, LandingMixin, MissionAborted
from gcs.flight.losses import LossMixin
from gcs.flight.preflight import preflight_problems
from gcs.flight.reporting import ReportingMixin
from gcs.flight.requests import OperatorRequests
from gcs.flight.roster import Connectivity
from gcs.flight.rules import FlightRules
from gcs.flight.sensing import (
    BeliefObserver,
    Estimator,
    HandleFeed,
    Observer,
    TelemetryFeed,
)
from gcs.flight.step import Belief, ControlStep
from gcs.flight.tracker import MissionTracker
from gcs.flight.verdict import SafetyJudge
from gcs.flight.waiting import missing_by_shard, shard_of, waiting_message
from gcs.formation.allocation import FAST_MIN_N, warm_up
from gcs.formation.planner import Planner, PlannerConfig
from gcs.formation.safety import SafetyFilter
from gcs.mission.status import (
    MissionEvent,
    MissionStatus,
    MissionSummary,
    Phase,
    VehicleOutcome,
)
from links.base import CommandError, VehicleHandle, VehicleTelemetry

if TYPE_CHECKING:
    from gcs.flight.steplog import StepLogWriter
    from gcs.mission import Mission
    from links.clock import Clock

__all__ = ["FlightRules", "MissionAborted", "Phase", "Supervisor"]

log = logging.getLogger(__name__)

TAKEOFF_HOP_M = 0.3  # m: how high the autopilots take off before the filtered climb
CLIMB_SPEED = 0.4  # m/s: the filtered climb


StatusListener = Callable[[MissionStatus], None]
EventListener = Callable[[MissionEvent, "str | None", str], None]  # (event, vehicle, detail)


class Supervisor(LossMixin, LandingMixin, ReportingMixin):
    def __init__(
        self,
        mission: Mission,
        handles: Mapping[str, VehicleHandle],
        clock: Clock,
        *,
        log_writer: StepLogWriter | None = None,
        on_status: StatusListener | None = None,
        on_event: EventListener | None = None,
        estimator: Estimator | None = None,
        feed: TelemetryFeed | None = None,
        observer: Observer | None = None,
        planner_config: PlannerConfig | None = None,
        rules: FlightRules | None = None,
        requests: OperatorRequests | None = None,
        flight_states: FlightStateSource | None = None,
        on_connected: Callable[[], None] | None = None,
    ):
        self.mission = mission
        self.handles = dict(handles)
        self.clock = clock
        self.rules = rules or FlightRules()
        self._on_connected = on_connected
        config = planner_config or mission.planner_config()
        if config.method == "lap" and len(self.handles) >= FAST_MIN_N:
            warm_up()  # compile the large-swarm assignment now, not on the first turn
        self.tracker = MissionTracker(goals=list(mission.flight_goals()),
                                      tolerance=mission.goals.tolerance,
                                      vehicles=len(self.handles))
        settings = mission.estimator_settings()
        self.control = ControlStep(
            Planner(config),
            estimator or SwarmEstimator(settings),
            feed or HandleFeed(self.handles),
            observer or BeliefObserver(config.obstacles, config.room,
                                       SafetyJudge(config.safety, config.obstacles, config.room)),
            self.tracker,
            log_writer=log_writer,
            offloop_above=(mission.control.offloop_allocation_above
                           if self.rules.offloop_allocation else None),
            resync_after_s=settings.timeout_s,
            safety_filter=SafetyFilter(config.safety, 1.0 / mission.control.rate_hz,
                                       config.gains.v_max, config.obstacles, config.room)
            if config.safety.filter else None,
        )
        self.status = MissionStatus(mission=mission.name, goals_total=self.tracker.goals_total)
        self._log = log_writer
        self._on_status = on_status
        self._on_event = on_event
        self.active: list[str] = list(self.handles)
        self.lost: set[str] = set()
        self.departed: dict[str, str] = {}  # lost vehicles that left by themselves -> why
        self._airborne: set[str] = set()
        self._velocity_control = False  # the vehicles follow our set points (not take-off)
        self._landing = False  # land_all began: the vehicles come down because we say so
        self._flight_states = flight_states or HandleStates(self.handles)
        self._departures = DepartureWatch(self.active, self.rules.departure_debounce_s)
        self._fallback: set[str] = set()  # vehicles the safety filter flew on its fallback
        self._timing_told = -math.inf  # when the last timing note was told
        self._breach_told = False
        self.requests = requests or OperatorRequests(mission)
        self.requests.attach(self.tracker)  # live goals: checked from the swarm, summarised
        self._t0: float | None = None
        self._last_status: float | None = None
        self._links = Connectivity(self.handles, 0.5 * self.period)  # within one step
        self._tasks: set[asyncio.Future[None]] = set()
        # The commands of vehicles that come back (a whole shard at once, after a stall) share
        # the limit of every other batch of commands (FlightRules.max_concurrent_commands).
        self._command_gate = asyncio.Semaphore(max(1, self.rules.max_concurrent_commands))

    @property
    def planner(self) -> Planner:
        return self.control.planner

    @property
    def estimator(self) -> Estimator:
        return self.control.estimator

    # ----- inputs from outside (bus, CLI) ---------------------------------------------------
    def request_goal(self, goal: np.ndarray, sender: str = "") -> None:
        """A live goal (the paper's sudden target change): flown from the next control step;
        raises :class:`~gcs.flight.requests.GoalRefused` (a ValueError) with the reason."""
        self.requests.request_goal(goal, sender)

    def request_land(self) -> None:
        self.requests.request_land()

    # ----- helpers -----------------------------------------------------------------------------
    @property
    def period(self) -> float:
        return 1.0 / self.mission.control.rate_hz

    def _t(self) -> float:
        """Run time, s: the clock since the first thing this supervisor did."""
        now = self.clock.now()
        if self._t0 is None:
            self._t0 = now
        return now - self._t0

    def _telemetry(self, vid: str) -> VehicleTelemetry | None:
        return self.handles[vid].telemetry()

    async def _all(self, what: str, ids: list[str],
                   call: Callable[[VehicleHandle], Awaitable[None]]) -> dict[str, Exception]:
        """Run one command on several vehicles at once (at most
        ``rules.max_concurrent_commands`` in flight); returns the failures by vehicle."""
        ids = list(ids)  # the caller's list (self.active) may change while they run
        gate = asyncio.Semaphore(max(1, self.rules.max_concurrent_commands))

        async def gated(vid: str) -> None:
            async with gate:
                await call(self.handles[vid])

        results = await asyncio.gather(*(gated(v) for v in ids), return_exceptions=True)
        failures = {}
        for vid, r in zip(ids, results, strict=True):
            if isinstance(r, BaseException):
                if not isinstance(r, Exception):
                    raise r
                failures[vid] = r
                self._event(MissionEvent.COMMAND_FAILED, f"{what}: {r}", vid)
        return failures

    async def _wait(self, phase: str, timeout_s: float, ids: list[str],
                    ok: Callable[[str], bool]) -> None:
        """Wait, one control period at a time, until ``ok`` holds for every vehicle of ``ids``."""
        deadline = self.clock.now() + timeout_s
        while True:
            missing = [v for v in ids if not ok(v)]
            if not missing:
                return
            if self.clock.now() > deadline:
                raise MissionAborted(f"{phase}: timed out after {timeout_s:g} s waiting for "
                                     f"{', '.join(missing)}")
            self._publish(force=False)
            await self.clock.sleep_until(self.clock.now() + self.period)

    async def _ticks(self) -> Any:
        """Control-step instants at the mission's rate, from now; after a stall the missed
        steps are skipped rather than run in a burst."""
        next_tick = self.clock.now()
        while True:
            await self.clock.sleep_until(next_tick)
            now = self.clock.now()
            next_tick += self.period
            if now > next_tick:
                next_tick = now + self.period
            yield now

    def _sense(self, now: float) -> Belief:
        """Telemetry in, then losses (a track is judged on everything that arrived, and the
        planner must not see a lost vehicle), then the estimate of the others."""
        self.control.ingest(now)
        self._check_losses(now)
        if not self.active:
            raise MissionAborted("every vehicle was lost")
        return self.control.predict(now, self.active)

    # ----- phases --------------------------------------------------------------------------------
    async def connect(self) -> None:
        self._publish(phase=Phase.CONNECT, message="waiting for vehicles")

        def healthy(v: str) -> bool:
            # Heard, placed, and its autopilot known (MAVLink: a HEARTBEAT came), since the
            # commands that follow depend on which autopilot it is.
            tel = self._telemetry(v)
            return (self.handles[v].connected() and tel is not None
                    and tel.position is not None and tel.autopilot != "unknown")

        try:
            await self._wait("connect", self.mission.timeouts.connect_s, self.active, healthy)
        except MissionAborted as e:
            # Say, per missing vehicle, what its link saw (nothing heard where, no position,
            # autopilot not recognised, not placed...).
            missing = [v for v in self.active if not healthy(v)]
            if len(missing) > _NAMED_MISSING:
                # A large swarm: one line by shard, each group a slice with one vehicle's
                # diagnosis, not a paragraph per vehicle.
                groups = missing_by_shard(self.mission, missing,
                                          lambda v: shard_of(self.handles.get(v)))
                first = [ids[0] for _, ids in groups]
                said = await asyncio.gather(*(self._explain(v) for v in first))
                raise MissionAborted(waiting_message(
                    "connect", self.mission.timeouts.connect_s, self.mission, missing,
                    self.handles, {v: t or "no diagnosis from its link"
                                   for v, t in zip(first, said, strict=True)})) from None
            told = await asyncio.gather(*(self._explain(v) for v in missing))
            why = [f"{v}: {text or 'no diagnosis from its link'}"
                   for v, text in zip(missing, told, strict=True)]
            raise MissionAborted(f"{e} ({'; '.join(why)})" if why else str(e)) from None
        self._preflight()

    async def _explain(self, vid: str) -> str:
        """The vehicle's diagnosis, from its link (across the bus if need be), within 5 s."""
        h = self.handles[vid]
        try:
            return await asyncio.wait_for(h.explain(), 5.0)
        except (TimeoutError, CommandError):
            return h.diagnosis()

    def _preflight(self) -> None:
        """Refuse to arm when the believed start positions cannot be right: two vehicles closer
        than the safety distance, one outside the arena, or one far from its ``start`` (a world
        frame mistake: issue 14's vehicles planned as if at one point)."""
        positions = {}
        for vid in self.active:
            tel = self._telemetry(vid)
            positions[vid] = None if tel is None else tel.position
        problems = preflight_problems(self.mission, positions)
        if problems:
            raise MissionAborted("preflight: the believed start positions are wrong: "
                                 + "; ".join(problems))

    async def arm_and_takeoff(self) -> None:
        alt = self.mission.formation.altitude
        self._publish(phase=Phase.ARM, message="arming")
        failed = await self._all("arm", self.active, lambda h: h.arm())
        if failed:
            # Nothing flies: the vehicles that did arm are disarmed again, not left armed on
            # the floor until their autopilot gives up.
            armed = [v for v in self.active if v not in failed]
            if armed:
                await self._all("disarm", armed, lambda h: h.disarm())
            raise MissionAborted("arming refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))
        self._publish(phase=Phase.TAKEOFF, message=f"taking off to {alt:g} m")
        self._airborne.update(self.active)
        self.tracker.took_off = True  # from here on, a failure is an abort, not a refusal
        # With the safety filter the autopilots only hop off the floor; the climb is flown
        # under the filter, as everything after it.
        filtered = self.control.safety_filter is not None
        hop = min(alt, TAKEOFF_HOP_M) if filtered else alt
        floor = float(self.mission.arena.lo[2])
        failed = await self._all("takeoff", self.active, lambda h: h.takeoff(hop))
        if failed:
            raise MissionAborted("takeoff refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))
        await self._climb(floor + hop)
        # The vehicles that switch first hover at the hop's height on set points while the
        # others switch: a thousand take seconds, and an autopilot in OFFBOARD (GUIDED) that
        # gets no set point fails safe within about a second.
        switching = asyncio.ensure_future(self._all("velocity control", self.active,
                                                    lambda h: h.start_velocity_control()))
        try:
            # A small swarm (and fast time) switches within a period, with no step between.
            await asyncio.wait({switching}, timeout=self.period)
            await self._filtered_vertical(Phase.TAKEOFF, floor + hop, CLIMB_SPEED, math.inf,
                                          until=switching.done)
        finally:
            if not switching.done():
                switching.cancel()
        failed = switching.result()
        if failed:
            raise MissionAborted("velocity control refused by " + "; ".join(
                f"{v} ({e})" for v, e in failed.items()))
        self._velocity_control = True
        if hop < alt:
            deadline = self.clock.now() + self.mission.timeouts.takeoff_s
            if not await self._filtered_vertical(Phase.TAKEOFF, floor + alt, CLIMB_SPEED,
                                                 deadline):
                raise MissionAborted(f"takeoff: the climb under the safety filter did not "
                                     f"reach {alt:g} m within "
                                     f"{self.mission.timeouts.takeoff_s:g} s")

    async def _climb(self, altitude: float) -> None:
        """Control steps while the autopilots climb, until every vehicle is at ``altitude``
        (m, world z). The step that finds them there belongs to the next phase."""
        deadline = self.clock.now() + self.mission.timeouts.takeoff_s
        tol = self.rules.takeoff_tolerance_m
        async for now in self._ticks():
            belief = self._sense(now)
            z = self.control.decision_positions(belief)[:, 2]
            if np.all(np.abs(z - altitude) < tol):  # NaN (not known yet) is not there
                return
            if now > deadline:
                low = [v for v, zi in zip(belief.ids, z, strict=True)
                       if not abs(zi - altitude) < tol]
                raise MissionAborted(f"takeoff: timed out after "
                                     f"{self.mission.timeouts.takeoff_s:g} s waiting for "
                                     f"{', '.join(low)}")
            self.control.observe(self._t(), Phase.TAKEOFF.value, None, belief, None, None)
            self._safety_events(None)
            self._publish(force=False)

    async def fly_goals(self) -> None:
        self._publish(phase=Phase.GOALS, message="flying")
        goal_started = self.clock.now()
        async for now in self._ticks():
            if self.requests.land.is_set():
                self._event(MissionEvent.LAND_REQUESTED, "landing before the last goal")
                return
            if (live := self.requests.take_goal()) is not None:
                self.tracker.fly_live_goal(live, self._t())
                self._event(MissionEvent.GOAL, f"{live.label()} flown from now")
                goal_started = now
            if self.tracker.done:
                return
            belief = self._sense(now)
            goal = self.tracker.current_goal
            assert goal is not None
            commands, plan = self.control.plan(now, belief, goal, self._lost_obstacles())
            for vid, u in zip(belief.ids, commands, strict=True):
                self.handles[vid].set_velocity(u)
            self.control.sent(self.clock.now() - now)
            obs = self.control.observe(self._t(), Phase.GOALS.value, goal, belief, commands, plan)
            self._safety_events(plan.safety if plan is not None else None)
            if self.tracker.check_arrival(self.control.decision_positions(belief)):
                self._event(MissionEvent.GOAL_REACHED, self.tracker.last_arrival)
                goal_started = now
            elif now - goal_started > self.mission.goals.timeout_s:
                raise MissionAborted(f"{self.tracker.current_label} not reached within "
                                     f"{self.mission.goals.timeout_s:g} s")
            if self._status_due():
                self._publish_step(goal, belief, obs, plan)

    async def _filtered_vertical(self, phase: Phase, target: float, speed: float,
                                 deadline: float, floor: bool = True,
                                 until: Callable[[], bool] | None = None) -> bool:
        """Fly every active vehicle up or down to ``target`` (m, world z) at up to ``speed``
        (m/s) under the safety filter, braking horizontally (away from the obstacles and each
        other), until all are within the take-off tolerance of it (or, given ``until``, until
        it holds). False if ``deadline`` (s, clock) came first. ``floor`` False leaves the
        floor out of the filter (landing)."""
        tol = self.rules.takeoff_tolerance_m
        async for now in self._ticks():
            if until is not None and until():
                return True
            belief = self._sense(now)
            z = self.control.decision_positions(belief)[:, 2]
            if until is None and np.all(np.abs(z - target) < tol):
                return True
            if now > deadline:
                return False
            nominal = np.zeros((len(belief.ids), 3))
            nominal[:, 2] = np.clip(VERTICAL_GAIN * (target - belief.positions[:, 2]),
                                    -speed, speed)
            commands, report = self.control.hold(now, belief, nominal, self._lost_obstacles(),
                                                 floor=floor)
            for vid, u in zip(belief.ids, commands, strict=True):
                self.handles[vid].set_velocity(u)
            self.control.sent(self.clock.now() - now)
            self.control.observe(self._t(), phase.value, None, belief, commands, None, report)
            self._safety_events(report)
            self._publish(force=False)
        return False  # pragma: no cover - the ticks never end

    async def run(self) -> MissionSummary:
        """Fly the whole mission; returns the summary. Lands everyone on failure and on
        cancellation (the cancellation is re-raised after landing)."""
        try:
            await self.connect()
            if self._on_connected is not None:  # set-up is done (gcs start: settle_heap)
                self._on_connected()
            await self.arm_and_takeoff()
            await self.fly_goals()
            await self.land_all()
            # A vehicle lost in the air (or still armed) is not a completed mission, whatever
            # the others reached: say which and how it ended.
            if self.rules.judge_final_states:
                self.tracker.stranded = tuple(f"{v}: {o.describe()}" for v, o
                                              in self.final_states().items() if not o.down)
            self.tracker.completed = (self.tracker.goals_reached == self.tracker.goals_total
                                      and not self.tracker.stranded and not self.departed)
            self._publish(phase=Phase.DONE, message=self.tracker.outcome_message())
        except MissionAborted as exc:
            self.tracker.failure = str(exc)
            self._event(MissionEvent.MISSION_ABORTED, str(exc))
            self._publish(phase=Phase.FAILED, message=str(exc))
            await self._safe_land()
            self._publish(phase=Phase.FAILED, message=str(exc))  # landing is over: still failed
        except asyncio.CancelledError:
            self.tracker.failure = "interrupted"
            self.tracker.interrupted = True
            self._event(MissionEvent.INTERRUPTED, "landing everyone")
            await asyncio.shield(self._safe_land())
            raise
        finally:
            self.control.cancel()
        return self.summary()

    async def _safe_land(self) -> None:
        try:
            await self.land_all()
        except MissionAborted as exc:
            self._event(MissionEvent.LAND_TIMEOUT, str(exc))

    def final_states(self) -> dict[str, VehicleOutcome]:
        """Each vehicle as last heard, now: armed, landed state, lost (not heard for the link's
        timeout) and how long ago it was last heard."""
        now = self.clock.now()
        final = {}
        for vid, h in self.handles.items():
            tel = h.telemetry()
            if tel is None:
                final[vid] = VehicleOutcome(armed=None, landed=None)  # never heard
                continue
            final[vid] = VehicleOutcome(armed=tel.armed, landed=tel.landed.value,
                                        lost=not h.connected(),
                                        silent_s=round(max(0.0, now - tel.received_s), 1))
        return final

    def summary(self) -> MissionSummary:
        return self.tracker.summary(vehicles_final=self.final_states())


# Up to this many vehicles missing at connect are explained one by one; more, by shard.
_NAMED_MISSING = 8


