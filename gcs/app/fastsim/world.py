"""The simulated world of ``gcs simulate``: N vehicles of the Eq. (8) model and a simulated clock.

:class:`FastWorld` is the other side of the vehicle interface in fast time. Each vehicle is a
:class:`FastVehicle` (a :class:`links.base.VehicleHandle`) that behaves like a small autopilot:
arming, a vertical climb to the take-off altitude, velocity set points, hold, a vertical landing
that ends on the floor, and disarming after it has landed; :meth:`FastWorld.failsafe_land` is an
autopilot's own failsafe (battery, offboard loss, geofence) landing a vehicle by itself. The
world advances in blocks of one control period: at the start of a block each vehicle's command
is computed from its mode and held for the block's dynamics steps (zero-order hold, as a set
point is held between control steps), then saturated to ``v_max``.

What the estimator sees comes through :class:`SimulatedTelemetry`: the true state sampled at the
telemetry rate and passed through the mission's ``telemetry_faults``; with no faults, the truth
at each control step. The run's figures are taken on the true positions after every dynamics
step (:class:`TruthObserver`), so nothing between control steps is missed.

Units: m, m/s, s; world ENU.
"""

from __future__ import annotations

import asyncio
import enum
import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from gcs.app.fastsim.timing import TimingDraws
from gcs.app.faults import FaultInjector
from gcs.estimation import SwarmPrediction
from gcs.flight.departures import IN_AIR, LANDING, ON_GROUND
from gcs.flight.sensing import Observation
from gcs.flight.tracker import MissionTracker
from gcs.flight.verdict import SafetyJudge
from gcs.formation.controller import saturate
from gcs.formation.metrics import (
    min_separation,
    min_separation_series,
    obstacle_distance,
    wall_distance,
)
from gcs.formation.obstacles import Obstacle, Room
from gcs.formation.planner import PlanStep
from links.base import CommandError, LandedState, VehicleHandle, VehicleTelemetry
from sim.vehicle_model import VehicleModel

__all__ = ["FastVehicle", "FastWorld", "PerfectTelemetry", "SimulatedTelemetry", "TruthObserver",
           "WorldClock"]

LANDED_HEIGHT_M = 0.02  # a vehicle this close to the floor has landed
TAKEOFF_GAIN = 2.0  # 1/s: climb rate per metre below the take-off altitude


class Mode(enum.IntEnum):
    IDLE = 0  # disarmed, or armed on the ground
    TAKEOFF = 1
    VELOCITY = 2
    HOLD = 3
    LAND = 4


@dataclass(frozen=True)
class WorldSettings:
    """Attributes:
        control_rate_hz: the mission's control rate; a block of the world is one period.
        dynamics_hz: at least this many dynamics steps per second.
        v_max: speed limit of every command, m/s.
        takeoff_speed: climb speed limit, m/s.
        land_speed: descent speed, m/s.
        disarm_after_landing_s: landed vehicles disarm by themselves after this, s.
    """

    control_rate_hz: float
    dynamics_hz: float = 200.0
    v_max: float = 0.5
    takeoff_speed: float = 0.4
    land_speed: float = 0.3
    disarm_after_landing_s: float = 2.0


class FastWorld:
    """Every simulated vehicle of a run, advanced together (vectorized over (N, 3))."""

    def __init__(self, ids: Sequence[str], starts: np.ndarray, floor_z: float,
                 settings: WorldSettings, timing: TimingDraws | None = None) -> None:
        rate = settings.control_rate_hz
        # The live path's timing (gcs.app.fastsim.timing); None: set points act at once.
        self.timing = timing
        self._arrivals: list[tuple[float, int, str, tuple[float, float, float]]] = []
        self._arrival_seq = 0
        self.settings = settings
        self.substeps = max(1, math.ceil(settings.dynamics_hz / rate))
        self.dt = 1.0 / (rate * self.substeps)
        self.floor_z = floor_z
        self.model = VehicleModel(self.dt, floor_z=floor_z)
        self.ids: list[str] = list(ids)  # vehicles in the world, in mission order
        self._index = {v: k for k, v in enumerate(self.ids)}
        self.state = self.model.initial(np.asarray(starts, dtype=float))
        n = len(self.ids)
        self.mode = np.full(n, Mode.IDLE, dtype=np.int8)
        self._velocity_count = 0
        self.armed = np.zeros(n, dtype=bool)
        self.landed_at = np.full(n, math.nan)  # s; NaN while not landed
        self.setpoint = np.zeros((n, 3))
        self.takeoff_z = np.zeros(n)
        self.t = 0.0
        self._generation = 0  # counts removals (rows change)
        self._state_rows: tuple[tuple[str, ...], int, np.ndarray] | None = None
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_seq = 0
        self.listeners: list[Callable[[float, np.ndarray, list[str]], None]] = []
        self.handles = {vid: FastVehicle(self, vid) for vid in self.ids}

    # ----- time ----------------------------------------------------------------------------
    def at(self, t: float, action: Callable[[], None]) -> None:
        """Run ``action`` once the world's time reaches ``t`` (s), at a block boundary."""
        heapq.heappush(self._timers, (float(t), self._timer_seq, action))
        self._timer_seq += 1
        self._run_timers()

    def _run_timers(self) -> None:
        while self._timers and self._timers[0][0] <= self.t:
            heapq.heappop(self._timers)[2]()

    def advance_to(self, t: float) -> None:
        """Advance whole blocks (control periods) until the world's time reaches ``t``; with
        timing that moves the control steps, blocks of at most a period, ending at ``t`` (to
        the dynamics step)."""
        moves = self.timing is not None and self.timing.timing.moves_steps
        while self.t < t - 0.5 * self.dt:
            steps = self.substeps
            if moves:
                steps = max(1, min(steps, round((t - self.t) / self.dt)))
            self._block(steps)

    def _block(self, steps: int | None = None) -> None:
        steps = self.substeps if steps is None else steps
        t0 = self.t
        if not self._arrivals:
            u = self._commands()
            self.state, trace = self.model.advance(self.state, u, steps)
        else:  # set points arrive within the block: split it where they do
            parts = []
            done = 0
            while done < steps:
                self._deliver(self.t + 0.5 * self.dt)
                nxt = steps
                if self._arrivals:
                    due = math.ceil((self._arrivals[0][0] - self.t) / self.dt - 0.5)
                    nxt = min(steps, done + max(1, due))
                self.state, part = self.model.advance(self.state, self._commands(), nxt - done)
                parts.append(part)
                self.t = t0 + nxt * self.dt
                done = nxt
            trace = parts[0] if len(parts) == 1 else np.concatenate(parts)
        self.t = t0 + steps * self.dt
        for listener in self.listeners:
            listener(t0, trace, self.ids)
        self._detect_landing()
        self._run_timers()

    def send_setpoint(self, vid: str, u: tuple[float, float, float]) -> None:
        """Vehicle ``vid``'s new set point (m/s, ENU): from the next dynamics step, or, with
        set-point timing, once its delivery delay has passed."""
        if self.timing is None or not self.timing.timing.moves_setpoints:
            k = self.row(vid)
            if k is not None:
                self.setpoint[k] = u
            return
        delay = float(self.timing.setpoint_delays(1)[0])
        heapq.heappush(self._arrivals, (self.t + delay, self._arrival_seq, vid, u))
        self._arrival_seq += 1

    def _deliver(self, t: float) -> None:
        """The set points that have arrived by ``t`` (s) take effect (a lost vehicle's are
        dropped)."""
        while self._arrivals and self._arrivals[0][0] <= t:
            _, _, vid, u = heapq.heappop(self._arrivals)
            k = self.row(vid)
            if k is not None:
                self.setpoint[k] = u

    def _commands(self) -> np.ndarray:
        """Each vehicle's command for the next block, from its mode (m/s, ENU), saturated."""
        s = self.settings
        if self._all_velocity:  # the usual block: everyone follows its set point
            return saturate(self.setpoint, s.v_max)
        z = self.state.position[:, 2]
        u = np.zeros((len(self.ids), 3))
        vel = self.mode == Mode.VELOCITY
        u[vel] = self.setpoint[vel]
        climb = self.mode == Mode.TAKEOFF
        u[climb, 2] = np.clip(TAKEOFF_GAIN * (self.takeoff_z[climb] - z[climb]),
                              -s.takeoff_speed, s.takeoff_speed)
        # Landing pushes down until the motors stop, as a real vehicle presses on the ground.
        u[self.mode == Mode.LAND, 2] = -s.land_speed
        return saturate(u, s.v_max)

    @property
    def _all_velocity(self) -> bool:
        return self._velocity_count == len(self.ids)

    def set_mode(self, k: int, mode: Mode) -> None:
        """Vehicle ``k``'s mode (kept with a count of velocity-controlled vehicles, which lets
        the usual block skip the per-mode work)."""
        self._velocity_count += int(mode == Mode.VELOCITY) - int(self.mode[k] == Mode.VELOCITY)
        self.mode[k] = mode

    def _detect_landing(self) -> None:
        if self._all_velocity:
            return
        landing = (self.mode == Mode.LAND) & self.armed
        down = landing & (self.state.position[:, 2] <= self.floor_z + LANDED_HEIGHT_M)
        self.landed_at[down & np.isnan(self.landed_at)] = self.t
        done = down & (self.t - self.landed_at >= self.settings.disarm_after_landing_s - 1e-9)
        for k in np.flatnonzero(done):
            self.armed[k] = False
            self.set_mode(int(k), Mode.IDLE)

    # ----- vehicles ------------------------------------------------------------------------
    def row(self, vid: str) -> int | None:
        return self._index.get(vid)

    def failsafe_land(self, vid: str) -> None:
        """Vehicle ``vid``'s autopilot lands it by itself, as a PX4 failsafe (battery, offboard
        loss, geofence) does: mode LAND, set points ignored, disarmed once landed."""
        k = self.row(vid)
        if k is not None and self.armed[k]:
            self.set_mode(k, Mode.LAND)

    def flight_states(self, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Armed bits and landed states (:data:`gcs.flight.departures.LANDED_CODES`) of ``ids``
        now, as :class:`FastVehicle` reports them, on whole arrays (a
        :class:`gcs.flight.departures.FlightStateSource`); not in the world: False, unknown."""
        key, cached = tuple(ids), self._state_rows
        if cached is None or cached[0] != key or cached[1] != self._generation:
            cached = self._state_rows = (key, self._generation, np.fromiter(
                (self._index.get(v, -1) for v in key), dtype=np.intp, count=len(key)))
        rows = cached[2]
        there, r = rows >= 0, rows[rows >= 0]
        armed, landed = np.zeros(len(rows), dtype=bool), np.zeros(len(rows), dtype=np.int8)
        armed[there] = self.armed[r]
        mode = self.mode[r]
        landed[there] = np.where(~np.isnan(self.landed_at[r]) | (mode == Mode.IDLE), ON_GROUND,
                                 np.where(mode == Mode.LAND, LANDING, IN_AIR))
        return armed, landed

    def remove(self, vid: str) -> None:
        """Take a vehicle out of the world (it is lost: silent from now on)."""
        k = self.row(vid)
        if k is None:
            return
        self.set_mode(k, Mode.IDLE)
        keep = np.arange(len(self.ids)) != k
        self.state = self.model.remove(self.state, keep)
        for name in ("mode", "armed", "landed_at", "setpoint", "takeoff_z"):
            setattr(self, name, getattr(self, name)[keep])
        self.ids.pop(k)
        self._index = {v: i for i, v in enumerate(self.ids)}
        self._generation += 1

    def positions(self, ids: Sequence[str]) -> np.ndarray:
        """True positions of ``ids`` now, (N, 3) m (NaN for a vehicle not in the world)."""
        return self._rows(ids, self.state.position)

    def velocities(self, ids: Sequence[str]) -> np.ndarray:
        """True velocities of ``ids`` now, (N, 3) m/s (NaN for a vehicle not in the world)."""
        return self._rows(ids, self.state.velocity)

    def _rows(self, ids: Sequence[str], values: np.ndarray) -> np.ndarray:
        if list(ids) == self.ids:
            return values.copy()
        out = np.full((len(ids), 3), math.nan)
        for i, vid in enumerate(ids):
            k = self._index.get(vid)
            if k is not None:
                out[i] = values[k]
        return out


class FastVehicle(VehicleHandle):
    """One vehicle of a :class:`FastWorld` behind the vehicle interface. Commands take effect
    at once (the next block); a vehicle taken out of the world answers nothing."""

    def __init__(self, world: FastWorld, vehicle_id: str) -> None:
        self.world = world
        self.vehicle_id = vehicle_id

    def _row(self, command: str) -> int:
        k = self.world.row(self.vehicle_id)
        if k is None:
            raise CommandError(self.vehicle_id, command, "no answer (vehicle lost)")
        return k

    def telemetry(self) -> VehicleTelemetry | None:
        """The vehicle's own state now (what reaches the estimator is
        :class:`SimulatedTelemetry`'s)."""
        w = self.world
        k = w.row(self.vehicle_id)
        if k is None:
            return None
        mode = Mode(int(w.mode[k]))
        if not math.isnan(w.landed_at[k]) or (mode == Mode.IDLE):
            landed = LandedState.ON_GROUND
        elif mode == Mode.LAND:
            landed = LandedState.LANDING  # as PX4's EXTENDED_SYS_STATE until touchdown
        else:
            landed = LandedState.IN_AIR
        return VehicleTelemetry(
            vehicle_id=self.vehicle_id, stamp_s=w.t, received_s=w.t,
            position=w.state.position[k].copy(), velocity=w.state.velocity[k].copy(),
            armed=bool(w.armed[k]), mode=mode.name, landed=landed, autopilot="fastsim",
        )

    def connected(self) -> bool:
        return self.world.row(self.vehicle_id) is not None

    async def arm(self) -> None:
        self.world.armed[self._row("arm")] = True

    async def disarm(self) -> None:
        k = self._row("disarm")
        self.world.armed[k] = False
        self.world.set_mode(k, Mode.IDLE)

    async def takeoff(self, altitude_m: float) -> None:
        k = self._row("takeoff")
        if not self.world.armed[k]:
            raise CommandError(self.vehicle_id, "takeoff", "DENIED (not armed)")
        self.world.takeoff_z[k] = self.world.state.position[k, 2] + altitude_m
        self.world.set_mode(k, Mode.TAKEOFF)
        self.world.landed_at[k] = math.nan

    async def start_velocity_control(self) -> None:
        k = self._row("velocity control")
        self.world.setpoint[k] = 0.0
        self.world.set_mode(k, Mode.VELOCITY)

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        k = self.world.row(self.vehicle_id)
        if k is not None:
            x, y, z = (float(c) for c in velocity_enu)
            # A non-finite set point is never flown: the vehicle holds instead.
            self.world.send_setpoint(self.vehicle_id, (x, y, z) if math.isfinite(x + y + z)
                                     else (0.0, 0.0, 0.0))

    async def hold(self) -> None:
        self.world.set_mode(self._row("hold"), Mode.HOLD)

    async def land(self) -> None:
        self.world.set_mode(self._row("land"), Mode.LAND)

    async def emergency_stop(self) -> None:
        k = self._row("emergency stop")
        self.world.armed[k] = False
        self.world.set_mode(k, Mode.IDLE)


class SimulatedTelemetry:
    """What a telemetry link delivers from the world: a :class:`~gcs.flight.sensing.TelemetryFeed`.

    The true state is sampled at ``rate_hz`` on the dynamics steps, passed through a seeded
    :class:`~gcs.app.faults.FaultInjector` and delivered when its latency has passed. Without
    faults, :class:`PerfectTelemetry` stands in.
    """

    def __init__(self, world: FastWorld, injector: FaultInjector, rate_hz: float,
                 timing: TimingDraws | None = None) -> None:
        self.world = world
        self.injector = injector
        self.period = 1.0 / rate_hz
        self.next_sample = 0.0
        self.inbox: list[tuple[float, int, VehicleTelemetry]] = []  # a heap by delivery time
        self.seq = 0
        self.timing = timing  # the tail of the ages (gcs.app.fastsim.timing), or None
        self._stamps: dict[str, float] = {}  # the newest delivered stamp per vehicle, s
        world.listeners.append(self._sample)

    def _sample(self, t0: float, trace: np.ndarray, ids: list[str]) -> None:
        dt = self.world.dt
        for k in range(len(trace)):
            t_k = t0 + (k + 1) * dt
            if t_k + 1e-9 < self.next_sample:
                continue
            self.next_sample += self.period
            deliveries = self.injector.apply(t_k, trace[k, 0], trace[k, 1])
            if self.timing is not None:
                extra = self.timing.telemetry_extra(t_k)
                if extra > 0:
                    deliveries = [replace(d, deliver_at_s=d.deliver_at_s + extra)
                                  for d in deliveries]
            for d in deliveries:
                heapq.heappush(self.inbox, (d.deliver_at_s, self.seq, d.telemetry(ids[d.vehicle])))
                self.seq += 1

    def drain(self, now: float) -> list[VehicleTelemetry]:
        out = []
        while self.inbox and self.inbox[0][0] <= now:
            tel = heapq.heappop(self.inbox)[2]
            out.append(tel)
            if tel.stamp_s > self._stamps.get(tel.vehicle_id, -math.inf):
                self._stamps[tel.vehicle_id] = tel.stamp_s
        return out

    def ages(self, ids: Sequence[str]) -> list[float | None]:
        """Each vehicle's telemetry age now (the world's time less its newest delivered
        sample's stamp), s; None: never heard (as a live feed's ``ages``)."""
        now = self.world.t
        return [None if (s := self._stamps.get(v)) is None else now - s for v in ids]


class PerfectTelemetry:
    """Telemetry without faults, as feed and estimator at once: every vehicle's true state at
    each control step, unfiltered (a perfect measurement needs no filter). The same result as
    delivering the truth to an unfiltered estimator, without a snapshot per vehicle and step."""

    def __init__(self, world: FastWorld) -> None:
        self.world = world

    def drain(self, now: float) -> list[VehicleTelemetry]:
        return []

    def ingest(self, telemetry: VehicleTelemetry) -> None:
        pass

    def predict(self, ids: Sequence[str], t_s: float) -> SwarmPrediction:
        q = self.world.positions(ids)
        return SwarmPrediction(q, self.world.velocities(ids), None, ~np.isnan(q[:, 0]))

    def ended(self, now_s: float) -> list[str]:
        return []  # a vehicle taken out of the world is lost through connected()

    def forget(self, vehicle_id: str) -> None:
        pass


class TruthObserver:
    """Figures on the world's true positions, at every dynamics step since the last control
    step; phase decisions on the true positions too (the simulator knows them)."""

    def __init__(self, world: FastWorld, obstacles: tuple[Obstacle, ...], room: Room | None,
                 judge: SafetyJudge | None = None):
        self.world = world
        self._obstacles = obstacles
        self._room = room
        self._judge = judge
        self._traces: list[np.ndarray] = []  # positions (S, N, 3) of each block since the last
        world.listeners.append(lambda t0, trace, ids: self._traces.append(trace[:, 0]))

    def positions(self, ids: Sequence[str], believed: np.ndarray) -> np.ndarray:
        return self.world.positions(ids)

    def record(self, t: float, tracker: MissionTracker, ids: Sequence[str],
               believed: np.ndarray, plan: PlanStep | None) -> Observation:
        w = self.world
        q = w.state.position.copy()
        traces, self._traces = self._traces, []
        flat = np.concatenate([q, *(tr.reshape(-1, 3) for tr in traces)])
        d_o = obstacle_distance(flat, self._obstacles)
        d_w = wall_distance(flat, self._room)
        if len(traces) == 1 and traces[0].shape[1] == len(q):  # the usual step: one block
            sep = self._block_separation(np.concatenate([q[None], traces[0]]), tracker)
        else:
            sep = min([min_separation(q), *(min_separation_series(tr) for tr in traces)])
        tracker.observe(t, tuple(w.ids), q, d_o, d_w,
                        plan.reallocated if plan is not None else False,
                        plan.formation_error if plan is not None else None, separation=sep)
        if self._judge is not None and len(q):
            snaps = (flat.reshape(-1, len(q), 3) if all(tr.shape[1] == len(q) for tr in traces)
                     else q[None])  # a vehicle left mid-step: judge the step's end only
            tracker.record_breach(self._judge.breach(
                t, tuple(w.ids), snaps, sep, float(d_o.min()), float(d_w.min())))
        return Observation(tuple(w.ids), q,
                           float(d_o[:len(q)].min()) if len(q) else float("inf"))

    def _block_separation(self, series: np.ndarray, tracker: MissionTracker) -> float:
        """The smallest separation over one block's snapshots ((S, N, 3) m), or, when the block
        provably cannot go below the run's minimum so far nor the safety distance, the first
        snapshot's (the summary's minimum is the same either way, and it is much cheaper: no
        vehicle moves more than ``moved`` in a block, so no pair closes by more than twice
        that)."""
        snap = min_separation(series[0])
        moved = series - series[:1]
        lower = snap - 2.0 * math.sqrt(float(np.einsum("snd,snd->sn", moved, moved).max()))
        floor = tracker.min_separation
        if self._judge is not None:
            floor = min(floor, self._judge.settings.min_separation_m)
        if lower >= floor:
            return snap
        return min_separation_series(series)


class WorldClock:
    """A :class:`links.clock.Clock` whose time is the world's: waiting advances the world.

    Only the supervisor waits in fast time, so whoever sleeps moves time; every wait ends on a
    block boundary (the supervisor waits whole control periods). Past ``max_time_s`` a wait
    raises ``on_timeout()`` instead: the run's watchdog.
    """

    def __init__(self, world: FastWorld, max_time_s: float,
                 on_timeout: Callable[[], Exception]) -> None:
        self.world = world
        self.max_time_s = max_time_s
        self.on_timeout = on_timeout

    def now(self) -> float:
        return self.world.t

    async def sleep_until(self, t: float) -> None:
        if t > self.max_time_s:
            raise self.on_timeout()
        timing = self.world.timing
        if timing is not None and timing.timing.moves_steps:
            t += timing.step_delay()  # the planner's process comes back late
        self.world.advance_to(t)
        await asyncio.sleep(0)
