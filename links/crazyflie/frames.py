"""The Crazyflie world frame and the planning frame (world ENU), converted once, here.

A Crazyflie's estimator works in its own world frame: x forward, y left, z up (right-handed,
z up: ENU-like). With a shared positioning system (Lighthouse, motion capture, the simulator)
that frame is fixed to the room; it is related to ENU by an origin offset and a rotation about z::

    p_enu = R(yaw) p_cf + origin        v_enu = R(yaw) v_cf

With ``yaw = 0`` and a zero origin (the defaults) the two frames are the same, which is how the
simulator reports positions. Pure functions of numpy arrays, metres and m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CrazyflieFrame"]


@dataclass(frozen=True)
class CrazyflieFrame:
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    _r: np.ndarray = field(init=False, repr=False, compare=False)
    _o: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        object.__setattr__(self, "_r", np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
        object.__setattr__(self, "_o", np.asarray(self.origin_enu, dtype=float))

    def position_to_enu(self, p_cf: np.ndarray) -> np.ndarray:
        """(3,) m, Crazyflie frame -> (3,) m, world ENU."""
        return self._r @ np.asarray(p_cf, dtype=float) + self._o

    def position_to_cf(self, p_enu: np.ndarray) -> np.ndarray:
        return self._r.T @ (np.asarray(p_enu, dtype=float) - self._o)

    def velocity_to_enu(self, v_cf: np.ndarray) -> np.ndarray:
        return self._r @ np.asarray(v_cf, dtype=float)

    def velocity_to_cf(self, v_enu: np.ndarray) -> np.ndarray:
        """(3,) m/s world ENU -> (3,) m/s Crazyflie world frame (what the commander takes)."""
        return self._r.T @ np.asarray(v_enu, dtype=float)
