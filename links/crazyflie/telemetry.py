"""Telemetry of a Crazyflie: the log block we ask for, and its decoding to ``VehicleTelemetry``.

A log block carries at most 26 bytes, so one block at the telemetry rate holds position as
floats (12 bytes) and velocity and battery voltage as half floats (FP16: 1 mm/s resolution at
1 m/s, 2 mV at 4 V; the firmware converts), plus battery level, power state and the supervisor
bitfield: 24 bytes. Variables a firmware does not have are left out (only position is required).

``supervisor.info`` bits: 1 armed, 3 can fly, 4 is flying, 5 tumbled. ``pm.state``: 0 on battery,
1 charging, 2 charged, 3 low power, 4 shutdown.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from links.base import LandedState, VehicleTelemetry
from links.crazyflie.frames import CrazyflieFrame

__all__ = [
    "STATE_BLOCK",
    "RateQuality",
    "StampUnwrapper",
    "SupervisorInfo",
    "decode_state",
    "state_block_variables",
]

# (name, fetch as, required)
STATE_BLOCK: tuple[tuple[str, str, bool], ...] = (
    ("stateEstimate.x", "float", True),
    ("stateEstimate.y", "float", True),
    ("stateEstimate.z", "float", True),
    ("stateEstimate.vx", "FP16", False),
    ("stateEstimate.vy", "FP16", False),
    ("stateEstimate.vz", "FP16", False),
    ("pm.vbat", "FP16", False),
    ("pm.batteryLevel", "uint8_t", False),
    ("supervisor.info", "uint16_t", False),
    ("pm.state", "int8_t", False),
)


def state_block_variables(available: Iterable[str]) -> list[tuple[str, str]]:
    """The telemetry variables the vehicle has; ``KeyError`` naming a missing required one."""
    have = set(available)
    chosen = []
    for name, fetch, required in STATE_BLOCK:
        if name in have:
            chosen.append((name, fetch))
        elif required:
            raise KeyError(f"log variable {name} not in the vehicle's TOC")
    return chosen


@dataclass(frozen=True)
class SupervisorInfo:
    bits: int

    @property
    def armed(self) -> bool:
        return bool(self.bits & 0x02)

    @property
    def can_fly(self) -> bool:
        return bool(self.bits & 0x08)

    @property
    def flying(self) -> bool:
        return bool(self.bits & 0x10)

    @property
    def tumbled(self) -> bool:
        return bool(self.bits & 0x20)


class StampUnwrapper:
    """Log timestamps are 24-bit milliseconds since boot; this unwraps them to seconds."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._offset = 0

    def __call__(self, raw_ms: int) -> float:
        raw = int(raw_ms) & 0xFFFFFF
        if self._last is not None and raw < self._last - (1 << 23):
            self._offset += 1 << 24
        self._last = raw
        return (raw + self._offset) / 1000.0


class RateQuality:
    """Share of the expected log packets received in the last ``window_s`` seconds, 0..1."""

    def __init__(self, expected_hz: float, window_s: float = 1.0) -> None:
        self.expected_hz = expected_hz
        self.window_s = window_s
        self._times: collections.deque[float] = collections.deque(
            maxlen=max(4, int(expected_hz * window_s * 2))
        )
        self._start: float | None = None

    def note(self, t: float) -> None:
        if self._start is None:
            self._start = t
        self._times.append(t)

    def quality(self, now: float) -> float:
        if self._start is None:
            return 0.0
        span = min(self.window_s, max(now - self._start, 1.0 / self.expected_hz))
        recent = sum(1 for t in self._times if now - t <= span)
        return float(min(1.0, recent / (span * self.expected_hz)))


def decode_state(
    vehicle_id: str, frame: CrazyflieFrame, stamp_s: float, received_s: float,
    data: dict[str, float], mode: str, link_quality: float, ground_z_cf: float,
) -> VehicleTelemetry:
    """One log sample (cflib's dict of ``group.name`` -> value) as a planning-frame snapshot.

    ``mode`` is the link's own flight mode (``IDLE``, ``TAKEOFF``, ``HIGH_LEVEL``, ``VELOCITY``,
    ``HOLD``, ``LANDING``, ``EMERGENCY``); ``ground_z_cf`` the take-off altitude, m.
    """
    p_cf = np.array([data["stateEstimate.x"], data["stateEstimate.y"], data["stateEstimate.z"]])
    velocity = None
    if "stateEstimate.vx" in data:
        v_cf = np.array([data["stateEstimate.vx"], data["stateEstimate.vy"],
                         data["stateEstimate.vz"]])
        velocity = frame.velocity_to_enu(v_cf)
    info = SupervisorInfo(int(data["supervisor.info"])) if "supervisor.info" in data else None
    flying = info.flying if info is not None else bool(p_cf[2] > ground_z_cf + 0.05)
    if mode == "TAKEOFF":
        landed = LandedState.TAKING_OFF
    elif mode == "LANDING":
        landed = LandedState.LANDING
    elif flying:
        landed = LandedState.IN_AIR
    else:
        landed = LandedState.ON_GROUND
    level = data.get("pm.batteryLevel")
    return VehicleTelemetry(
        vehicle_id=vehicle_id,
        stamp_s=stamp_s,
        received_s=received_s,
        position=frame.position_to_enu(p_cf),
        velocity=velocity,
        battery_v=data.get("pm.vbat"),
        battery_remaining=None if level is None else float(np.clip(level / 100.0, 0.0, 1.0)),
        armed=info.armed if info is not None else True,
        mode=mode,
        landed=landed,
        link_quality=link_quality,
        autopilot="crazyflie",
    )
