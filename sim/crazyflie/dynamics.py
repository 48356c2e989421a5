"""Eq. (8) for N Crazyflies, with motors that can be off (then the vehicle falls).

Motors on: the paper's closed-loop velocity model (:class:`sim.vehicle_model.VehicleModel`)
follows the velocity command. Motors off: ballistic flight under gravity until the floor, where
the vehicle stops; its model state (acceleration, dead-time queue) is cleared so that it starts
clean when the motors come back. World ENU, m, s. Pure: no clock, no I/O.
"""

from __future__ import annotations

import numpy as np

from sim.vehicle_model import VehicleModel, VehicleState3

__all__ = ["GRAVITY", "SwarmDynamics"]

GRAVITY = 9.81  # m/s^2


class SwarmDynamics:
    """State of N vehicles stepped by a fixed ``dt`` (s)."""

    def __init__(self, positions: np.ndarray, dt: float = 0.005, floor_z: float = 0.0) -> None:
        self.model = VehicleModel(dt, floor_z=floor_z)
        self.dt = dt
        self.floor_z = floor_z
        self.state: VehicleState3 = self.model.initial(positions)

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def position(self) -> np.ndarray:
        return self.state.position

    @property
    def velocity(self) -> np.ndarray:
        return self.state.velocity

    @property
    def accel(self) -> np.ndarray:
        return self.state.accel

    def on_ground(self, tol: float = 1e-3) -> np.ndarray:
        return self.state.position[:, 2] <= self.floor_z + tol

    def step(self, command: np.ndarray, motors: np.ndarray) -> None:
        """Advance by ``dt``: ``command`` (N, 3) m/s ENU for vehicles whose ``motors`` are on."""
        nxt = self.model.step(self.state, command)
        off = ~np.asarray(motors, dtype=bool)
        if off.any():
            p = self.state.position[off]
            v = self.state.velocity[off]
            g = np.array([0.0, 0.0, -GRAVITY])
            p2 = p + v * self.dt + 0.5 * g * self.dt**2
            v2 = v + g * self.dt
            down = p2[:, 2] <= self.floor_z
            p2[down, 2] = self.floor_z
            v2[down] = 0.0  # resting on the floor (friction stops it)
            nxt.position[off] = p2
            nxt.velocity[off] = v2
            nxt.accel[off] = np.where(down[:, None], 0.0, g)
            nxt.pending[:, off] = 0.0
        self.state = nxt
