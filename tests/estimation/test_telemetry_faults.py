"""Telemetry faults: seeded, pure, and doing what each setting says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.app.faults import Delivery, DeliveryQueue, FaultInjector
from gcs.mission import TelemetryFaults

TRUE = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 1.5], [-3.0, 0.5, 0.2]])


def many(faults: TelemetryFaults, steps: int = 2000, seed: int = 0) -> list[list[Delivery]]:
    inj = FaultInjector(faults, np.random.default_rng(seed))
    return [inj.apply(k * 0.02, TRUE, TRUE * 0.1) for k in range(steps)]


def test_clean_link_delivers_the_truth_at_once():
    assert TelemetryFaults().clean
    out = FaultInjector(TelemetryFaults(), np.random.default_rng(0)).apply(1.5, TRUE)
    assert [d.vehicle for d in out] == [0, 1, 2]
    for d in out:
        assert d.deliver_at_s == d.stamp_s == 1.5
        np.testing.assert_array_equal(d.position, TRUE[d.vehicle])
        assert d.velocity is None and not d.outlier and not d.duplicate


def test_same_seed_same_deliveries_and_common_random_numbers():
    f = TelemetryFaults(
        position_sigma_m=0.01,
        dropout_probability=0.2,
        latency_s=0.05,
        latency_jitter_s=0.02,
        outlier_probability=0.1,
        outlier_magnitude_m=0.5,
        duplicate_probability=0.1,
    )
    a, b = many(f, 50, seed=3), many(f, 50, seed=3)
    assert [[(d.deliver_at_s, d.vehicle, tuple(d.position)) for d in s] for s in a] == [
        [(d.deliver_at_s, d.vehicle, tuple(d.position)) for d in s] for s in b
    ]
    # The same draw with no dropouts: every sample delivered in a also comes, identical, here.
    c = many(TelemetryFaults(**{**f.model_dump(), "dropout_probability": 0.0}), 50, seed=3)
    for sa, sc in zip(a, c, strict=True):
        by_vehicle = {(d.vehicle, d.duplicate): d for d in sc}
        for d in sa:
            np.testing.assert_array_equal(d.position, by_vehicle[(d.vehicle, d.duplicate)].position)


def test_each_fault_at_its_rate():
    f = TelemetryFaults(
        position_sigma_m=0.01,
        velocity_sigma_mps=0.05,
        dropout_probability=0.1,
        latency_s=0.06,
        latency_jitter_s=0.01,
        duplicate_probability=0.05,
    )
    steps = many(f, 3000)
    firsts = [d for s in steps for d in s if not d.duplicate]
    dups = [d for s in steps for d in s if d.duplicate]
    n = 3000 * 3
    # binomial bounds at ~5 sigma
    assert abs(len(firsts) / n - 0.9) < 5 * math.sqrt(0.09 / n)
    assert abs(len(dups) / len(firsts) - 0.05) < 5 * math.sqrt(0.05 * 0.95 / len(firsts))
    err = np.array([d.position - TRUE[d.vehicle] for d in firsts])
    assert err.std() == pytest.approx(0.01, rel=0.03) and abs(err.mean()) < 3e-4
    verr = np.array([d.velocity - TRUE[d.vehicle] * 0.1 for d in firsts])
    assert verr.std() == pytest.approx(0.05, rel=0.03)
    lat = np.array([d.deliver_at_s - d.stamp_s for d in firsts + dups])
    assert lat.min() >= 0.06 and lat.max() <= 0.07 + 1e-12
    assert lat.mean() == pytest.approx(0.065, abs=5e-4)
    for s in steps:
        assert [d.deliver_at_s for d in s] == sorted(d.deliver_at_s for d in s)


def test_outliers_are_displaced_by_the_magnitude():
    f = TelemetryFaults(outlier_probability=0.3, outlier_magnitude_m=0.5)
    out = [d for s in many(f, 1000) for d in s]
    flagged = [d for d in out if d.outlier]
    assert abs(len(flagged) / len(out) - 0.3) < 0.03
    for d in out:
        dist = np.linalg.norm(d.position - TRUE[d.vehicle])
        assert dist == pytest.approx(0.5 if d.outlier else 0.0, abs=1e-12)


def test_duplicates_repeat_the_sample():
    f = TelemetryFaults(position_sigma_m=0.01, duplicate_probability=1.0, latency_jitter_s=0.05)
    out = FaultInjector(f, np.random.default_rng(1)).apply(0.0, TRUE)
    assert len(out) == 6
    for v in range(3):
        first, dup = sorted((d for d in out if d.vehicle == v), key=lambda d: d.duplicate)
        assert dup.duplicate and dup.stamp_s == first.stamp_s
        np.testing.assert_array_equal(dup.position, first.position)


def test_everything_dropped():
    assert many(TelemetryFaults(dropout_probability=1.0), 10) == [[]] * 10


def test_settings_are_validated():
    with pytest.raises(ValueError, match="dropout_probability"):
        TelemetryFaults(dropout_probability=1.5)
    with pytest.raises(ValueError, match="latency_s"):
        TelemetryFaults(latency_s=-0.1)
    with pytest.raises(ValueError, match="position_sigma_m"):
        TelemetryFaults(position_sigma_m=math.nan)


def test_queue_releases_in_time_order_and_not_early():
    q = DeliveryQueue()
    mk = [Delivery(t, v, 0.0, np.zeros(3)) for t, v in ((0.3, 0), (0.1, 1), (0.2, 2), (0.1, 3))]
    q.push(mk)
    assert len(q) == 4 and q.next_due_s() == 0.1
    assert q.pop_due(0.05) == []
    assert [d.vehicle for d in q.pop_due(0.2)] == [1, 3, 2]  # ties in push order
    assert [d.vehicle for d in q.pop_due(1.0)] == [0]
    assert q.next_due_s() is None and len(q) == 0


def test_delivery_as_telemetry():
    d = Delivery(0.56, 1, 0.5, np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, 0.0]))
    tel = d.telemetry("cf2")
    assert (tel.vehicle_id, tel.stamp_s, tel.received_s) == ("cf2", 0.5, 0.56)
    np.testing.assert_array_equal(tel.position, d.position)
    np.testing.assert_array_equal(tel.velocity, d.velocity)


_prob = st.floats(0.0, 1.0)


@settings(max_examples=50, deadline=None)
@given(
    drop=_prob,
    dup=_prob,
    out=_prob,
    lat=st.floats(0.0, 1.0),
    jit=st.floats(0.0, 1.0),
    n=st.integers(0, 6),
    seed=st.integers(0, 2**32 - 1),
    stamp=st.floats(-1e6, 1e6),
)
def test_deliveries_are_never_early_nor_more_than_twice(drop, dup, out, lat, jit, n, seed, stamp):
    f = TelemetryFaults(
        position_sigma_m=0.01,
        dropout_probability=drop,
        latency_s=lat,
        latency_jitter_s=jit,
        outlier_probability=out,
        outlier_magnitude_m=0.5,
        duplicate_probability=dup,
    )
    pos = np.random.default_rng(seed).uniform(-5, 5, (n, 3))
    res = FaultInjector(f, np.random.default_rng(seed)).apply(stamp, pos)
    assert len(res) <= 2 * n
    for d in res:
        assert d.deliver_at_s >= d.stamp_s == stamp and np.isfinite(d.position).all()
    counts = np.bincount([d.vehicle for d in res], minlength=n)
    assert counts.max(initial=0) <= 2
