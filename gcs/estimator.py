"""Per-vehicle Kalman tracking between telemetry and the planner (issue 5).

Positions reach the planner late, noisy, sometimes twice and sometimes not at all. A track per
vehicle filters them with a linear Kalman filter (``filterpy.kalman.KalmanFilter``) on a
kinematic model in the planning frame (world ENU, m, m/s, s):

- state ``[x y z vx vy vz]`` (constant velocity, the default; ``[... ax ay az]`` for constant
  acceleration), process noise from a continuous white-noise acceleration (or jerk) model of
  spectral density ``q`` (``Q_continuous_white_noise``, Bar-Shalom 6.2.2), dt from the samples'
  own stamps (the vehicle's clock, never the arrival time);
- measurement: position, plus velocity when the vehicle reports it;
- samples rejected without touching the state (x, P, last stamp, clock map): non-finite or
  malformed, duplicate stamp, older than the last accepted one (out of order, or stale beyond a
  tolerance), arriving too late (older than ``max_age_s``), stamped in the future (a corrupt stamp
  must not lock the stream out), and outliers: normalized innovation squared above the
  chi-square quantile of ``gate_probability``. After ``max_consecutive_rejections`` outliers in a
  row the track re-initializes on the newest sample, so a vehicle that genuinely moved (a jump of
  its position source) is re-acquired;
- a track silent longer than ``timeout_s`` ends; ended tracks reject every sample
  (the supervisor treats the vehicle as lost and may :meth:`SwarmEstimator.forget` it);
- prediction to the planner's step time, on the caller's clock, plus the vehicle's dead time and
  an optional lead, without changing the filter.

Everything is pure: times are passed in by the caller, nothing reads a clock. This module holds
the settings, the shared model maths, the filterpy reference track (:class:`VehicleTrack`) and the
swarm front end (:class:`SwarmEstimator`); :mod:`gcs.estimator_batch` is the vectorized backend
that applies exactly the same rules to (N, 6) states.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from gcs.estimator_model import (
    FilterModel,
    Rejection,
    TrackState,
    TrackSummary,
    UpdateResult,
    as_vec3,
    as_time,
)
from gcs.estimator_settings import EstimatorSettings
from links.base import VehicleTelemetry

__all__ = [
    "Estimate",
    "EstimatorSettings",
    "Rejection",
    "SwarmEstimator",
    "SwarmPrediction",
    "TrackState",
    "TrackSummary",
    "UpdateResult",
    "VehicleTrack",
]
