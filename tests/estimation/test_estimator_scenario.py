"""The estimator earns its place: on a realistic flight seen through a bad link, the planner's
positions are at least twice as accurate with the filter as with the raw newest sample.

Truth: Eq. (8) vehicles (sim.vehicle_model) flying curves at up to 0.5 m/s with turns and speed
changes. Link: 1 cm noise, 10% dropouts, 1% outliers of 0.5 m, 2% duplicates, 60 ms latency
(+ up to 10 ms jitter), telemetry at 50 Hz. Planner at 20 Hz reading positions for its step time.
bench/bench_estimator.py --rms runs the same comparison longer and prints the table in the docs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs.app.faults import DeliveryQueue, FaultInjector
from gcs.estimation import EstimatorSettings, Rejection, SwarmEstimator
from gcs.mission import TelemetryFaults
from sim.vehicle_model import VehicleModel
from tests.support.flights import curving_commands

DT = 0.01  # truth step, s (telemetry every 2 steps = 50 Hz, planner every 5 = 20 Hz)
FAULTS = TelemetryFaults(
    position_sigma_m=0.01,
    dropout_probability=0.1,
    latency_s=0.06,
    latency_jitter_s=0.01,
    outlier_probability=0.01,
    outlier_magnitude_m=0.5,
    duplicate_probability=0.02,
)


def fly(
    settings: EstimatorSettings, n: int = 4, seconds: float = 20.0, seed: int = 1
) -> tuple[float, float, SwarmEstimator]:
    """RMS position error (m) at the planner's step times: (filtered, raw newest sample)."""
    rng = np.random.default_rng(seed)
    model = VehicleModel(DT, floor_z=None)
    steps = int(seconds / DT)
    cmd = curving_commands(n, steps, rng, DT)
    state = model.initial(np.column_stack([rng.uniform(-2, 2, (n, 2)), np.ones(n)]))
    inj, queue = FaultInjector(FAULTS, np.random.default_rng(seed + 1)), DeliveryQueue()
    ids = [f"cf{i}" for i in range(n)]
    est, raw = SwarmEstimator(settings), SwarmEstimator(replace(settings, enabled=False))
    err_f, err_r = [], []
    for k in range(steps):
        t = k * DT
        if k % 2 == 0:
            queue.push(inj.apply(t, state.position))
        if k % 5 == 0:
            for d in queue.pop_due(t):
                tel = d.telemetry(ids[d.vehicle])
                est.ingest(tel)
                raw.ingest(tel)
            if t >= 1.0:  # after the first second
                pf, _ = est.estimate(ids, t, horizon_s=0.0)
                pr, _ = raw.estimate(ids, t)
                err_f.append(np.linalg.norm(pf - state.position, axis=1))
                err_r.append(np.linalg.norm(pr - state.position, axis=1))
        state = model.step(state, cmd[k])
    return (
        float(np.sqrt(np.mean(np.square(err_f)))),
        float(np.sqrt(np.mean(np.square(err_r)))),
        est,
    )


@pytest.mark.parametrize("backend", ["batch", "filterpy"])
def test_filter_halves_the_planner_position_error(backend):
    s = EstimatorSettings(backend=backend, stamp_clock="local")
    rms_f, rms_r, est = fly(s)
    print(
        f"\n[{backend}] RMS position error at the planner's steps: "
        f"filtered {rms_f * 100:.2f} cm, raw {rms_r * 100:.2f} cm, "
        f"ratio {rms_r / rms_f:.1f}"
    )
    assert rms_r >= 2.0 * rms_f, (rms_f, rms_r)
    tracks = est.tracks.values()
    assert sum(t.rejected[Rejection.OUTLIER] for t in tracks) > 0
    assert sum(t.rejected[Rejection.DUPLICATE] for t in tracks) > 0
    assert all(t.state.name == "TRACKING" for t in tracks)
