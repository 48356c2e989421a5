"""The safety distances a mission keeps, and what the safety filter assumes of the vehicles.

This is also the mission file's ``safety:`` section (pydantic checks the field constraints when a
mission is loaded; unknown fields, NaN and infinities are refused). Lengths are metres, times
seconds. ``docs/safety.md`` says what the filter guarantees under which assumptions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from pydantic import ConfigDict, Field

__all__ = ["SafetySettings", "VehicleResponse"]

_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]


@dataclass(frozen=True)
class VehicleResponse:
    """How a vehicle answers a velocity set point: Eq. (8) per axis,
    ``tau^2 V'' + 2 xi tau V' + V = K_p u(t - theta)``, with the paper's fitted Crazyflie values.
    """

    __pydantic_config__ = ConfigDict(extra="forbid", allow_inf_nan=False)

    gain: Annotated[float, Field(gt=0, le=2)] = 1.07  # K_p
    tau_s: Annotated[float, Field(gt=0, le=2)] = 0.17  # tau, s
    damping: Annotated[float, Field(gt=0, le=2)] = 0.64  # xi
    dead_time_s: Annotated[float, Field(ge=0, le=1)] = 0.04  # theta, s


@dataclass(frozen=True)
class SafetySettings:
    """The mission file's ``safety:`` section.

    filter: the safety filter after Algorithm 1 (``off`` flies the paper's controller alone).
    min_separation_m: no two vehicles closer than this (centre to centre), m.
    obstacle_margin_m: no vehicle closer than this to an obstacle's surface, m.
    wall_margin_m: no vehicle closer than this to a wall or the ceiling (and, in flight, the
      floor), m.
    position_error_m: the largest error of a believed position the filter allows for (the
      estimator's error after prediction to the step's time), m; added to every distance kept.
    latency_s: the shortest time from a set point's computation to its arrival at the vehicle,
      s (added to the model's dead time).
    latency_jitter_s: how much later than ``latency_s`` a set point may arrive, s (the filter
      models the middle and allows for the rest; docs/safety.md).
    horizon_s: how far ahead the filter checks each vehicle's braking path, s.
    response: the vehicles' velocity response (Eq. (8)).
    """

    __pydantic_config__ = ConfigDict(extra="forbid", allow_inf_nan=False)

    filter: bool = True
    min_separation_m: _Positive = 0.2
    obstacle_margin_m: _NonNegative = 0.1
    wall_margin_m: _NonNegative = 0.1
    position_error_m: Annotated[float, Field(ge=0, le=1)] = 0.01
    latency_s: Annotated[float, Field(ge=0, le=1)] = 0.0
    latency_jitter_s: Annotated[float, Field(ge=0, le=1)] = 0.0
    horizon_s: Annotated[float, Field(gt=0, le=10)] = 1.2
    response: VehicleResponse = VehicleResponse()
