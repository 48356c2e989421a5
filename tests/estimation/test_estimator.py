"""Estimator rules, on both backends: every rejection leaves x and P untouched;
re-acquisition, velocity estimation and fusion, prediction, clocks, ending, raw pass-through."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.estimation import (
    EstimatorSettings,
    Rejection,
    SwarmEstimator,
    TrackState,
    VehicleTrack,
)
from links.base import VehicleTelemetry

LOCAL = EstimatorSettings(stamp_clock="local")
BACKENDS = ["filterpy", "batch"]
V = np.array([0.3, -0.2, 0.1])  # m/s
P0 = np.array([1.0, 2.0, 1.0])  # m
LATENCY = 0.06  # s


def swarm(backend: str, **kw: object) -> SwarmEstimator:
    return SwarmEstimator(replace(LOCAL, backend=backend, **kw))


def truth(t: float) -> np.ndarray:
    return P0 + V * t


def warm(
    est: SwarmEstimator, vid: str = "a", n: int = 25, noise: float = 0.0, seed: int = 0
) -> float:
    """n samples at 50 Hz of a vehicle flying at V, delivered 60 ms late; the last stamp."""
    rng = np.random.default_rng(seed)
    t = 0.0
    for k in range(n):
        t = k / 50
        r = est.update(vid, t, truth(t) + rng.normal(0, noise, 3), received_s=t + LATENCY)
        assert r.accepted, r
    return t


def snapshot(est: SwarmEstimator, vid: str = "a") -> tuple[np.ndarray, np.ndarray, float]:
    tr = est.tracks[vid]
    return tr.x.copy(), tr.P.copy(), tr.last_stamp_s


def assert_untouched(est: SwarmEstimator, before: tuple, vid: str = "a") -> None:
    x, p, last = snapshot(est, vid)
    np.testing.assert_array_equal(x, before[0])
    np.testing.assert_array_equal(p, before[1])
    assert last == before[2]


# (name, sample(t_last) -> (stamp, position, velocity, received), expected reason)
BAD_SAMPLES = [
    ("nan position", lambda t: (t + 0.02, [math.nan, 0, 0], None, t + 0.08), Rejection.NON_FINITE),
    ("inf position", lambda t: (t + 0.02, [0, math.inf, 0], None, t + 0.08), Rejection.NON_FINITE),
    ("absurd position", lambda t: (t + 0.02, [1e7, 0, 0], None, t + 0.08), Rejection.NON_FINITE),
    ("garbage position", lambda t: (t + 0.02, "abc", None, t + 0.08), Rejection.NON_FINITE),
    ("short position", lambda t: (t + 0.02, [1.0, 2.0], None, t + 0.08), Rejection.NON_FINITE),
    ("nan stamp", lambda t: (math.nan, truth(t), None, t + 0.08), Rejection.NON_FINITE),
    ("garbage stamp", lambda t: ("soon", truth(t), None, t + 0.08), Rejection.NON_FINITE),
    (
        "nan velocity",
        lambda t: (t + 0.02, truth(t + 0.02), [0, math.nan, 0], t + 0.08),
        Rejection.NON_FINITE,
    ),
    ("nan arrival", lambda t: (t + 0.02, truth(t + 0.02), None, math.nan), Rejection.NON_FINITE),
    ("duplicate", lambda t: (t, truth(t), None, t + 0.09), Rejection.DUPLICATE),
    ("out of order", lambda t: (t - 0.01, truth(t - 0.01), None, t + 0.07), Rejection.OUT_OF_ORDER),
    ("older than tolerance", lambda t: (t - 0.5, truth(t - 0.5), None, t + 0.07), Rejection.STALE),
    ("arrived too late", lambda t: (t + 0.02, truth(t + 0.02), None, t + 0.62), Rejection.STALE),
    (
        "stamped in the future",
        lambda t: (t + 0.02, truth(t + 0.02), None, t - 0.1),
        Rejection.FUTURE,
    ),
    ("forged far-future stamp", lambda t: (t + 1e6, truth(t), None, t + 0.08), Rejection.FUTURE),
    (
        "outlier 0.5 m",
        lambda t: (t + 0.02, truth(t + 0.02) + np.array([0.5, 0, 0]), None, t + 0.08),
        Rejection.OUTLIER,
    ),
    (
        "velocity outlier",
        lambda t: (t + 0.02, truth(t + 0.02), V + np.array([3.0, 0, 0]), t + 0.08),
        Rejection.OUTLIER,
    ),
    (
        "after a silence longer than the timeout",
        lambda t: (t + 2.0, truth(t + 2), None, t + 2.06),
        Rejection.ENDED,
    ),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("name", "sample", "reason"), BAD_SAMPLES, ids=[b[0] for b in BAD_SAMPLES])
def test_rejected_sample_leaves_state_untouched(backend, name, sample, reason):
    est = swarm(backend)
    t = warm(est)
    before = snapshot(est)
    stamp, pos, vel, recv = sample(t)
    result = est.update("a", stamp, pos, vel, received_s=recv)
    assert not result.accepted
    assert result.reason is reason, name
    assert_untouched(est, before)
    assert est.tracks["a"].rejected[reason] == 1
    # ... and the stream goes on: the next genuine sample is fused (unless the track ended).
    nxt = est.update("a", t + 0.02, truth(t + 0.02), received_s=t + 0.02 + LATENCY)
    assert nxt.accepted is (reason is not Rejection.ENDED)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ended_track_rejects_and_serves_nothing_until_forgotten(backend):
    est = swarm(backend)
    t = warm(est)
    assert est.ended(t + LATENCY + 0.5) == []
    assert est.ended(t + 1.1) == ["a"]
    before = snapshot(est)
    r = est.update("a", t + 0.02, truth(t + 0.02), received_s=t + 1.2)
    assert r.reason is Rejection.ENDED
    assert_untouched(est, before)
    pred = est.predict(["a", "nobody"], t + 1.2)
    assert not pred.valid.any() and np.isnan(pred.positions).all()
    est.forget("a")
    r = est.update("a", t + 1.3, truth(t + 1.3), received_s=t + 1.36)
    assert r.accepted and r.started
    assert est.tracks["a"].state is TrackState.TRACKING and est.tracks["a"].accepted == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_genuinely_moved_vehicle_is_reacquired_after_k_outliers(backend):
    k = LOCAL.max_consecutive_rejections
    est = swarm(backend)
    t = warm(est)
    jump = np.array([1.0, 0.0, 0.0])  # the position source jumped by 1 m and stays there
    for i in range(1, k):
        s = t + 0.02 * i
        r = est.update("a", s, truth(s) + jump, received_s=s + LATENCY)
        assert r.reason is Rejection.OUTLIER and r.nis > est._tracks.model.gate[3]
        assert est.tracks["a"].consecutive_outliers == i
    s = t + 0.02 * k
    r = est.update("a", s, truth(s) + jump, received_s=s + LATENCY)
    assert r.accepted and r.reacquired and r.started
    np.testing.assert_allclose(est.tracks["a"].x[:3], truth(s) + jump)
    assert est.tracks["a"].rejected[Rejection.OUTLIER] == k - 1
    for i in range(1, 10):  # and it tracks from there
        s2 = s + 0.02 * i
        assert est.update("a", s2, truth(s2) + jump, received_s=s2 + LATENCY).accepted


@pytest.mark.parametrize("backend", BACKENDS)
def test_isolated_outliers_never_reset_the_track(backend):
    k = LOCAL.max_consecutive_rejections
    est = swarm(backend)
    t = warm(est)
    for i in range(1, 4 * k):
        s = t + 0.02 * i
        bad = i % (k - 1) != 0  # k - 2 outliers, one good sample, k - 2 outliers, ...
        r = est.update("a", s, truth(s) + (0.5 if bad else 0.0), received_s=s + LATENCY)
        assert r.accepted is not bad and not r.reacquired


@pytest.mark.parametrize("backend", BACKENDS)
def test_velocity_is_estimated_from_positions_alone(backend):
    clean = swarm(backend)
    warm(clean, n=100)
    np.testing.assert_allclose(clean.tracks["a"].x[3:6], V, atol=1e-3)
    noisy = swarm(backend)  # 1 cm noise: the error stays within what P says
    t = warm(noisy, n=200, noise=0.01, seed=3)
    tr = noisy.tracks["a"]
    sigma = np.sqrt(np.diag(tr.P))
    assert np.all(np.abs(tr.x[3:6] - V) < 4 * sigma[3:6]) and np.all(sigma[3:6] < 0.15)
    assert np.all(np.abs(tr.x[:3] - truth(t)) < 4 * sigma[:3]) and np.all(sigma[:3] < 0.01)


@pytest.mark.parametrize("backend", BACKENDS)
def test_reported_velocity_is_fused(backend):
    with_v, without = swarm(backend), swarm(backend)
    rng = np.random.default_rng(1)
    for k in range(30):
        t = k / 50
        z = truth(t) + rng.normal(0, 0.01, 3)
        vel = V + rng.normal(0, 0.05, 3)
        assert with_v.update("a", t, z, vel, received_s=t + LATENCY).accepted
        assert without.update("a", t, z, received_s=t + LATENCY).accepted
    pv, pn = with_v.tracks["a"].P, without.tracks["a"].P
    assert np.all(np.diag(pv)[3:] < np.diag(pn)[3:])  # velocity known better
    np.testing.assert_allclose(with_v.tracks["a"].x[3:6], V, atol=0.05)


@pytest.mark.parametrize("backend", BACKENDS)
def test_prediction_compensates_latency_and_leaves_the_filter_alone(backend):
    est = swarm(backend, dead_time_s=0.04, lead_s=0.01)
    t = warm(est, n=60)
    now = t + LATENCY + 0.015  # the planner's step: the newest sample is 75 ms old
    before = snapshot(est)
    pos, vel = est.estimate(["a"], now, horizon_s=0.0)
    np.testing.assert_allclose(pos[0], truth(now), atol=1e-3)  # raw would be 22 mm behind
    np.testing.assert_allclose(vel[0], V, atol=1e-3)
    ahead, _ = est.estimate(["a"], now)  # default horizon: dead time + lead = 50 ms
    np.testing.assert_allclose(ahead[0], truth(now + 0.05), atol=1e-3)
    pred = est.predict(["a"], now, covariance=True)
    p = pred.covariances[0]
    np.testing.assert_allclose(p, p.T)
    assert np.linalg.eigvalsh(p).min() > 0
    assert np.all(np.diag(p) > np.diag(before[1]))  # uncertainty grows with the horizon
    assert_untouched(est, before)


@pytest.mark.parametrize("backend", BACKENDS)
def test_samples_queued_together_are_fused_in_order(backend):
    queued, direct = swarm(backend), swarm(backend)
    for k in range(20):
        t = k / 50
        for vid, off in (("a", 0.0), ("b", 1.0)):
            tel = VehicleTelemetry(vid, t, t + LATENCY, truth(t) + off)
            queued.ingest(tel)
            queued.ingest(tel)  # delivered twice
            direct.update(vid, t, truth(t) + off, received_s=t + LATENCY)
    for vid in ("a", "b"):
        np.testing.assert_allclose(queued.tracks[vid].x, direct.tracks[vid].x, rtol=1e-12)
        assert queued.tracks[vid].rejected[Rejection.DUPLICATE] == 20
    queued.ingest(VehicleTelemetry("a", 1.0, 1.0))  # no position yet: ignored
    assert queued.no_position == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_vehicle_clock_offset_is_learnt(backend):
    boot = -1000.0  # the vehicle's clock reads local time - 1000 s
    est = SwarmEstimator(
        EstimatorSettings(backend=backend, stamp_clock="vehicle", link_latency_s=LATENCY)
    )
    rng = np.random.default_rng(2)
    for k in range(100):
        t = k / 50
        arrival = t + LATENCY + rng.uniform(0, 0.02)
        assert est.update("a", t + boot, truth(t), received_s=arrival).accepted
    tr = est.tracks["a"]
    assert tr.clock_offset_s == pytest.approx(-boot, abs=0.002)
    now = 2.1
    pos, _ = est.estimate(["a"], now, horizon_s=0.0)
    np.testing.assert_allclose(pos[0], truth(now), atol=2e-3)
    before = snapshot(est)
    forged = est.update("a", 5e5, truth(2.0), received_s=2.07)
    assert forged.reason is Rejection.FUTURE
    assert_untouched(est, before)
    assert est.update("a", 2.0 + boot, truth(2.0), received_s=2.07).accepted
    assert est.ended(2.5) == [] and est.ended(3.2) == ["a"]


def test_raw_mode_passes_the_newest_delivery_through():
    est = SwarmEstimator(replace(LOCAL, enabled=False))
    est.ingest(VehicleTelemetry("a", 0.10, 0.16, np.array([1.0, 0, 0])))
    est.ingest(VehicleTelemetry("a", 0.08, 0.17, np.array([2.0, 0, 0])))  # older, delivered later
    est.ingest(VehicleTelemetry("b", 0.10, 0.16, np.array([0, 5.0, 0]), np.array([0, 1.0, 0])))
    est.ingest(VehicleTelemetry("b", 0.12, 0.18, np.array([math.nan, 0, 0])))
    pos, vel = est.estimate(["a", "b", "c"], 0.2)
    np.testing.assert_array_equal(pos[0], [2.0, 0, 0])
    np.testing.assert_array_equal(pos[1], [0, 5.0, 0])
    np.testing.assert_array_equal(vel, [[0, 0, 0], [0, 1.0, 0], [math.nan] * 3])
    assert est.malformed == 1
    assert est.ended(1.0) == [] and est.ended(1.2) == ["a", "b"]


def test_vehicle_track_api_directly():
    track = VehicleTrack(LOCAL, "a")
    assert track.predict_at(0.0) is None and track.age_s(1.0) == math.inf
    assert track.update(0.0, truth(0.0)).started
    assert track.update(0.02, truth(0.02)).accepted
    est = track.predict_to(0.1, horizon_s=0.0)
    assert est.stamp_s == pytest.approx(0.1)
    assert est.position.shape == (3,) and est.covariance.shape == (6, 6)
    assert track.predict_at(-5.0).stamp_s == 0.02  # never predicts backwards
    assert not track.is_stale(0.5) and track.is_stale(1.1)
    track.end()
    assert track.update(0.04, truth(0.04)).reason is Rejection.ENDED


def test_settings_are_validated_with_the_field_named():
    with pytest.raises(ValueError, match=r"estimator\.gate_probability"):
        EstimatorSettings.from_mapping({"gate_probability": 1.0})
    with pytest.raises(ValueError, match=r"estimator\.position_sigma_m"):
        EstimatorSettings.from_mapping({"position_sigma_m": 0.0})
    with pytest.raises(ValueError, match=r"estimator\.backend"):
        EstimatorSettings.from_mapping({"backend": "gpu"})
    with pytest.raises(ValueError, match=r"estimator\.lead_s"):
        EstimatorSettings.from_mapping({"lead_s": math.nan})
    with pytest.raises(ValueError, match=r"estimator\.max_consecutive_rejections"):
        EstimatorSettings.from_mapping({"max_consecutive_rejections": 0})
    with pytest.raises(ValueError, match=r"estimator\.enabled"):
        EstimatorSettings.from_mapping({"enabled": 1})
    with pytest.raises(ValueError, match=r"estimator: expected backend 'filterpy' with model 'ca'"):
        EstimatorSettings.from_mapping({"model": "ca", "backend": "batch"})
    with pytest.raises(ValueError, match=r"estimator\.timeout: unknown field"):
        EstimatorSettings.from_mapping({"timeout": 1.0})
    assert EstimatorSettings.from_mapping({"timeout_s": 2.0}).timeout_s == 2.0
    assert EstimatorSettings.from_mapping({}) == EstimatorSettings()


def test_constant_acceleration_reference_runs():
    track = VehicleTrack(EstimatorSettings(model="ca", backend="filterpy", stamp_clock="local"))
    for k in range(50):
        t = k / 50
        assert track.update(t, P0 + 0.5 * 0.4 * t**2 * np.array([1.0, 0, 0])).accepted
    assert track.x.shape == (9,)
    assert track.x[6] == pytest.approx(0.4, abs=0.1)


sample_step = st.tuples(
    st.sampled_from([0.02, 0.02, 0.02, 0.04, 0.0, -0.01, -0.3, 1.5]),  # stamp increment, s
    st.sampled_from(["good", "good", "good", "outlier", "nan", "far"]),
    st.booleans(),  # with velocity
    st.sampled_from([0.06, 0.06, 0.7, -0.2]),  # latency, s
)


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=40, deadline=None)
@given(steps=st.lists(sample_step, max_size=40))
def test_any_stream_keeps_the_state_finite_and_p_symmetric_psd(backend, steps):
    est = swarm(backend)
    t = 0.0
    for dt, kind, with_v, lat in steps:
        t += dt
        pos = {
            "good": truth(t),
            "outlier": truth(t) + 0.5,
            "nan": [math.nan] * 3,
            "far": truth(t) + 1e5,
        }[kind]
        est.update("a", t, pos, V if with_v else None, received_s=t + lat)
    if "a" not in est.tracks or est.tracks["a"].state is TrackState.EMPTY:
        return
    tr = est.tracks["a"]
    assert np.isfinite(tr.x).all() and np.isfinite(tr.P).all()
    np.testing.assert_allclose(tr.P, tr.P.T, atol=1e-12)
    assert np.linalg.eigvalsh(tr.P).min() > -1e-12
