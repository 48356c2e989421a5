"""The numpy batch backend is the filterpy reference, vectorized: same inputs give the same
results, x and P (to 1e-9), whatever the faults, the clock mode and the chunking."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.app.faults import DeliveryQueue, FaultInjector
from gcs.estimation import (
    BatchTracks,
    EstimatorSettings,
    Rejection,
    SwarmEstimator,
    VehicleTrack,
)
from gcs.mission import TelemetryFaults
from links.base import VehicleTelemetry

TOL = {"rtol": 1e-9, "atol": 1e-9}


def compare(tracks: list[VehicleTrack], batch: BatchTracks) -> None:
    for row, ref in enumerate(tracks):
        assert int(batch.status[row]) == int(ref.state)
        if math.isnan(ref.last_stamp_s):
            continue
        assert batch.last_stamp[row] == ref.last_stamp_s
        np.testing.assert_allclose(batch.x[row], ref.x, **TOL)
        np.testing.assert_allclose(batch.covariance([row])[0], ref.P, **TOL)
        assert batch.consecutive[row] == ref.consecutive_outliers
        assert batch.offset(np.array([row]))[0] == pytest.approx(ref.clock.offset_s, abs=1e-12)


def run_both(
    settings_: EstimatorSettings, samples: list[tuple], n: int, chunks: list[int]
) -> tuple[list[VehicleTrack], BatchTracks]:
    """Feed (row, stamp, pos, vel|None, recv|None) samples one by one to n filterpy tracks and in
    chunks to a BatchTracks; check every per-sample result and the states after every chunk."""
    ref = [VehicleTrack(settings_) for _ in range(n)]
    batch = BatchTracks(settings_)
    for _ in range(n):
        batch.add()
    i = 0
    sizes = iter(chunks)
    while i < len(samples):
        chunk = samples[i : i + max(1, next(sizes, 7))]
        i += len(chunk)
        expected = [ref[row].update(t, p, v, rc) for row, t, p, v, rc in chunk]
        got = batch.update(
            np.array([c[0] for c in chunk]),
            np.array([c[1] for c in chunk]),
            np.array([c[2] for c in chunk], dtype=float),
            np.array([c[3] if c[3] is not None else (0.0, 0.0, 0.0) for c in chunk], dtype=float),
            np.array([c[3] is not None for c in chunk]),
            np.array([c[4] if c[4] is not None else 0.0 for c in chunk], dtype=float),
            np.array([c[4] is not None for c in chunk]),
        )
        for k, exp in enumerate(expected):
            res = got[k]
            assert (res.accepted, res.reason, res.started, res.reacquired) == (
                exp.accepted,
                exp.reason,
                exp.started,
                exp.reacquired,
            ), (k, chunk[k])
            if math.isnan(exp.nis):
                assert math.isnan(res.nis)
            else:
                assert res.nis == pytest.approx(exp.nis, rel=1e-9, abs=1e-9)
        compare(ref, batch)
    return ref, batch


def faulty_stream(
    n: int, seconds: float, seed: int, clock_offset: float = 0.0, velocity_every: int = 0
) -> list[tuple]:
    """Curving vehicles seen through a bad link: (row, stamp, pos, vel, recv) in arrival order."""
    rng = np.random.default_rng(seed)
    faults = TelemetryFaults(
        position_sigma_m=0.01,
        velocity_sigma_mps=0.05,
        dropout_probability=0.1,
        latency_s=0.06,
        latency_jitter_s=0.03,
        outlier_probability=0.03,
        outlier_magnitude_m=0.5,
        duplicate_probability=0.05,
    )
    inj, queue = FaultInjector(faults, rng), DeliveryQueue()
    phase = rng.uniform(0, 6, n)
    out = []
    for k in range(int(seconds * 50)):
        t = k / 50
        pos = np.column_stack([np.cos(0.5 * t + phase), np.sin(0.7 * t + phase), 1 + 0 * phase])
        vel = np.column_stack(
            [-0.5 * np.sin(0.5 * t + phase), 0.7 * np.cos(0.7 * t + phase), 0 * phase]
        )
        if k == int(seconds * 25):
            pos[0] += 2.0  # vehicle 0's position source jumps: re-acquisition
        queue.push(inj.apply(t + clock_offset, pos, vel))
        for d in queue.pop_due(t + clock_offset):
            v = d.velocity if velocity_every and k % velocity_every == 0 else None
            out.append((d.vehicle, d.stamp_s, d.position, v, d.deliver_at_s - clock_offset))
    return out


@pytest.mark.parametrize("clock", ["local", "vehicle"])
def test_batch_matches_filterpy_on_a_faulty_swarm(clock):
    s = EstimatorSettings(stamp_clock=clock, clock_window_s=2.0)
    samples = faulty_stream(
        n=6,
        seconds=8.0,
        seed=4,
        clock_offset=-500.0 if clock == "vehicle" else 0.0,
        velocity_every=3,
    )
    rng = np.random.default_rng(5)
    ref, batch = run_both(s, samples, 6, list(rng.integers(1, 40, size=len(samples))))
    assert sum(r.rejected[Rejection.OUTLIER] for r in ref) > 20  # outliers were gated
    assert sum(r.rejected[Rejection.DUPLICATE] for r in ref) > 20
    assert all(r.accepted > 250 for r in ref)
    # and they predict alike
    rows = np.arange(6)
    x, p = batch.predict_to(rows, 8.05)
    for row in rows:
        e = ref[row].predict_to(8.05)
        np.testing.assert_allclose(x[row], e.state, **TOL)
        np.testing.assert_allclose(p[row], e.covariance, **TOL)


_step = st.tuples(
    st.integers(0, 2),  # vehicle
    st.sampled_from([0.02, 0.02, 0.02, 0.0, -0.01, -0.2, 0.06, 1.2]),  # stamp step, s
    st.sampled_from(["good", "good", "good", "outlier", "nan", "far"]),
    st.booleans(),  # with velocity
    st.sampled_from([0.06, 0.06, 0.01, 0.8, -0.3, None]),  # latency, s (None: no arrival time)
)


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(_step, max_size=60),
    chunks=st.lists(st.integers(1, 12), max_size=20),
    clock=st.sampled_from(["local", "vehicle"]),
    k=st.integers(1, 4),
)
def test_batch_matches_filterpy_on_any_stream(steps, chunks, clock, k):
    s = EstimatorSettings(stamp_clock=clock, max_consecutive_rejections=k, timeout_s=1.0)
    t = [0.0, 0.0, 0.0]
    samples = []
    for vid, dt, kind, with_v, lat in steps:
        t[vid] += dt
        base = np.array([vid, 0.5 * t[vid], 1.0])
        pos = {"good": base, "outlier": base + 0.5, "nan": np.full(3, math.nan), "far": base + 1e7}[
            kind
        ]
        samples.append(
            (
                vid,
                t[vid],
                pos,
                np.array([0.0, 0.5, 0.0]) if with_v else None,
                None if lat is None else t[vid] + lat,
            )
        )
    run_both(s, samples, 3, chunks)


def test_swarm_estimators_agree_across_backends():
    samples = faulty_stream(n=4, seconds=4.0, seed=9)
    ests = {
        b: SwarmEstimator(EstimatorSettings(backend=b, stamp_clock="local"))
        for b in ("filterpy", "batch")
    }
    ids = [f"v{i}" for i in range(4)]
    for i, (row, stamp, pos, vel, recv) in enumerate(samples):
        for est in ests.values():
            est.ingest(VehicleTelemetry(ids[row], stamp, recv, pos, vel))
        if i % 13 == 0:
            a = ests["filterpy"].predict(ids, recv, covariance=True)
            b = ests["batch"].predict(ids, recv, covariance=True)
            np.testing.assert_array_equal(a.valid, b.valid)
            np.testing.assert_allclose(b.positions[b.valid], a.positions[a.valid], **TOL)
            np.testing.assert_allclose(b.covariances[b.valid], a.covariances[a.valid], **TOL)
    ta, tb = ests["filterpy"].tracks, ests["batch"].tracks
    for vid in ids:
        assert ta[vid].rejected == tb[vid].rejected and ta[vid].accepted == tb[vid].accepted
    assert ests["filterpy"].ended(10.0) == ests["batch"].ended(10.0) == ids


def test_rows_grow_and_are_reused():
    b = BatchTracks(replace(EstimatorSettings(), stamp_clock="local"), capacity=1)
    rows = [b.add() for _ in range(5)]
    assert rows == [0, 1, 2, 3, 4] and b.capacity >= 5
    b.update(np.array(rows), np.zeros(5), np.ones((5, 3)))
    assert (b.status[:5] == 1).all()
    b.reset_row(2)
    assert b.status[2] == 0 and b.accepted[2] == 0 and b.accepted[3] == 1
