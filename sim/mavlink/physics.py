"""The simulated multirotors as a plant: Eq. (8) dynamics, heading, battery. Pure, vectorized.

:class:`Plant` advances N vehicles by one fixed step with :func:`Plant.step`: velocity set points
go through ``sim.vehicle_model.VehicleModel`` (the paper's Eq. (8), exact discretization, ground
contact at ``floor_z``); heading follows a commanded yaw rate; the battery drains with time and
thrust. Everything is world ENU, metres, seconds. No clock, no I/O: state in, state out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sim.vehicle_model import ModelParams, VehicleModel, VehicleState3

from .coordinates import GRAVITY, wrap_pi

__all__ = ["BatteryParams", "Plant", "PlantCommand", "PlantState", "battery_voltage"]

FALL_SPEED_M_S = 5.0  # velocity "set point" of an unpowered vehicle: it drops to the floor
ON_GROUND_TOL_M = 0.02  # within this of the floor a slow vehicle counts as touching it
ON_GROUND_MAX_VZ = 0.2  # m/s
_GRAVITY_UP = np.array([0.0, 0.0, GRAVITY])  # read only


@dataclass(frozen=True)
class BatteryParams:
    """A lithium pack: ``cells`` in series, ``capacity_ah``; currents in A, resistance in ohm.

    Current draw: avionics always; when armed, ``idle_a`` on the ground and ``hover_a`` times
    (thrust / weight)^1.5 in the air (momentum theory: power ~ thrust^1.5).
    """

    cells: int = 4
    capacity_ah: float = 5.0
    internal_ohm: float = 0.04
    avionics_a: float = 0.4
    idle_a: float = 1.5
    hover_a: float = 14.0


# Open-circuit cell voltage against state of charge (LiPo, typical shape).
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.5, 0.8, 0.95, 1.0])
_OCV = np.array([3.3, 3.5, 3.6, 3.7, 3.8, 3.95, 4.1, 4.2])


def battery_voltage(
    remaining: np.ndarray, current_a: np.ndarray, params: BatteryParams
) -> np.ndarray:
    """Terminal voltage (V) at state of charge ``remaining`` (0..1) drawing ``current_a`` (A)."""
    ocv = np.interp(np.clip(remaining, 0.0, 1.0), _SOC, _OCV) * params.cells
    return np.maximum(ocv - np.asarray(current_a) * params.internal_ohm, 0.0)


@dataclass(frozen=True)
class PlantCommand:
    """What the flight controllers ask of the motors, per vehicle.

    Attributes:
        velocity: (N, 3) m/s ENU velocity set points into Eq. (8).
        yaw_rate: (N,) rad/s ENU (counter-clockwise).
        powered: (N,) bool, motors running (armed). Unpowered vehicles fall to the floor.
    """

    velocity: np.ndarray
    yaw_rate: np.ndarray
    powered: np.ndarray


@dataclass(frozen=True)
class PlantState:
    """N vehicles: Eq. (8) state plus heading and battery.

    Attributes:
        model: positions, velocities, accelerations (ENU) and the dead-time queue.
        prev_accel: (N, 3) m/s^2, acceleration one step earlier (for attitude rates).
        yaw: (N,) rad ENU.  yaw_rate: (N,) rad/s ENU.
        charge_ah: (N,) remaining charge, Ah.  current_a: (N,) present draw, A.
    """

    model: VehicleState3
    prev_accel: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    charge_ah: np.ndarray
    current_a: np.ndarray

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def position(self) -> np.ndarray:
        return self.model.position

    @property
    def velocity(self) -> np.ndarray:
        return self.model.velocity


class Plant:
    """Eq. (8) plus heading and battery, stepped at a fixed ``dt`` (s) for all vehicles at once."""

    def __init__(
        self,
        dt: float,
        *,
        floor_z: float = 0.0,
        model_params: ModelParams | None = None,
        battery: BatteryParams | None = None,
    ) -> None:
        self.model = VehicleModel(dt, params=model_params or ModelParams(), floor_z=floor_z)
        self.dt = self.model.dt
        self.floor_z = floor_z
        self.battery = battery or BatteryParams()

    def initial(
        self,
        positions: np.ndarray,
        yaw: np.ndarray | None = None,
        charge: np.ndarray | float = 1.0,
    ) -> PlantState:
        """Vehicles at rest at ``positions`` ((N, 3) m ENU, lifted to the floor), charge 0..1."""
        pos = np.array(positions, dtype=float).reshape(-1, 3)
        pos[:, 2] = np.maximum(pos[:, 2], self.floor_z)
        n = pos.shape[0]
        model = self.model.initial(pos)
        yaw0 = np.zeros(n) if yaw is None else np.asarray(yaw, dtype=float).reshape(n)
        charge_ah = np.clip(np.broadcast_to(charge, (n,)), 0.0, 1.0) * self.battery.capacity_ah
        return PlantState(
            model=model,
            prev_accel=np.zeros((n, 3)),
            yaw=yaw0.copy(),
            yaw_rate=np.zeros(n),
            charge_ah=charge_ah.astype(float),
            current_a=np.full(n, self.battery.avionics_a),
        )

    def on_ground(self, state: PlantState) -> np.ndarray:
        """(N,) bool: touching the floor and not moving up or down fast."""
        return self.touching(state.model.position[:, 2], state.model.velocity[:, 2])

    def touching(self, z: np.ndarray | float, vz: np.ndarray | float) -> np.ndarray | bool:
        """Ground contact for heights ``z`` (m ENU) and vertical speeds ``vz`` (m/s)."""
        return (z <= self.floor_z + ON_GROUND_TOL_M) & (np.abs(vz) < ON_GROUND_MAX_VZ)

    def step(self, state: PlantState, command: PlantCommand) -> PlantState:
        """Advance every vehicle by ``dt`` under ``command``. Pure: returns a new state."""
        powered = np.asarray(command.powered, dtype=bool)
        vel_cmd = np.where(powered[:, None], command.velocity, 0.0)
        # An unpowered vehicle is not controlled: it drops (vertical set point far below zero).
        vel_cmd[:, 2] = np.where(powered, vel_cmd[:, 2], -FALL_SPEED_M_S)
        model = self.model.step(state.model, vel_cmd)
        yaw_rate = np.where(powered, np.nan_to_num(command.yaw_rate), 0.0)
        yaw = wrap_pi(state.yaw + yaw_rate * self.dt)
        current = self._current(model, powered)
        charge = np.maximum(state.charge_ah - current * self.dt / 3600.0, 0.0)
        return PlantState(
            model=model,
            prev_accel=state.model.accel,
            yaw=np.asarray(yaw, dtype=float),
            yaw_rate=yaw_rate,
            charge_ah=charge,
            current_a=current,
        )

    def _current(self, model: VehicleState3, powered: np.ndarray) -> np.ndarray:
        b = self.battery
        f = model.accel + _GRAVITY_UP
        thrust = np.sqrt(np.add.reduce(f * f, axis=1)) / GRAVITY  # np.linalg.norm's own ops
        airborne = model.position[:, 2] > self.floor_z + ON_GROUND_TOL_M
        flying = b.hover_a * np.power(np.maximum(thrust, 0.0), 1.5)
        motors = np.where(airborne, flying, b.idle_a)
        return b.avionics_a + np.where(powered, motors, 0.0)

    def remaining(self, state: PlantState) -> np.ndarray:
        """(N,) state of charge, 0..1."""
        return state.charge_ah / self.battery.capacity_ah

    def voltage(self, state: PlantState) -> np.ndarray:
        """(N,) battery terminal voltage, V."""
        return battery_voltage(self.remaining(state), state.current_a, self.battery)

    def with_charge(self, state: PlantState, index: int, fraction: float) -> PlantState:
        """``state`` with vehicle ``index``'s battery set to ``fraction`` (0..1) of capacity."""
        charge = state.charge_ah.copy()
        charge[index] = float(np.clip(fraction, 0.0, 1.0)) * self.battery.capacity_ah
        return replace(state, charge_ah=charge)
