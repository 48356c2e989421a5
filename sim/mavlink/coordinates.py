"""The one place where the simulator converts between its world frame (ENU) and the wire (NED).

World frame: ENU metres (x east, y north, z up), shared by every vehicle: the mission's frame.
Wire frame: NED (x north, y east, z down), as MAVLink's LOCAL_POSITION_NED and
SET_POSITION_TARGET_LOCAL_NED use it. Because every simulated vehicle reports in the same world
frame, all of them share one local origin, unlike real PX4 vehicles whose EKF origins differ.

Yaw: ENU yaw is counter-clockwise from east; NED heading is clockwise from north.
``heading = pi/2 - yaw``. Yaw rates change sign.

Global positions derive from a fixed geodetic origin (the world ENU origin) with a flat-earth
approximation, good to millimetres over a room or a field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EARTH_RADIUS_M",
    "GeoOrigin",
    "attitude_from_accel",
    "enu_to_ned",
    "heading_from_yaw",
    "ned_to_enu",
    "wrap_pi",
    "yaw_from_heading",
]

EARTH_RADIUS_M = 6_378_137.0
GRAVITY = 9.80665


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(..., 3) ENU -> NED (x north, y east, z down)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """(..., 3) NED -> ENU; the map is its own inverse."""
    return enu_to_ned(v)


def wrap_pi(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def heading_from_yaw(yaw_enu: np.ndarray | float) -> np.ndarray | float:
    """NED heading (rad, clockwise from north, [-pi, pi)) of an ENU yaw."""
    return wrap_pi(math.pi / 2 - np.asarray(yaw_enu))


def yaw_from_heading(heading_ned: np.ndarray | float) -> np.ndarray | float:
    """ENU yaw of a NED heading (the map is its own inverse)."""
    return heading_from_yaw(heading_ned)


def attitude_from_accel(
    accel_enu: np.ndarray, yaw_enu: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, heading (rad, PX4 FRD body relative to NED) of multirotors accelerating.

    A multirotor tilts its thrust along ``a + g`` (specific force); roll and pitch are that tilt
    seen in the heading-aligned frame. ``accel_enu`` is (N, 3) m/s^2, ``yaw_enu`` (N,) rad.
    """
    a = enu_to_ned(accel_enu)
    heading = heading_from_yaw(yaw_enu)
    c, s = np.cos(heading), np.sin(heading)
    forward = c * a[:, 0] + s * a[:, 1]
    right = -s * a[:, 0] + c * a[:, 1]
    up = np.maximum(GRAVITY - a[:, 2], 0.1)  # specific force along -z_ned
    pitch = -np.arctan2(forward, up)
    roll = np.arctan2(right * np.cos(pitch), up)
    return roll, pitch, heading


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the world origin: latitude, longitude (deg), altitude AMSL (m)."""

    lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def to_global(self, position_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) ENU m -> latitude (deg), longitude (deg), altitude AMSL (m), each (N,)."""
        p = np.asarray(position_enu, dtype=float).reshape(-1, 3)
        lat = self.lat_deg + np.degrees(p[:, 1] / EARTH_RADIUS_M)
        lon = self.lon_deg + np.degrees(
            p[:, 0] / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg)))
        )
        return lat, lon, self.alt_m + p[:, 2]

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """One geodetic position -> (3,) ENU m."""
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = (
            math.radians(lon_deg - self.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self.lat_deg))
        )
        return np.array([east, north, alt_m - self.alt_m])
