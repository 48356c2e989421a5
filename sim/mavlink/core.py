"""The whole simulated swarm without any I/O: plant, controller, vehicles, telemetry schedule.

:class:`SwarmCore` is driven by explicit times (seconds on any monotonic clock):
``receive(i, msg, now)`` hands vehicle ``i`` one decoded message and returns its replies;
``advance(now)`` steps the physics up to ``now`` at the fixed physics rate (vectorized over all
vehicles), runs every vehicle's periodic logic, and returns the telemetry that is due, as
``(vehicle index, message)`` pairs. Tests drive it with made-up times; :class:`SimSwarm` drives
it from a clock and wires it to UDP sockets (:class:`~sim.mavlink.tcpswarm.ArduPilotSwarm`: to
TCP serial ports).

``autopilot`` picks what every vehicle of the core behaves like: ``"px4"`` (:class:`Px4Vehicle`,
PX4's default streams) or ``"ardupilot"`` (:class:`~sim.mavlink.apvehicle.ArduCopterVehicle`:
nothing streamed but HEARTBEAT until asked). Frames: the plant and ``positions`` are world ENU;
each vehicle reports from its own EKF origin (``ekf_origins``, default its start position,
plus ``origin_noise_m`` of seeded Gaussian noise per axis), as real firmware does.

``fast`` (default True): the vehicles' truth is computed for all of them once per plant state,
the PX4 vehicles' periodic logic skips the ticks where nothing can happen
(:meth:`Px4Vehicle.update_row`), control rows are written as plain floats, and
``advance(now, packed=True)`` builds the frequent streams for all due vehicles at once
(:mod:`.fasttelemetry`) and packs HEARTBEAT and EXTENDED_SYS_STATE once per distinct content;
the values are the same as ``fast=False`` computes one by one (tests/sim/test_sim_fastpath_core.py
and test_sim_fastpath_logic.py fly both in lockstep and compare every frame and state).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim.vehicle_model import ModelParams

from . import apcommands
from .apparams import ApParamTable
from .apvehicle import AP_DEFAULT_RATES_HZ, ArduCopterVehicle
from .commands import handle_message
from .control import ControlGains, ControlTargets, control
from .coordinates import GeoOrigin
from .fastframe import payload_of
from .fasttelemetry import FAST_STREAMS, GEO_STREAMS, GeoCache, PackedMessage, TickTelemetry
from .params import ParamTable
from .physics import BatteryParams, Plant, PlantState, battery_voltage
from .telemetry import (
    DEFAULT_RATES_HZ,
    EXTENDED_SYS_STATE,
    HEARTBEAT,
    STREAM_IDS,
    Snapshot,
    build,
    snapshot,
)
from .vehicle import Px4Vehicle, Truth

__all__ = ["AUTOPILOTS", "CoreCounters", "SwarmCore"]

AUTOPILOTS = ("px4", "ardupilot")
Vehicle = Px4Vehicle | ArduCopterVehicle

_STREAM_INDEX = {msg_id: k for k, msg_id in enumerate(STREAM_IDS)}
_FAST_COLUMNS = tuple(k for k, msg_id in enumerate(STREAM_IDS) if msg_id in FAST_STREAMS)
MIN_INTERVAL_S = 0.001
MAX_INTERVAL_S = 2000.0  # MESSAGE_INTERVAL.interval_us is an int32
CATCH_UP_S = 0.1  # a stream this far behind skips what it missed instead of catching up
MAX_SYSTEM_ID = 254  # 255 is the usual ground-station id; 0 is broadcast


@dataclass
class CoreCounters:
    """Physics steps taken, and simulated time skipped because the caller fell behind (s)."""

    physics_steps: int = 0
    skipped_s: float = 0.0


_new_truth = object.__new__


class _TruthRows:
    """One plant state's truth for all vehicles as Python values (rows of private copies)."""

    def __init__(self, state: PlantState, plant: Plant) -> None:
        self.state = state
        remaining = state.charge_ah / plant.battery.capacity_ah
        volts = battery_voltage(remaining, state.current_a, plant.battery)
        self.remaining: list[float] = remaining.tolist()
        self.voltage: list[float] = volts.tolist()
        self.yaw: list[float] = state.yaw.tolist()
        self.on_ground: list[bool] = np.asarray(
            plant.touching(state.position[:, 2], state.velocity[:, 2])).tolist()
        # Private copies; a vehicle's rows are views of them, made when its truth is asked for.
        self.position: np.ndarray = state.position.copy()
        self.velocity: np.ndarray = state.velocity.copy()
        self._truths: list[Truth | None] = [None] * len(self.yaw)

    def truth(self, i: int) -> Truth:
        """Vehicle ``i``'s truth (one frozen object per state: nobody changes it)."""
        t = self._truths[i]
        if t is None:
            # Truth's own __init__ sets each field through object.__setattr__ (it is frozen);
            # filling its __dict__ in one go makes the same object at a third of the cost.
            t = self._truths[i] = _new_truth(Truth)
            t.__dict__.update(
                position=self.position[i], velocity=self.velocity[i], yaw=self.yaw[i],
                on_ground=self.on_ground[i], remaining=self.remaining[i], voltage=self.voltage[i])
        return t


class SwarmCore:
    """N simulated multicopters (PX4-like or ArduCopter-like) sharing one plant and one world
    frame (ENU), each reporting from its own EKF origin."""

    def __init__(
        self,
        positions: np.ndarray,
        system_ids: Sequence[int] | None = None,
        *,
        start_s: float = 0.0,
        physics_hz: float = 200.0,
        telemetry_hz: float = 50.0,
        logic_hz: float = 50.0,
        origin: GeoOrigin | None = None,
        params: Mapping[str, float] | None = None,
        floor_z: float = 0.0,
        position_ready_s: float = 1.0,
        battery: BatteryParams | None = None,
        charge: float | Sequence[float] = 1.0,
        yaw: Sequence[float] | None = None,
        model_params: ModelParams | None = None,
        max_catchup_s: float = 0.25,
        autopilot: str = "px4",
        ekf_origins: np.ndarray | Sequence[Sequence[float]] | None = None,
        origin_noise_m: float = 0.0,
        origin_seed: int = 0,
        prearm_report_s: float = 30.0,
        fast: bool = True,
    ) -> None:
        pos = np.array(positions, dtype=float).reshape(-1, 3)
        n = pos.shape[0]
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"unknown autopilot {autopilot!r} (expected one of "
                             f"{', '.join(AUTOPILOTS)})")
        if not (math.isfinite(origin_noise_m) and origin_noise_m >= 0.0):
            raise ValueError(f"origin_noise_m must be >= 0 m, got {origin_noise_m}")
        ids = list(range(1, n + 1)) if system_ids is None else [int(s) for s in system_ids]
        if len(ids) != n or len(set(ids)) != n or not all(1 <= s <= MAX_SYSTEM_ID for s in ids):
            raise ValueError(
                f"need {n} distinct MAVLink system ids in 1..{MAX_SYSTEM_ID} "
                f"(one process serves at most {MAX_SYSTEM_ID} vehicles), got {len(set(ids))} "
                f"distinct in {min(ids, default=0)}..{max(ids, default=0)}"
            )
        if not (physics_hz > 0 and telemetry_hz > 0 and logic_hz > 0):
            raise ValueError("physics_hz, telemetry_hz and logic_hz must be positive")
        self.n = n
        self.fast = fast
        self._rows: _TruthRows | None = None
        self._geo = GeoCache()
        self._payloads: dict[tuple[Any, ...], bytes] = {}  # HEARTBEAT, EXTENDED_SYS_STATE
        self.system_ids = ids
        self.origin = origin or GeoOrigin()
        self.boot_s = start_s
        self.plant = Plant(1.0 / physics_hz, floor_z=floor_z, model_params=model_params,
                           battery=battery)
        self.state: PlantState = self.plant.initial(pos, yaw=yaw, charge=np.asarray(charge))
        self.autopilot = autopilot
        self.ekf_origins = self._ekf_origins(ekf_origins, origin_noise_m, origin_seed)
        self.targets = ControlTargets(n, fast=fast)
        self.gains = ControlGains()
        self.counters = CoreCounters()
        self._t_phys = start_s
        self._max_steps = max(1, int(max_catchup_s * physics_hz))
        self._logic_period = 1.0 / logic_hz
        self._next_logic = start_s
        common: dict[str, Any] = {
            "targets": self.targets, "streams": self, "origin": self.origin, "boot_s": start_s,
            "position_ready_s": position_ready_s,
        }
        self.vehicles: list[Vehicle] = []
        self._handle: Callable[[Any, mavlink.MAVLink_message, float, Truth], list[Any]]
        if autopilot == "px4":
            self.vehicles = [
                Px4Vehicle(i, sid, params=ParamTable(dict(params or {}), system_id=sid),
                           home=self.state.position[i], ekf_origin=self.ekf_origins[i], **common)
                for i, sid in enumerate(ids)
            ]
            self._handle = handle_message
            rates = dict(DEFAULT_RATES_HZ)
            rates[mavlink.MAVLINK_MSG_ID_ATTITUDE] = telemetry_hz
            rates[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = telemetry_hz
        else:
            # ArduPilot: EKF origin = home = where it booted (unless told otherwise).
            self.vehicles = [
                ArduCopterVehicle(i, sid, params=ApParamTable(dict(params or {}), system_id=sid),
                                  home=self.state.position[i], ekf_origin=self.ekf_origins[i],
                                  prearm_report_s=prearm_report_s, **common)
                for i, sid in enumerate(ids)
            ]
            self._handle = apcommands.handle_message
            rates = dict(AP_DEFAULT_RATES_HZ)
        self._index = {sid: i for i, sid in enumerate(ids)}
        default = np.array([1.0 / r if r > 0 else math.inf for r in (rates[m] for m in STREAM_IDS)])
        self._default_interval = default
        self._interval = np.tile(default, (n, 1))
        # Spread vehicles over each period so their messages do not all leave in one burst.
        phase = (np.arange(n) / max(n, 1))[:, None]
        finite = np.isfinite(self._interval)
        self._next_due = np.full((n, len(STREAM_IDS)), math.inf)
        self._next_due[finite] = start_s + (np.where(finite, self._interval, 0.0) * phase)[finite]

    def _ekf_origins(
        self, given: np.ndarray | Sequence[Sequence[float]] | None, noise_m: float, seed: int
    ) -> np.ndarray:
        """(N, 3) world ENU of each vehicle's local origin: ``given``, else its start; plus
        seeded Gaussian noise of ``noise_m`` per axis (real EKF origins carry GPS noise)."""
        n = self.state.position.shape[0]
        if given is None:
            origins = self.state.position.copy()
        else:
            origins = np.array(given, dtype=float).reshape(-1, 3)
            if origins.shape[0] != n or not np.isfinite(origins).all():
                raise ValueError(f"ekf_origins needs {n} finite x,y,z rows (m, world ENU), got "
                                 f"{origins.shape[0]}")
        if noise_m > 0.0:
            origins = origins + np.random.default_rng(seed).normal(0.0, noise_m, (n, 3))
        return origins

    # ----------------------------------------------------------------- lookups

    def index_of(self, system_id: int) -> int:
        """Row of the vehicle with ``system_id``; KeyError if there is none."""
        return self._index[system_id]

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) true positions, m, world ENU (a copy)."""
        return self.state.position.copy()

    def truth(self, i: int) -> Truth:
        """Vehicle ``i`` as the plant has it now."""
        if self.fast:
            return self._truth_rows().truth(i)
        s = self.state
        z, vz = s.position[i, 2], s.velocity[i, 2]
        remaining = float(s.charge_ah[i] / self.plant.battery.capacity_ah)
        volts = battery_voltage(np.array([remaining]), s.current_a[i : i + 1], self.plant.battery)
        return Truth(
            position=s.position[i].copy(),
            velocity=s.velocity[i].copy(),
            yaw=float(s.yaw[i]),
            on_ground=bool(self.plant.touching(z, vz)),
            remaining=remaining,
            voltage=float(volts[0]),
        )

    def _truth_rows(self) -> _TruthRows:
        """Every vehicle's truth for the present plant state, computed once per state (the
        plant steps at most once per tick; messages and the logic loop read it many times).
        Element for element the same arithmetic as the one-vehicle computation."""
        rows = self._rows
        if rows is None or rows.state is not self.state:
            rows = self._rows = _TruthRows(self.state, self.plant)
        return rows

    # ----------------------------------------------------------------- driving

    def receive(
        self, i: int, msg: mavlink.MAVLink_message, now: float
    ) -> list[mavlink.MAVLink_message]:
        """Vehicle ``i``'s replies to ``msg`` arriving at ``now``."""
        return self._handle(self.vehicles[i], msg, now, self.truth(i))

    def advance(
        self, now: float, packed: bool = False
    ) -> list[tuple[int, mavlink.MAVLink_message]]:
        """Step physics to ``now``, run the vehicles' logic, return the telemetry due.

        ``packed``: the frequent streams come as
        :class:`~sim.mavlink.fasttelemetry.PackedMessage` (struct and values, no pymavlink
        object; what a sender packs faster), the rest as pymavlink messages."""
        dt = self.plant.dt
        steps = int((now - self._t_phys) / dt + 1e-9)
        if steps > self._max_steps:
            skipped = steps - self._max_steps
            self.counters.skipped_s += skipped * dt
            self._t_phys += skipped * dt
            steps = self._max_steps
        for _ in range(steps):
            command = control(self.targets, self.state, dt, self.gains)
            self.state = self.plant.step(self.state, command)
        self._t_phys += steps * dt
        self.counters.physics_steps += steps
        out: list[tuple[int, mavlink.MAVLink_message]] = []
        if now >= self._next_logic:
            if self.fast and self.autopilot == "px4":
                rows = self._truth_rows()
                for i, vehicle in enumerate(self.vehicles):
                    said = vehicle.update_row(now, rows, i)  # type: ignore[union-attr]
                    if said:
                        out.extend((i, m) for m in said)
            elif self.fast:
                truth = self._truth_rows().truth
                for i, vehicle in enumerate(self.vehicles):
                    said = vehicle.update(now, truth(i))
                    if said:
                        out.extend((i, m) for m in said)
            else:
                for i, vehicle in enumerate(self.vehicles):
                    out.extend((i, m) for m in vehicle.update(now, self.truth(i)))
            self._next_logic += self._logic_period
            if self._next_logic <= now:
                self._next_logic = now + self._logic_period
        due = self._next_due <= now
        if due.any():
            snap = self._snapshot(now)
            rows, cols = np.nonzero(due)
            if packed:
                out.extend(self._packed_telemetry(snap, due, rows.tolist(), cols.tolist(), now))
            else:
                for i, k in zip(rows.tolist(), cols.tolist(), strict=True):
                    msg = build(STREAM_IDS[k], self.vehicles[i], snap, i, now)
                    if msg is not None:
                        out.append((i, msg))
            # Keep each stream's schedule through short stalls (one message per tick catches
            # up), so the average rate holds; after a long stall, start afresh from now.
            interval = self._interval[rows, cols]
            nxt = self._next_due[rows, cols] + interval
            late = nxt <= now - CATCH_UP_S
            nxt[late] = now + interval[late]
            self._next_due[rows, cols] = nxt
        return out

    def _packed_telemetry(
        self, snap: Snapshot, due: np.ndarray, rows: list[int], cols: list[int], now: float
    ) -> list[tuple[int, Any]]:
        """The due (row, stream) pairs' messages in the same order as ``build`` one by one
        gives them; the fast streams built per stream for all their due rows at once."""
        tick = TickTelemetry(snap, self.vehicles, now)
        built = {}
        for k in _FAST_COLUMNS:
            # a column's due rows, ascending: the order its pairs come in (row-major nonzero)
            due_rows = np.flatnonzero(due[:, k]).tolist()
            if due_rows:
                built[k] = iter(tick.messages(STREAM_IDS[k], due_rows))
        out: list[tuple[int, Any]] = []
        append = out.append
        vehicles = self.vehicles
        for i, k in zip(rows, cols, strict=True):
            it = built.get(k)
            if it is not None:
                msg = next(it)
                if msg is not None:
                    append((i, msg))
                continue
            msg_id = STREAM_IDS[k]
            v = vehicles[i]
            if msg_id in GEO_STREAMS:
                msg = self._geo.message(msg_id, v, snap.time_usec) if v.origin_set(now) else None
            elif msg_id == HEARTBEAT and type(v) is Px4Vehicle:
                msg = self._heartbeat(v, now)
            elif msg_id == EXTENDED_SYS_STATE:
                msg = self._extended_sys_state(v.landed_state(bool(snap.on_ground[i])))
            else:
                msg = build(msg_id, v, snap, i, now)
            if msg is not None:
                append((i, msg))
        return out

    def _heartbeat(self, v: Px4Vehicle, now: float) -> PackedMessage:
        """``v.heartbeat(now)``: its payload depends only on mode, arming and MAV_STATE, so it
        is packed once per such triple."""
        key = (v.nav, v.armed, v.system_status())
        payload = self._payloads.get(key)
        if payload is None:
            payload = self._payloads[key] = payload_of(v.heartbeat(now))
        return PackedMessage(mavlink.MAVLink_heartbeat_message, payload=payload)

    def _extended_sys_state(self, landed: int) -> PackedMessage:
        """EXTENDED_SYS_STATE as ``build`` makes it, packed once per landed state."""
        key = (EXTENDED_SYS_STATE, landed)
        payload = self._payloads.get(key)
        if payload is None:
            payload = self._payloads[key] = payload_of(mavlink.MAVLink_extended_sys_state_message(
                mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
        return PackedMessage(mavlink.MAVLink_extended_sys_state_message, payload=payload)

    def _snapshot(self, now: float) -> Snapshot:
        return snapshot(self.plant, self.state, self.origin, self.boot_s, now, self.ekf_origins)

    # ----------------------------------------------------------------- StreamControl

    def set_message_interval(self, index: int, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops, 0 restores the default, else microseconds."""
        k = _STREAM_INDEX.get(msg_id)
        if k is None or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            interval = math.inf
        elif interval_us == 0:
            interval = float(self._default_interval[k])
        else:
            interval = min(max(interval_us * 1e-6, MIN_INTERVAL_S), MAX_INTERVAL_S)
        self._interval[index, k] = interval
        if math.isfinite(interval):
            self._next_due[index, k] = min(self._next_due[index, k], self._t_phys + interval)
        else:
            self._next_due[index, k] = math.inf
        return True

    def message_interval_us(self, index: int, msg_id: int) -> int | None:
        """Current interval of a streamable message (-1 = off), None if it cannot stream."""
        k = _STREAM_INDEX.get(msg_id)
        if k is None:
            return None
        interval = float(self._interval[index, k])
        return -1 if not math.isfinite(interval) else round(interval * 1e6)

    def build_message(self, index: int, msg_id: int, now: float) -> mavlink.MAVLink_message | None:
        """One message now (MAV_CMD_REQUEST_MESSAGE), or None if not available."""
        return build(msg_id, self.vehicles[index], self._snapshot(now), index, now)

    # ----------------------------------------------------------------- test hooks

    def set_battery(self, i: int, fraction: float) -> None:
        """Set vehicle ``i``'s state of charge (0..1)."""
        self.state = self.plant.with_charge(self.state, i, fraction)

    def set_position_lost(self, i: int, lost: bool) -> None:
        """Make vehicle ``i``'s position estimate (in)valid."""
        self.vehicles[i].set_position_lost(lost)
