"""A one-cell LiPo good enough for telemetry: charge drains with time, faster with motors on.

Open-circuit voltage is linear in the state of charge, from ``v_empty`` to ``v_full``; under load
the voltage sags by ``sag_v``. Vectorized over N vehicles, pure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Battery", "BatteryParams"]


@dataclass(frozen=True)
class BatteryParams:
    v_full: float = 4.2  # V
    v_empty: float = 3.0  # V
    sag_v: float = 0.25  # V drop with motors on
    flight_time_s: float = 420.0  # full to empty with motors on
    idle_factor: float = 0.02  # drain on the ground, as a share of the flight drain


class Battery:
    """State of charge of N batteries, 0..1."""

    def __init__(self, n: int, soc: float | np.ndarray = 1.0, params: BatteryParams | None = None):
        self.params = params or BatteryParams()
        self.soc = np.clip(np.broadcast_to(np.asarray(soc, dtype=float), (n,)).copy(), 0.0, 1.0)

    def step(self, dt: float, motors: np.ndarray) -> None:
        p = self.params
        rate = np.where(motors, 1.0, p.idle_factor) / p.flight_time_s
        self.soc = np.maximum(self.soc - rate * dt, 0.0)

    def voltage(self, motors: np.ndarray) -> np.ndarray:
        """(N,) V."""
        p = self.params
        return p.v_empty + (p.v_full - p.v_empty) * self.soc - np.where(motors, p.sag_v, 0.0)

    def empty(self) -> np.ndarray:
        return self.soc <= 0.0
