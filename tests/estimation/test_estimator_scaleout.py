"""Issue 13's cheap paths of the estimator front end give what the per-sample paths gave:
``ingest_all`` is ``ingest`` in order, ``ended`` finds exactly the ended tracks (rows reused
after ``forget`` included), for both backends."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.estimation import EstimatorSettings, SwarmEstimator
from links.base import VehicleTelemetry


def samples(ids: list[str], t: float, rng: np.random.Generator) -> list[VehicleTelemetry]:
    """Vehicles hovering 1 m apart (a centimetre of noise), some reporting velocity."""
    return [VehicleTelemetry(v, t, t + 0.01, rng.normal(0.0, 0.01, 3) + np.array([k, 0.0, 1.0]),
                             None if k % 3 == 0 else rng.normal(0.0, 0.01, 3))
            for k, v in enumerate(ids)]


@pytest.mark.parametrize("backend", ["batch", "filterpy"])
def test_ingest_all_is_ingest_in_order(backend: str) -> None:
    rng = np.random.default_rng(4)
    ids = [f"v{k}" for k in range(12)]
    one = SwarmEstimator(EstimatorSettings(backend=backend, stamp_clock="local"))
    many = SwarmEstimator(EstimatorSettings(backend=backend, stamp_clock="local"))
    for step in range(6):
        batch = samples(ids, 0.1 * step, rng)
        batch.append(VehicleTelemetry("nowhere", 0.1 * step, 0.1 * step))  # no position
        for tel in batch:
            one.ingest(tel)
        many.ingest_all(batch)
    a, b = one.predict(ids, 0.6), many.predict(ids, 0.6)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert one.no_position == many.no_position == 6


@pytest.mark.parametrize("backend", ["batch", "filterpy"])
def test_ended_names_exactly_the_silent_tracks_after_rows_are_reused(backend: str) -> None:
    rng = np.random.default_rng(5)
    s = EstimatorSettings(backend=backend, stamp_clock="local", timeout_s=0.5)
    est = SwarmEstimator(s)
    ids = [f"v{k}" for k in range(8)]
    est.ingest_all(samples(ids, 0.0, rng))
    assert est.ended(0.1) == []
    # v2 and v5 fall silent; the others keep talking.
    talking = [v for v in ids if v not in ("v2", "v5")]
    for step in range(1, 10):
        est.ingest_all(samples(talking, 0.1 * step, rng))
    assert est.ended(0.95) == ["v2", "v5"]
    est.forget("v2")  # its row is free, then taken by a newcomer
    est.ingest_all(samples(["new"], 0.95, rng))
    assert est.ended(0.96) == ["v5"]
    est.forget("v5")
    assert est.ended(0.97) == []
    for step in range(10, 30):
        est.ingest_all(samples(talking, 0.1 * step, rng))
    assert est.ended(2.95) == ["new"]
