"""Options of a Crazyflie link, parsed once into a frozen, typed object.

Every option has a default; unknown names and wrong types raise :class:`ValueError` naming the
option and what was expected. Units are in the names (``_s``, ``_ms``, ``_mps``, ``_m``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

__all__ = ["CrazyflieLinkOptions"]


@dataclass(frozen=True)
class CrazyflieLinkOptions:
    """Attributes:
    log_period_ms: telemetry log block period (10..2550 ms, multiple of 10; 20 = 50 Hz).
    keepalive_s: the keep-alive re-sends a set point when none went out for this long
        (at most 0.2 s, which keeps the firmware's 0.5 s watchdog far away).
    setpoint_hold_s: how long the keep-alive repeats the planner's last set point; after that it
        sends zero velocity (hover) until the planner speaks again.
    loss_timeout_s: no packet for this long -> ``VEHICLE_LOST``.
    connect_timeout_s: connection (TOC and parameter download) and log block start.
    command_timeout_s: wait for one answer to a command before re-sending it.
    command_retries: sends of a command before giving up on its answer.
    takeoff_velocity_mps / land_velocity_mps: mean vertical speed of high-level take-off and
        landing (duration = height / speed, at least ``min_maneuver_s``).
    min_maneuver_s: shortest take-off, landing or hold manoeuvre.
    settle_timeout_s: extra time after a manoeuvre's planned duration to reach its end state.
    position_tolerance_m: how close to the target altitude a take-off must get.
    max_speed_mps: velocity set points are scaled down to this norm.
    origin_enu: the Crazyflie world frame's origin in the planning frame (m, ENU).
    frame_yaw_deg: rotation of the Crazyflie world frame about z relative to ENU (deg,
        counter-clockwise; 0 = its x axis points east).
    toc_cache_dir: directory where cflib caches TOCs (faster reconnects); None = no cache.
    """

    log_period_ms: int = 20
    keepalive_s: float = 0.1
    setpoint_hold_s: float = 0.5
    loss_timeout_s: float = 1.0
    connect_timeout_s: float = 10.0
    command_timeout_s: float = 0.3
    command_retries: int = 3
    takeoff_velocity_mps: float = 0.5
    land_velocity_mps: float = 0.5
    min_maneuver_s: float = 1.0
    settle_timeout_s: float = 5.0
    position_tolerance_m: float = 0.05
    max_speed_mps: float = 3.0
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_yaw_deg: float = 0.0
    toc_cache_dir: str | None = None

    def __post_init__(self) -> None:
        if not (10 <= self.log_period_ms <= 2550 and self.log_period_ms % 10 == 0):
            raise ValueError(
                f"option log_period_ms: expected a multiple of 10 in 10..2550, "
                f"got {self.log_period_ms}"
            )
        if not 0 < self.keepalive_s <= 0.2:
            raise ValueError(f"option keepalive_s: expected 0 < s <= 0.2, got {self.keepalive_s}")
        for name in ("setpoint_hold_s", "loss_timeout_s", "connect_timeout_s",
                     "command_timeout_s", "takeoff_velocity_mps", "land_velocity_mps",
                     "min_maneuver_s", "settle_timeout_s", "position_tolerance_m",
                     "max_speed_mps"):
            v = getattr(self, name)
            if not (v > 0):
                raise ValueError(f"option {name}: expected a positive number, got {v!r}")
        if self.command_retries < 1:
            raise ValueError(f"option command_retries: expected >= 1, got {self.command_retries}")
        if len(self.origin_enu) != 3 or not all(math.isfinite(x) for x in self.origin_enu):
            raise ValueError(f"option origin_enu: expected 3 finite metres, got {self.origin_enu}")

    @classmethod
    def from_options(cls, options: Mapping[str, object]) -> CrazyflieLinkOptions:
        """Build from loose keyword options (registry factory), checking names and types."""
        known = {f.name: f for f in fields(cls)}
        kwargs: dict[str, object] = {}
        for key, value in options.items():
            if key not in known:
                raise ValueError(
                    f"unknown Crazyflie link option {key!r} (known: {', '.join(sorted(known))})"
                )
            default = known[key].default
            try:
                if key == "origin_enu":
                    kwargs[key] = tuple(float(x) for x in value)  # type: ignore[union-attr]
                elif key == "toc_cache_dir":
                    kwargs[key] = None if value is None else str(value)
                elif isinstance(default, bool):
                    kwargs[key] = bool(value)
                elif isinstance(default, int):
                    if isinstance(value, float) and not value.is_integer():
                        raise ValueError
                    kwargs[key] = int(value)  # type: ignore[call-overload]
                else:
                    kwargs[key] = float(value)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ValueError(
                    f"option {key}: expected {type(default).__name__}, got {value!r}"
                ) from None
        return cls(**kwargs)  # type: ignore[arg-type]
