"""SET_POSITION_TARGET_LOCAL_NED as PX4's offboard mode (or ArduCopter's GUIDED) reads it,
converted to the world frame.

The type_mask bits say what to *ignore*: bits 0-2 position x/y/z, 3-5 velocity, 6-8
acceleration, 9 "acceleration is force", 10 yaw, 11 yaw rate. Ignored fields become NaN here, so
a later stage never confuses "ignore" with "zero".

Frames. MAV_FRAME_LOCAL_NED positions are in the vehicle's own local frame: NED metres from its
EKF origin (``ekf_origin``, world ENU m), as on real firmware; velocities are NED.
MAV_FRAME_BODY_NED: velocity and acceleration rotated by the current heading; PX4 ignores a
body-frame position. Anything else is rejected (returns None), as PX4 does. With ``here`` (the
vehicle's world ENU position; ArduPilot's reading), MAV_FRAME_LOCAL_OFFSET_NED,
MAV_FRAME_BODY_NED and MAV_FRAME_BODY_OFFSET_NED positions are offsets from the vehicle's current
position (body frames rotated by the heading), as ArduCopter reads them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .coordinates import heading_from_yaw, ned_to_enu, yaw_from_heading

__all__ = ["Setpoint", "parse_local_ned"]

_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_ACC_BITS = (64, 128, 256)
_FORCE_BIT = 512
_YAW_BIT = 1024
_YAW_RATE_BIT = 2048


@dataclass(frozen=True)
class Setpoint:
    """One offboard set point in the world frame (ENU). NaN = not given.

    Attributes:
        position: (3,) m.  velocity: (3,) m/s.  accel: (3,) m/s^2.
        yaw: rad ENU.  yaw_rate: rad/s ENU.  received_s: local time it arrived.
    """

    position: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray
    yaw: float
    yaw_rate: float
    received_s: float

    @property
    def moves(self) -> bool:
        """True if it sets any position, velocity or acceleration component."""
        known = self.__dict__.get("_moves")  # the fast parser knows it already
        if known is not None:
            return bool(known)
        return bool(
            np.isfinite(self.position).any()
            or np.isfinite(self.velocity).any()
            or np.isfinite(self.accel).any()
        )

    @property
    def has_accel(self) -> bool:
        """True if it sets any acceleration component."""
        known = self.__dict__.get("_has_accel")
        return bool(known) if known is not None else bool(np.isfinite(self.accel).any())


def _masked(
    values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]
) -> np.ndarray:
    out = np.array(values, dtype=float)
    for k, bit in enumerate(bits):
        if mask & bit or not math.isfinite(out[k]):
            out[k] = math.nan
    return out


def _rotate_body(v_frd: np.ndarray, yaw_enu: float) -> np.ndarray:
    """Body (forward, right, down) vector -> NED, for a vehicle heading ``yaw_enu``."""
    if not np.isfinite(v_frd[:2]).any():
        return v_frd.copy()
    f, r = np.nan_to_num(v_frd[:2])
    h = float(heading_from_yaw(yaw_enu))
    c, s = math.cos(h), math.sin(h)
    return np.array([c * f - s * r, s * f + c * r, v_frd[2]])


def _masked3(x: float, y: float, z: float, mask: int, bits: tuple[int, int, int]) -> list[float]:
    """``_masked`` in plain floats (the same values)."""
    out = [float(x), float(y), float(z)]
    for k, bit in enumerate(bits):
        if mask & bit or not math.isfinite(out[k]):
            out[k] = math.nan
    return out


_ALL_ACC = sum(_ACC_BITS)


def _local_ned(
    msg: mavlink.MAVLink_set_position_target_local_ned_message,
    mask: int,
    now: float,
    ekf_origin: np.ndarray | None,
) -> Setpoint:
    """MAV_FRAME_LOCAL_NED (the common case) in plain float arithmetic: element for element the
    numpy path's operations (NED -> ENU swaps x/y and negates z, then the origin is added).

    The set point also carries its world-frame position, velocity and acceleration as nine
    plain floats (``_world``), which the vehicle writes to its control row without numpy."""
    isfinite = math.isfinite
    nan = math.nan
    # _masked3 inlined: a masked or non-finite component is NaN.
    # (A sum is finite only if every term is; one that overflows takes the exact path.)
    px, py, pz = float(msg.x), float(msg.y), float(msg.z)
    if mask & 7 or not isfinite(px + py + pz):
        px = nan if mask & 1 or not isfinite(px) else px
        py = nan if mask & 2 or not isfinite(py) else py
        pz = nan if mask & 4 or not isfinite(pz) else pz
    vx, vy, vz = float(msg.vx), float(msg.vy), float(msg.vz)
    if mask & 56 or not isfinite(vx + vy + vz):
        vx = nan if mask & 8 or not isfinite(vx) else vx
        vy = nan if mask & 16 or not isfinite(vy) else vy
        vz = nan if mask & 32 or not isfinite(vz) else vz
    acc_mask = mask | _ALL_ACC if mask & _FORCE_BIT else mask
    if acc_mask & _ALL_ACC == _ALL_ACC:
        ax = ay = az = nan
    else:
        ax, ay, az = _masked3(msg.afx, msg.afy, msg.afz, acc_mask, _ACC_BITS)
    if ekf_origin is None:
        b0 = b1 = b2 = 0.0
    else:
        b0, b1, b2 = np.asarray(ekf_origin, dtype=float).tolist()
    yaw = nan
    if not mask & _YAW_BIT and isfinite(msg.yaw):
        yaw = _yaw_from_heading(float(msg.yaw))
    yaw_rate = nan
    if not mask & _YAW_RATE_BIT and isfinite(msg.yaw_rate):
        yaw_rate = -float(msg.yaw_rate)
    world = (py + b0, px + b1, -pz + b2, vy, vx, -vz, ay, ax, -az)
    has_accel = isfinite(ax) or isfinite(ay) or isfinite(az)
    moves = (has_accel or isfinite(px) or isfinite(py) or isfinite(pz) or isfinite(vx)
             or isfinite(vy) or isfinite(vz))
    # Setpoint's own __init__ sets each field through object.__setattr__ (it is frozen);
    # filling the __dict__ in one go makes the same object, its arrays made when first read.
    sp = _new_setpoint(_FloatSetpoint)
    sp.__dict__.update(yaw=yaw, yaw_rate=yaw_rate, received_s=now, _has_accel=has_accel,
                       _moves=moves, _world=world)
    return sp


_new_setpoint = object.__new__
_ARRAYS = {"position": slice(0, 3), "velocity": slice(3, 6), "accel": slice(6, 9)}


class _FloatSetpoint(Setpoint):
    """A :class:`Setpoint` kept as the nine floats of its world position, velocity and
    acceleration (``_world``); its (3,) arrays are made from them when first read (the vehicle's
    control row is written from the floats, so most set points never need them)."""

    def __getattr__(self, name: str) -> np.ndarray:
        part = _ARRAYS.get(name)
        if part is None or "_world" not in self.__dict__:
            raise AttributeError(name)
        value = self.__dict__[name] = np.array(self.__dict__["_world"][part])
        return value


_HALF_PI = math.pi / 2
_TWO_PI = 2 * math.pi


def _yaw_from_heading(heading: float) -> float:
    """``coordinates.yaw_from_heading`` on a float: the same IEEE operations (float ``%`` and
    numpy's remainder agree: fmod, then the divisor's sign)."""
    return (_HALF_PI - heading + math.pi) % _TWO_PI - math.pi


def parse_local_ned(
    msg: mavlink.MAVLink_set_position_target_local_ned_message,
    yaw_enu: float,
    now: float,
    ekf_origin: np.ndarray | None = None,
    *,
    here: np.ndarray | None = None,
) -> Setpoint | None:
    """The world-frame set point ``msg`` asks for, or None if its frame is not supported.

    ``ekf_origin``: world ENU (m) of the vehicle's local NED origin (default: the world origin).
    ``here``: world ENU (m) of the vehicle now; given, the offset frames are read ArduPilot's way.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame == mavlink.MAV_FRAME_LOCAL_NED and here is None:
        return _local_ned(msg, mask, now, ekf_origin)
    pos = _masked((msg.x, msg.y, msg.z), mask, _POS_BITS)
    vel = _masked((msg.vx, msg.vy, msg.vz), mask, _VEL_BITS)
    # A force set point is not an acceleration this model can follow: ignore it.
    acc_mask = mask | sum(_ACC_BITS) if mask & _FORCE_BIT else mask
    acc = _masked((msg.afx, msg.afy, msg.afz), acc_mask, _ACC_BITS)
    base = np.zeros(3) if ekf_origin is None else np.asarray(ekf_origin, dtype=float)
    body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    if here is not None and (body or frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
        base = np.asarray(here, dtype=float)
        if body:
            pos = _rotate_body(pos, yaw_enu)
            vel = _rotate_body(vel, yaw_enu)
            acc = _rotate_body(acc, yaw_enu)
    elif frame == mavlink.MAV_FRAME_BODY_NED:
        pos = np.full(3, math.nan)
        vel = _rotate_body(vel, yaw_enu)
        acc = _rotate_body(acc, yaw_enu)
    elif frame != mavlink.MAV_FRAME_LOCAL_NED:
        return None
    yaw = math.nan
    if not mask & _YAW_BIT and math.isfinite(msg.yaw):
        yaw = float(yaw_from_heading(msg.yaw))
    yaw_rate = math.nan
    if not mask & _YAW_RATE_BIT and math.isfinite(msg.yaw_rate):
        yaw_rate = -float(msg.yaw_rate)  # NED (clockwise) -> ENU (counter-clockwise)
    return Setpoint(position=ned_to_enu(pos) + base, velocity=ned_to_enu(vel),
                    accel=ned_to_enu(acc), yaw=yaw, yaw_rate=yaw_rate, received_s=now)
