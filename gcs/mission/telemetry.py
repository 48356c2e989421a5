"""The mission's ``telemetry_faults:`` section: how telemetry reaches the planner in simulation.

:class:`TelemetryFaults` says what the link does to true positions (noise, dropouts, latency,
outliers, duplicates; :class:`gcs.app.faults.FaultInjector` applies it) and
:class:`TelemetryLink` adds the sample rate and the seed of the fault draws. In the file the
section is flat (``rate_hz``, ``seed`` and the fault fields side by side); :class:`TelemetryLink`
keeps the fault fields under ``faults``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

from pydantic import Field, model_validator

from gcs.mission.sections import Section

__all__ = ["TelemetryFaults", "TelemetryLink"]

# Strict: a boolean or a string is not a number here.
_NonNegative = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
_Probability = Annotated[float, Field(strict=True, ge=0, le=1)]


class TelemetryFaults(Section):
    """Link faults; all zero (the default) is a clean, instant link. Validated on construction.

    Attributes:
        position_sigma_m: Gaussian position noise, per axis, m.
        velocity_sigma_mps: Gaussian noise on reported velocity, per axis, m/s.
        dropout_probability: chance that a sample is never delivered, 0..1.
        latency_s: fixed delivery delay after the stamp, s.
        latency_jitter_s: extra delay, uniform in [0, latency_jitter_s], s (reorders samples
            when it exceeds the sample period).
        outlier_probability: chance that a sample is displaced by ``outlier_magnitude_m``, 0..1.
        outlier_magnitude_m: length of that displacement, in a uniformly random direction, m.
        duplicate_probability: chance that a delivered sample is delivered a second time (same
            stamp and values, its own latency draw), 0..1.
    """

    position_sigma_m: _NonNegative = 0.0
    velocity_sigma_mps: _NonNegative = 0.0
    dropout_probability: _Probability = 0.0
    latency_s: _NonNegative = 0.0
    latency_jitter_s: _NonNegative = 0.0
    outlier_probability: _Probability = 0.0
    outlier_magnitude_m: _NonNegative = 0.0
    duplicate_probability: _Probability = 0.0

    @property
    def clean(self) -> bool:
        """Every fault is zero: samples arrive exact and instantly."""
        return all(getattr(self, name) == 0 for name in type(self).model_fields)


class TelemetryLink(Section):
    """How telemetry reaches the planner in simulation: rate, fault settings and their seed."""

    rate_hz: Annotated[float, Field(strict=True, gt=0, le=1000)] = 50.0  # samples per vehicle
    seed: Annotated[int, Field(strict=True, ge=0)] = 0  # of the fault draws
    faults: TelemetryFaults = TelemetryFaults()

    @model_validator(mode="before")
    @classmethod
    def _nest_faults(cls, data: object) -> object:
        """The file's flat section: every key but ``rate_hz`` and ``seed`` is a fault field."""
        if not isinstance(data, Mapping) or "faults" in data:
            return data
        link = {k: v for k, v in data.items() if k in ("rate_hz", "seed")}
        return {**link, "faults": {k: v for k, v in data.items() if k not in link}}
