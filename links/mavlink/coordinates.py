"""The one place where MAVLink's local NED frame meets the planning frame (world ENU).

MAVLink autopilots report ``LOCAL_POSITION_NED`` (x north, y east, z down, metres, relative to the
vehicle's own EKF origin) and take ``SET_POSITION_TARGET_LOCAL_NED`` set points in the same axes.
The service plans in world ENU (x east, y north, z up). Every axis swap and sign flip in the
MAVLink link goes through this module, so a frame mistake can only live here (and is tested here).

A vehicle's local origin need not be the world origin: :class:`LocalFrame` adds the origin's
world position (ENU, m) to positions. Velocities are not affected by the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LocalFrame", "enu_to_ned", "enu_to_ned_xyz", "ned_to_enu", "ned_to_enu_xyz"]


def ned_to_enu_xyz(north: float, east: float, down: float) -> tuple[float, float, float]:
    """(north, east, down) -> (east, north, up). Same units in and out (m or m/s)."""
    return east, north, -down


def enu_to_ned_xyz(east: float, north: float, up: float) -> tuple[float, float, float]:
    """(east, north, up) -> (north, east, down). Same units in and out (m or m/s)."""
    return north, east, -up


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED vectors -> (..., 3) ENU vectors (a new float array)."""
    v = np.asarray(v_ned, dtype=float)
    return np.stack((v[..., 1], v[..., 0], -v[..., 2]), axis=-1)


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vectors -> (..., 3) NED vectors (a new float array)."""
    v = np.asarray(v_enu, dtype=float)
    return np.stack((v[..., 1], v[..., 0], -v[..., 2]), axis=-1)


@dataclass(frozen=True)
class LocalFrame:
    """A vehicle's local NED frame placed in the world.

    Attributes:
        origin_enu: (3,) m, world ENU position of the vehicle's local NED origin.
    """

    origin_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin_enu, dtype=float).reshape(3)
        if not np.all(np.isfinite(origin)):
            raise ValueError(f"local frame origin must be finite, got {origin}")
        object.__setattr__(self, "origin_enu", origin)

    def position_to_world(self, north: float, east: float, down: float) -> np.ndarray:
        """Local NED position, m -> (3,) world ENU position, m."""
        o = self.origin_enu
        return np.array((o[0] + east, o[1] + north, o[2] - down))

    def velocity_to_world(self, vn: float, ve: float, vd: float) -> np.ndarray:
        """Local NED velocity, m/s -> (3,) world ENU velocity, m/s."""
        return np.array((ve, vn, -vd))

    def velocity_to_local(self, v_enu: np.ndarray) -> tuple[float, float, float]:
        """(3,) world ENU velocity, m/s -> local NED (vn, ve, vd), m/s."""
        return enu_to_ned_xyz(float(v_enu[0]), float(v_enu[1]), float(v_enu[2]))

    def position_to_local(self, p_enu: np.ndarray) -> tuple[float, float, float]:
        """(3,) world ENU position, m -> local NED (north, east, down), m."""
        o = self.origin_enu
        return enu_to_ned_xyz(
            float(p_enu[0]) - o[0], float(p_enu[1]) - o[1], float(p_enu[2]) - o[2]
        )
