"""The paper's closed-loop vehicle model, Eq. (8), vectorized over N vehicles.

Per axis (x, y, z of the world ENU frame), the vehicle's velocity ``V`` answers a velocity set
point ``u`` as a second-order system with dead time::

    tau^2 V'' + 2 xi tau V' + V = K_p u(t - theta)            Eq. (8)

with the fitted Crazyflie parameters ``K_p = 1.07``, ``tau = 0.17 s``, ``xi = 0.64``,
``theta = 0.04 s``. Position is the integral of ``V``.

The model is discretized exactly (zero-order hold on ``u``) for one fixed step ``dt``, so a step is
one small matrix product; the dead time is a ring of ``round(theta / dt)`` past commands.
Everything is pure: :func:`step` takes a state and returns a new one; no clocks, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import expm

__all__ = ["ModelParams", "VehicleModel", "VehicleState3"]


@dataclass(frozen=True)
class ModelParams:
    """Eq. (8) parameters (paper Section IV.A)."""

    gain: float = 1.07  # K_p, dimensionless
    tau_s: float = 0.17  # tau, s
    damping: float = 0.64  # xi, dimensionless
    dead_time_s: float = 0.04  # theta, s


@dataclass(frozen=True)
class VehicleState3:
    """State of N simulated vehicles.

    Attributes:
        position: (N, 3) m, world ENU.
        velocity: (N, 3) m/s, world ENU.
        accel: (N, 3) m/s^2, world ENU (dV/dt of Eq. (8)).
        pending: (D, N, 3) m/s, the last D velocity commands, oldest first (the dead time).
    """

    position: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray
    pending: np.ndarray

    @property
    def n(self) -> int:
        return int(self.position.shape[0])


@dataclass(frozen=True)
class VehicleModel:
    """Exact discretization of Eq. (8) for a fixed step ``dt`` (s).

    ``floor_z`` (m, ENU) is ground contact: a vehicle never goes below it and its downward velocity
    is cancelled there. ``None`` disables it (free space).
    """

    dt: float
    params: ModelParams = ModelParams()
    floor_z: float | None = 0.0
    _ad: np.ndarray = field(init=False, repr=False, compare=False)
    _bd: np.ndarray = field(init=False, repr=False, compare=False)
    _delay: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt!r}")
        p = self.params
        tau2 = p.tau_s**2
        # Continuous system on [pos, vel, acc] for one axis, input u.
        a = np.array(
            [
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.0, -1.0 / tau2, -2.0 * p.damping * p.tau_s / tau2],
            ]
        )
        b = np.array([0.0, 0.0, p.gain / tau2])
        # Van Loan: expm of the augmented matrix gives Ad and the ZOH input matrix Bd together.
        aug = np.zeros((4, 4))
        aug[:3, :3] = a
        aug[:3, 3] = b
        e = expm(aug * self.dt)
        object.__setattr__(self, "_ad", e[:3, :3].copy())
        object.__setattr__(self, "_bd", e[:3, 3].copy())
        object.__setattr__(self, "_delay", max(0, round(p.dead_time_s / self.dt)))

    @property
    def delay_steps(self) -> int:
        return self._delay

    def initial(self, positions: np.ndarray) -> VehicleState3:
        """Vehicles at rest at ``positions`` ((N, 3) m, ENU), no command pending."""
        pos = np.array(positions, dtype=float).reshape(-1, 3)
        n = pos.shape[0]
        zeros = np.zeros((n, 3))
        return VehicleState3(pos, zeros.copy(), zeros.copy(), np.zeros((self._delay, n, 3)))

    def step(self, state: VehicleState3, command: np.ndarray) -> VehicleState3:
        """Advance every vehicle by ``dt`` under velocity set points ``command`` ((N, 3) m/s, ENU).

        Non-finite commands are treated as zero (a vehicle holds), never propagated.
        """
        u = np.asarray(command, dtype=float).reshape(state.position.shape)
        u = np.where(np.isfinite(u), u, 0.0)
        if self._delay:
            applied = state.pending[0]
            pending = np.concatenate([state.pending[1:], u[None]], axis=0)
        else:
            applied = u
            pending = state.pending
        ad, bd = self._ad, self._bd
        p, v, acc = state.position, state.velocity, state.accel
        p2 = ad[0, 0] * p + ad[0, 1] * v + ad[0, 2] * acc + bd[0] * applied
        v2 = ad[1, 0] * p + ad[1, 1] * v + ad[1, 2] * acc + bd[1] * applied
        a2 = ad[2, 0] * p + ad[2, 1] * v + ad[2, 2] * acc + bd[2] * applied
        if self.floor_z is not None:
            below = p2[:, 2] <= self.floor_z
            if below.any():
                p2[below, 2] = self.floor_z
                v2[below, 2] = np.maximum(v2[below, 2], 0.0)
                a2[below, 2] = np.maximum(a2[below, 2], 0.0)
        return VehicleState3(p2, v2, a2, pending)

    def advance(
        self, state: VehicleState3, command: np.ndarray, steps: int
    ) -> tuple[VehicleState3, np.ndarray]:
        """``steps`` calls of :meth:`step` under one held command, in one call.

        Returns the final state and the positions and velocities after each step,
        (steps, 2, N, 3): ``trace[:, 0]`` positions (m), ``trace[:, 1]`` velocities (m/s). The same
        arithmetic as :meth:`step`, with the per-call overhead paid once (the fast-time
        simulator's inner loop).
        """
        u = np.asarray(command, dtype=float).reshape(state.position.shape)
        u = np.where(np.isfinite(u), u, 0.0)
        n = state.n
        x = np.stack([state.position, state.velocity, state.accel]).reshape(3, n * 3)
        d = self._delay
        queue = np.concatenate([state.pending, np.broadcast_to(u, (steps, n, 3))], axis=0)
        trace = np.empty((steps, 2, n, 3))
        ad, bd = self._ad, self._bd[:, None]
        floor = self.floor_z
        for k in range(steps):
            x = ad @ x + bd * queue[k].reshape(1, -1)
            if floor is not None:
                z = x[0, 2::3]
                below = z <= floor
                if below.any():
                    z[below] = floor
                    vz, az = x[1, 2::3], x[2, 2::3]
                    vz[below] = np.maximum(vz[below], 0.0)
                    az[below] = np.maximum(az[below], 0.0)
            trace[k] = x[:2].reshape(2, n, 3)
        x = x.reshape(3, n, 3)
        pending = queue[steps:steps + d].copy() if d else state.pending
        return VehicleState3(x[0].copy(), x[1].copy(), x[2].copy(), pending), trace

    def remove(self, state: VehicleState3, keep: np.ndarray) -> VehicleState3:
        """The state restricted to the vehicles selected by boolean mask or index array ``keep``."""
        return replace(
            state,
            position=state.position[keep],
            velocity=state.velocity[keep],
            accel=state.accel[keep],
            pending=state.pending[:, keep],
        )


def noisy_positions(
    positions: np.ndarray, sigma_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Positions with isotropic Gaussian noise of ``sigma_m`` metres (deterministic for ``rng``)."""
    if sigma_m <= 0:
        return np.array(positions, dtype=float)
    return positions + rng.normal(0.0, sigma_m, size=np.shape(positions))
