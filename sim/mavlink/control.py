"""A multicopter position/velocity controller for N vehicles at once, in the style of PX4's.

Each vehicle's flight logic (its commander/navigator, :mod:`sim.mavlink.vehicle`) writes a row of
:class:`ControlTargets`: per axis either a position to hold (with optional velocity feed-forward)
or a velocity to fly, plus a heading or yaw rate, speed limits and whether motors run.
:func:`control` turns all rows into velocity set points for the plant in one vectorized pass,
every physics step. Takeoff and landing are just targets here (climb to a height at the takeoff
speed, descend at the landing speed), so they go through the same Eq. (8) model.

World ENU, metres, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .coordinates import wrap_pi
from .physics import PlantCommand, PlantState

__all__ = ["ROW_WIDTH", "ControlGains", "ControlTargets", "control", "num"]


@dataclass(frozen=True)
class ControlGains:
    """Heading P gain (1/s). Position gains are per vehicle (MPC_XY_P, MPC_Z_P) in the targets."""

    yaw: float = 2.0


# Columns of ControlTargets' float table (one row per vehicle), so a row is rewritten in one go.
_POS, _VEL, _ACC = slice(0, 3), slice(3, 6), slice(6, 9)
_YAW, _YAW_RATE, _MAX_XY, _MAX_UP, _MAX_DOWN, _MAX_YAW_RATE, _GAIN_XY, _GAIN_Z = range(9, 17)
ROW_WIDTH = 17
_GAINS = [_GAIN_XY, _GAIN_XY, _GAIN_Z]
_BIG = float(np.finfo(float).max)


def num(x: float) -> float:
    """``np.nan_to_num`` of one float: NaN -> 0, +-inf -> +-the largest float."""
    if math.isfinite(x):
        return x
    return 0.0 if x != x else math.copysign(_BIG, x)


@dataclass
class ControlTargets:
    """Set points of N vehicles (mutable rows; one writer per row: that vehicle's logic).

    Attributes:
        position: (N, 3) m ENU; NaN on an axis means "no position on this axis".
        velocity: (N, 3) m/s ENU; the velocity to fly, or feed-forward where a position is set.
        accel: (N, 3) m/s^2 ENU; where finite, integrated into ``velocity`` each step.
        yaw: (N,) rad ENU heading to hold; NaN means "use yaw_rate".
        yaw_rate: (N,) rad/s ENU.
        max_xy, max_up, max_down: (N,) m/s speed limits (horizontal norm, climb, descent).
        max_yaw_rate: (N,) rad/s.
        gain_xy, gain_z: (N,) 1/s position gains.
        powered: (N,) bool, motors running.

    The float attributes are column views of one (N, 17) table, so :meth:`write_row` replaces
    a vehicle's row in one assignment. ``fast`` (default True) tells the vehicles they may use
    it (plain-float rows); False keeps :meth:`set_row`'s numpy path everywhere (benchmarks and
    tests compare the two).
    """

    n: int
    fast: bool = True
    position: np.ndarray = field(init=False)
    velocity: np.ndarray = field(init=False)
    accel: np.ndarray = field(init=False)
    yaw: np.ndarray = field(init=False)
    yaw_rate: np.ndarray = field(init=False)
    max_xy: np.ndarray = field(init=False)
    max_up: np.ndarray = field(init=False)
    max_down: np.ndarray = field(init=False)
    max_yaw_rate: np.ndarray = field(init=False)
    gain_xy: np.ndarray = field(init=False)
    gain_z: np.ndarray = field(init=False)
    powered: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        t = self._table = np.empty((n, ROW_WIDTH))
        t[:, _POS] = np.nan
        t[:, _VEL] = 0.0
        t[:, _ACC] = np.nan
        t[:, _YAW] = np.nan
        t[:, _YAW_RATE] = 0.0
        t[:, _MAX_XY] = 12.0
        t[:, _MAX_UP] = 3.0
        t[:, _MAX_DOWN] = 1.5
        t[:, _MAX_YAW_RATE] = math.radians(45.0)
        t[:, _GAIN_XY] = 0.95
        t[:, _GAIN_Z] = 1.0
        self.position, self.velocity, self.accel = t[:, _POS], t[:, _VEL], t[:, _ACC]
        self.yaw, self.yaw_rate = t[:, _YAW], t[:, _YAW_RATE]
        self.max_xy, self.max_up, self.max_down = t[:, _MAX_XY], t[:, _MAX_UP], t[:, _MAX_DOWN]
        self.max_yaw_rate = t[:, _MAX_YAW_RATE]
        self.gain_xy, self.gain_z = t[:, _GAIN_XY], t[:, _GAIN_Z]
        self.powered = np.zeros(n, dtype=bool)

    def write_row(self, i: int, row: tuple[float, ...], powered: bool) -> None:
        """Replace vehicle ``i``'s set points with ``row``: position (3), velocity (3, finite),
        accel (3), yaw, yaw rate (finite), max_xy, max_up, max_down, max_yaw_rate, gain_xy,
        gain_z, as :meth:`set_row` stores them."""
        self._table[i] = row
        self.powered[i] = powered

    def set_row(
        self,
        i: int,
        *,
        position: np.ndarray | None = None,
        velocity: np.ndarray | None = None,
        accel: np.ndarray | None = None,
        yaw: float = math.nan,
        yaw_rate: float = 0.0,
        max_xy: float,
        max_up: float,
        max_down: float,
        max_yaw_rate: float,
        powered: bool,
        gain_xy: float = 0.95,
        gain_z: float = 1.0,
    ) -> None:
        """Replace vehicle ``i``'s set points; omitted vectors mean none (NaN / zero)."""
        self.position[i] = np.nan if position is None else position
        if velocity is None:
            self.velocity[i] = 0.0
        else:  # nan_to_num, which costs more than the check, only where it changes something
            vel = np.asarray(velocity)
            self.velocity[i] = vel if np.isfinite(vel).all() else np.nan_to_num(vel)
        self.accel[i] = np.nan if accel is None else accel
        self.yaw[i] = yaw
        self.yaw_rate[i] = yaw_rate if math.isfinite(yaw_rate) else 0.0
        self.max_xy[i] = max_xy
        self.max_up[i] = max_up
        self.max_down[i] = max_down
        self.max_yaw_rate[i] = max_yaw_rate
        self.gain_xy[i] = gain_xy
        self.gain_z[i] = gain_z
        self.powered[i] = powered


def control(
    targets: ControlTargets, state: PlantState, dt: float, gains: ControlGains | None = None
) -> PlantCommand:
    """Velocity and yaw-rate set points for every vehicle from its targets (vectorized).

    Per axis: ``v = v_ff + K (p_target - p)`` where a position is set, else ``v = v_target``;
    then the horizontal norm is limited to ``max_xy`` and the vertical part to
    ``[-max_down, max_up]``. Acceleration targets are integrated into the velocity target
    (the only state this function keeps, and it keeps it in ``targets``).
    """
    g = gains or ControlGains()
    acc_set = np.isfinite(targets.accel)
    if acc_set.any():
        targets.velocity[acc_set] += targets.accel[acc_set] * dt
    pos_set = np.isfinite(targets.position)
    gain = targets._table[:, _GAINS]  # gain_xy, gain_xy, gain_z (a copy, as np.stack made)
    error = np.where(pos_set, targets.position - state.position, 0.0)
    vel = targets.velocity + gain * error
    # Limit horizontal speed by norm, vertical by direction.
    xy = vel[:, :2]
    speed = np.sqrt(np.add.reduce(xy * xy, axis=1))  # np.linalg.norm(xy, axis=1)'s own ops
    scale = np.where(speed > targets.max_xy, targets.max_xy / np.maximum(speed, 1e-9), 1.0)
    vel[:, :2] = xy * scale[:, None]
    vel[:, 2] = np.clip(vel[:, 2], -targets.max_down, targets.max_up)
    yaw_set = np.isfinite(targets.yaw)
    # (where the heading is not finite the error is discarded: no nan_to_num needed)
    yaw_err = np.where(yaw_set, wrap_pi(np.where(yaw_set, targets.yaw, 0.0) - state.yaw), 0.0)
    yaw_rate = np.where(yaw_set, g.yaw * yaw_err, targets.yaw_rate)
    yaw_rate = np.clip(yaw_rate, -targets.max_yaw_rate, targets.max_yaw_rate)
    return PlantCommand(velocity=vel, yaw_rate=yaw_rate, powered=targets.powered.copy())
