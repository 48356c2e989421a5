"""Per-vehicle Kalman tracking between telemetry and the planner: the estimation package.

Telemetry samples (:class:`links.base.VehicleTelemetry`, world ENU, m, m/s, s) go in; the whole
swarm predicted to the planner's time comes out. :class:`SwarmEstimator` is the front end,
:class:`VehicleTrack` the filterpy reference backend and :class:`BatchTracks` the vectorized
one; :class:`EstimatorSettings` is the mission's ``estimator:`` section. Import from here; the
modules behind it are :mod:`~gcs.estimation.swarm`, :mod:`~gcs.estimation.batch`,
:mod:`~gcs.estimation.model` (the model maths both backends share) and
:mod:`~gcs.estimation.settings` (settings and result types).
"""

from gcs.estimation.batch import BatchTracks
from gcs.estimation.settings import (
    BatchResult,
    Estimate,
    EstimatorSettings,
    Rejection,
    SwarmPrediction,
    TrackState,
    TrackSummary,
    UpdateResult,
)
from gcs.estimation.swarm import SwarmEstimator, VehicleTrack

__all__ = [
    "BatchResult",
    "BatchTracks",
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
