"""The safety filter with the live path's timing (issue 13): set points that arrive late and
with a jitter, control steps that come late, telemetry with a tail of old samples.

Random feasible missions (the batch generator, seeded) flown in fast time with
:class:`gcs.app.fastsim.timing.LinkTiming` harsher than the 250-vehicle run measured; the
mission's ``safety`` section says the set points' latency as an operator would configure it.
Every one must stay safe on the true positions (judged at every dynamics step). Without the
filter's timing allowances (the same missions flown by the filter of before: holds of one
period, a fixed position error, no latency jitter) they are not
guaranteed (the 250-vehicle arrow broke it: bench/bench_safety_timing.py).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from gcs.app.batch.generator import GeneratorOptions, generate_mission
from gcs.app.fastsim.run import SimOptions, simulate
from gcs.app.fastsim.timing import LinkTiming, TimingDraws
from gcs.formation.braking import BrakingModel
from gcs.formation.safety import SafetyFilter
from gcs.formation.safety_settings import SafetySettings, VehicleResponse
from gcs.formation.timing import TimingGuard
from gcs.mission import parse_mission

TIMING = LinkTiming(setpoint_latency_s=0.03, setpoint_jitter_s=0.05, step_jitter_s=0.03,
                    step_late_probability=0.03, step_late_s=0.3,
                    telemetry_tail_probability=0.02, telemetry_tail_s=0.2)


def _mission(seed: int, index: int) -> dict:
    job, _ = generate_mission(seed, index, GeneratorOptions(vehicles_min=12, vehicles_max=18))
    data = copy.deepcopy(job.data)
    data["telemetry_faults"] = {"latency_s": 0.01, "latency_jitter_s": 0.03, "seed": index}
    data.setdefault("safety", {}).update(latency_s=TIMING.setpoint_latency_s,
                                         latency_jitter_s=TIMING.setpoint_jitter_s)
    return data


@pytest.mark.parametrize("index", [0, 1])
def test_random_missions_stay_safe_with_the_live_timing(index: int) -> None:
    mission = parse_mission(_mission(13, index))
    timing = LinkTiming(**{**TIMING.__dict__, "seed": index})
    s = simulate(mission, SimOptions(timing=timing)).summary
    assert s.safe, s.first_violation
    assert s.min_separation_m >= mission.safety.min_separation_m


def test_the_timing_model_draws_what_it_says() -> None:
    draws = TimingDraws(LinkTiming(setpoint_latency_s=0.02, setpoint_jitter_s=0.01,
                                   step_late_probability=1.0, step_late_s=0.1, seed=3))
    d = draws.setpoint_delays(1000)
    assert d.min() >= 0.02 and d.max() <= 0.03
    late = [draws.step_delay() for _ in range(100)]
    assert min(late) >= 0 and max(late) <= 0.1
    with pytest.raises(ValueError):
        LinkTiming(step_late_probability=2.0)


def test_a_longer_hold_only_changes_g_and_grows_it() -> None:
    r = VehicleResponse()
    short, long = BrakingModel(r, 0.1), BrakingModel(r, 0.1, hold_s=0.3)
    assert np.allclose(short._coefficients, long._coefficients)
    assert np.all(long.g >= short.g - 1e-12)
    x = np.random.default_rng(0).random((5, 3))
    h = np.zeros((5, short.pending, 3))
    assert np.allclose(short.advance(x, x, x, h, x), short.advance_by(0.1, x, x, x, h, x))


def test_old_telemetry_slows_the_swarm_and_says_so() -> None:
    flt = SafetyFilter(SafetySettings(), 0.1, 1.0)
    q = np.array([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0]])
    fast = flt.filter(0.0, ["a", "b"], q, np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 1, 0]]),
                      ages=np.array([0.01, 0.01]))
    assert fast.report.speed_limit_mps == np.inf and not fast.report.timing
    slow = flt.filter(0.1, ["a", "b"], q, np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 1, 0]]),
                      ages=np.array([0.3, 0.02]))
    assert slow.report.speed_limit_mps < 1.0
    assert "admissible speed" in slow.report.timing
    assert np.linalg.norm(slow.velocity, axis=1).max() <= slow.report.speed_limit_mps + 1e-9


def test_an_early_step_with_wide_jitter_is_no_note_but_a_late_one_is() -> None:
    """An early step's hold may be shorter than the shortest allowed for: that slows nothing,
    so it is not beyond what the filter covers (it was a note every 5 s of a 1000-vehicle
    run). A step later than the longest hold allowed for still is, and slows the swarm."""
    period = 0.1
    guard = TimingGuard(SafetySettings(latency_jitter_s=0.05), period, 1.0,
                        BrakingModel(VehicleResponse(), period))
    t = 0.0
    for _ in range(5):  # steady steps, one period apart
        plan = guard.step(t, 2, np.array([0.01, 0.01]))
        assert not plan.note
        t += period
    lo, hi = plan.hold_lo_s, plan.hold_hi_s
    early = 0.02  # minus the 50 ms of jitter: a hold that may be shorter than lo
    assert early - 0.05 < lo
    t += early - period
    plan = guard.step(t, 2, np.array([0.01, 0.01]))
    assert plan.note == ""
    assert plan.speed_mps == 1.0 and plan.report_speed == np.inf
    t += 0.35  # with the jitter, longer than the longest hold allowed for
    assert hi < 0.35 + 0.05
    plan = guard.step(t, 2, np.array([0.01, 0.01]))
    assert "a control step came 350 ms after the last" in plan.note
    assert "longer than the" in plan.note
    assert plan.speed_mps < 1.0
