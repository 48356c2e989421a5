"""Loss tolerance of the MAVLink link (issue 11 item 6): bounded retries with backoff, acks for
any attempt, "already in that state" as success, telemetry standing for a lost ack; and whole
missions through the impairment proxy of our own (sim/impair.py, `gcs impair`).

Three levels:

- the command tracker and the strategies' expectations alone (explicit times, no I/O);
- a flight sequence (arm, take-off, velocity control, land, disarm) against the PX4-like
  simulator's core behind a lossy in-process channel (:mod:`tests.support.lossy`, seeded);
- missions on real loopback sockets: simulator, proxy, the service (:mod:`tests.support.impaired`).
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.base import CommandError, CommandTimeout, LandedState, LinkTarget
from links.clock import ManualClock
from links.mavlink.autopilots import PX4, ArduPilotCopter, GenericAutopilot, px4_custom_mode
from links.mavlink.commands import Attempt, CommandTracker, Finished, RetryPolicy
from links.mavlink.link import MavlinkLink
from links.mavlink.options import MavlinkOptions
from sim.impair import Impairment
from sim.mavlink.core import SwarmCore
from tests.support.impaired import fly_impaired
from tests.support.lossy import LossyWire, drive
from tests.support.net import free_udp_range

ROOT = Path(__file__).resolve().parents[2]
MISSION = Path(__file__).with_name("missions") / "lossy3.yaml"
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
ARM_PARAMS = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
LOSSY = Impairment(loss=0.2, jitter_ms=50.0, reorder=0.05)  # the conditions


# ---- the retry policy -----------------------------------------------------------------------


def test_retry_policy_grows_its_waits_within_a_bounded_deadline() -> None:
    policy = RetryPolicy()
    times = policy.schedule()
    sends, timeout = times[:-1], times[-1]
    # 0.5 s, then x1.5 up to 1 s: 11 attempts in the 10 s deadline, where the old policy made
    # 4 attempts 0.5 s apart and gave up after 2 s.
    assert sends[:5] == pytest.approx([0.0, 0.5, 1.25, 2.25, 3.25])
    assert len(sends) == 11 and timeout == pytest.approx(10.0)
    waits = np.diff(sends)
    assert np.all(np.diff(waits) >= -1e-12) and waits.max() == pytest.approx(1.0)
    # The link options map onto it: the first wait, and the attempts made at least.
    assert RetryPolicy.from_options(0.5, 3) == policy
    short = RetryPolicy(deadline_s=1.0, min_attempts=4)
    assert short.schedule() == pytest.approx([0.0, 0.5, 1.25, 2.25, 3.25])
    for bad in (
        dict(first_wait_s=0.0),
        dict(backoff=0.5),
        dict(deadline_s=math.inf),
        dict(min_attempts=0),
    ):
        with pytest.raises(ValueError, match="retry policy"):
            RetryPolicy(**bad)


# ---- the tracker alone ------------------------------------------------------------------------


class FakeVehicle:
    """An effect for the tracker: the state flag, and when telemetry last reported it."""

    def __init__(self) -> None:
        self.reached = False
        self.heard = -math.inf

    def effect(self, command: int, params) -> object:
        return lambda since: self.heard > since and self.reached

    def report(self, tracker: CommandTracker, now: float, reached: bool) -> None:
        self.reached, self.heard = reached, now
        tracker.on_telemetry(now)


def tracker_with(vehicle: FakeVehicle | None = None, **policy) -> tuple[CommandTracker, list]:
    out: list[Attempt | Finished] = []
    tracker = CommandTracker(
        "a", out, RetryPolicy(**policy), effects=vehicle.effect if vehicle else None
    )
    return tracker, out


def attempts(out: list) -> list[int]:
    return [o.confirmation for o in out if isinstance(o, Attempt)]


def finished(out: list) -> list[Finished]:
    return [o for o in out if isinstance(o, Finished)]


def test_an_ack_for_an_earlier_attempt_answers_the_command() -> None:
    tracker, out = tracker_with()
    tracker.submit(1, ARM, ARM_PARAMS, 0.0)
    tracker.tick(0.5)
    assert attempts(out) == [0, 1]
    tracker.on_ack(ARM, ACCEPTED, 0, 0.6)  # the first attempt's ack, late
    assert [f.error for f in finished(out)] == [None]
    for t in (1.25, 5.0, 20.0):
        tracker.tick(t)
    assert attempts(out) == [0, 1] and tracker.stats.acked == 1 and not tracker.busy()


def test_telemetry_showing_the_effect_stands_for_a_lost_ack() -> None:
    vehicle = FakeVehicle()
    tracker, out = tracker_with(vehicle)
    vehicle.report(tracker, 0.9, reached=True)  # before the command: does not count
    tracker.submit(1, ARM, ARM_PARAMS, 1.0)
    tracker.tick(1.5)
    assert not finished(out)
    vehicle.report(tracker, 1.6, reached=False)  # fresh, but not there yet
    assert not finished(out)
    vehicle.report(tracker, 1.7, reached=True)
    assert [f.error for f in finished(out)] == [None]
    assert (tracker.stats.confirmed, tracker.stats.acked) == (1, 0)
    tracker.tick(10.0)
    assert attempts(out) == [0, 1]


def test_a_refusal_when_the_state_is_reached_is_a_success() -> None:
    # ArduPilot answers a second take-off FAILED once it flies; PX4 some modes DENIED.
    vehicle = FakeVehicle()
    tracker, out = tracker_with(vehicle)
    tracker.submit(1, TAKEOFF, ARM_PARAMS, 0.0)
    vehicle.report(tracker, 0.1, reached=False)
    tracker.tick(0.5)
    # Telemetry that shows it airborne came in just before the refusal (set by hand: through
    # report() it would have answered the command itself).
    vehicle.reached, vehicle.heard = True, 0.55
    tracker.on_ack(TAKEOFF, mavlink.MAV_RESULT_FAILED, 0, 0.6)
    assert [f.error for f in finished(out)] == [None] and tracker.stats.already == 1


def test_a_refused_resend_waits_for_telemetry_before_it_counts() -> None:
    vehicle = FakeVehicle()
    tracker, out = tracker_with(vehicle, refusal_grace_s=1.5)
    tracker.submit(1, TAKEOFF, ARM_PARAMS, 0.0)
    tracker.tick(0.5)
    tracker.on_ack(TAKEOFF, mavlink.MAV_RESULT_FAILED, 0, 0.6)  # an answer to the resend
    tracker.tick(1.25)
    assert not finished(out) and attempts(out) == [0, 1]  # waiting, and no more resends
    vehicle.report(tracker, 1.3, reached=True)  # the first attempt had done it
    assert [f.error for f in finished(out)] == [None] and tracker.stats.already == 1
    # Never shown: the refusal stands once the grace is over.
    tracker, out = tracker_with(vehicle := FakeVehicle(), refusal_grace_s=1.5)
    tracker.submit(2, TAKEOFF, ARM_PARAMS, 0.0)
    tracker.tick(0.5)
    tracker.on_ack(TAKEOFF, mavlink.MAV_RESULT_FAILED, 0, 0.6)
    tracker.tick(2.09)
    assert not finished(out)
    tracker.tick(2.1)
    (done,) = finished(out)
    assert type(done.error) is CommandError and done.error.result == "MAV_RESULT_FAILED"


def test_a_plain_refusal_is_reported_at_once_and_silence_times_out() -> None:
    vehicle = FakeVehicle()
    tracker, out = tracker_with(vehicle)
    tracker.submit(1, ARM, ARM_PARAMS, 0.0)
    tracker.on_ack(ARM, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0, 0.1)
    (done,) = finished(out)
    assert done.error is not None and done.error.result == "MAV_RESULT_TEMPORARILY_REJECTED"
    tracker, out = tracker_with(None, deadline_s=3.0)
    tracker.submit(2, ARM, ARM_PARAMS, 0.0)
    for t in RetryPolicy(deadline_s=3.0).schedule()[1:]:
        tracker.tick(t)
    (done,) = finished(out)
    assert isinstance(done.error, CommandTimeout)
    assert done.error.result == "no answer after 4 attempts in 3.0 s"  # 0, 0.5, 1.25, 2.25 s
    assert tracker.stats.timed_out == 1


def test_strategies_say_what_telemetry_shows_once_a_command_took_effect() -> None:
    px4, ap, generic = PX4(), ArduPilotCopter(), GenericAutopilot(3)
    custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    offboard = px4.expectation(SET_MODE, (custom, 6.0, 0.0, 0, 0, 0, 0))
    assert offboard is not None and offboard.modes == {"OFFBOARD"}
    hold = px4.expectation(SET_MODE, (custom, 4.0, 3.0, 0, 0, 0, 0))
    assert hold is not None and hold.modes == {"HOLD"}
    takeoff = px4.expectation(TAKEOFF, (math.nan,) * 7)
    assert takeoff is not None and takeoff.modes == {"TAKEOFF"} and takeoff.climb_m == 0.1
    assert takeoff.landed == {LandedState.TAKING_OFF, LandedState.IN_AIR}
    land = px4.expectation(mavlink.MAV_CMD_NAV_LAND, (0.0,) * 7)
    assert land is not None and land.modes == {"LAND"}
    assert LandedState.ON_GROUND not in land.landed  # (a vehicle spooling up reports that)
    guided = ap.expectation(SET_MODE, (custom, 4.0, 0.0, 0, 0, 0, 0))
    assert guided is not None and guided.modes == {"GUIDED"}
    for strategy in (px4, ap, generic):
        armed = strategy.expectation(ARM, ARM_PARAMS)
        kill = strategy.expectation(ARM, (0.0, 21196.0, 0, 0, 0, 0, 0))
        assert armed is not None and armed.armed is True
        assert kill is not None and kill.armed is False
        interval = strategy.expectation(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (32.0, 1e4) + (0,) * 5
        )
        assert interval is None  # nothing in telemetry shows it: acks only
    assert generic.expectation(SET_MODE, (custom, 4.0, 0.0, 0, 0, 0, 0)) is None
    assert px4.expectation(SET_MODE, (0.0, 6.0, 0.0, 0, 0, 0, 0)) is None  # base mode only
    assert px4.expectation(SET_MODE, (custom, math.nan, 0.0, 0, 0, 0, 0)) is None
    assert px4.mode_name(int(custom), px4_custom_mode(6)) == "OFFBOARD"


# ---- a flight sequence over a lossy in-process channel ----------------------------------------


def _old_policy(link: MavlinkLink) -> None:
    """main before this change: 4 attempts 0.5 s apart, answered by acks only."""
    for vid in link.core.vehicle_ids():
        tracker = link.core.vehicle(vid).commands
        tracker.policy = RetryPolicy(
            first_wait_s=0.5, backoff=1.0, max_wait_s=0.5, deadline_s=1.5, min_attempts=4
        )
        tracker._effects = None


def _fly_sequence(seed: int, impairment: Impairment, old: bool = False) -> tuple[list, list]:
    """Two vehicles: connect, arm, take off to 1 m, velocity control for 2 s, land, disarm.
    Returns (each vehicle's error or None, each vehicle's command stats)."""
    clock = ManualClock(0.0)
    swarm = SwarmCore(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), [1, 2], start_s=0.0)
    wire = LossyWire(clock, swarm, impairment, seed)
    link = MavlinkLink(
        "udpout://127.0.0.1:9",
        [LinkTarget("a", 1), LinkTarget("b", 2)],
        MavlinkOptions(clock=clock, loss_timeout_s=1.0),
        transport=wire,
    )
    if old:
        _old_policy(link)

    async def until(predicate) -> None:
        while not predicate():
            await clock.sleep_until(clock.now() + 0.05)

    async def one(h) -> None:
        await until(
            lambda: (
                h.connected()
                and (t := h.telemetry()) is not None
                and t.position is not None
                and t.autopilot == "px4"
            )
        )
        await h.arm()
        await h.takeoff(1.0)
        await until(lambda: h.telemetry().position[2] > 0.9)
        await h.start_velocity_control()
        for _ in range(20):
            h.set_velocity(np.array([0.2, 0.0, 0.0]))
            await clock.sleep_until(clock.now() + 0.1)
        await h.land()
        await until(lambda: h.telemetry().landed == LandedState.ON_GROUND)
        await h.disarm()

    async def scenario():
        async with link:
            handles = list(link.vehicles().values())
            errors = await asyncio.gather(*(one(h) for h in handles), return_exceptions=True)
            return list(errors), [h.command_stats for h in handles]

    return drive(clock, wire, scenario())


def test_flight_sequence_over_a_lossy_channel_completes_where_the_old_policy_failed() -> None:
    """30 % loss each way (more than the issue's 20 %), 0-50 ms jitter, 5 % reordering: every
    command of 4 seeded flights succeeds; the old policy fails a command on the same seeds."""
    impairment = Impairment(loss=0.3, jitter_ms=50.0, reorder=0.05)
    resent = confirmed = 0
    old_failures = []
    for seed in range(4):
        errors, stats = _fly_sequence(seed, impairment)
        assert errors == [None, None], (seed, errors)
        resent += sum(s.resent for s in stats)
        confirmed += sum(s.confirmed + s.already for s in stats)
        assert all(s.timed_out == 0 and s.refused == 0 for s in stats)
        old_errors, _ = _fly_sequence(seed, impairment, old=True)
        old_failures += [e for e in old_errors if e is not None]
    assert resent > 0 and confirmed > 0  # the retries and the telemetry did the work
    assert old_failures and all(isinstance(e, CommandTimeout) for e in old_failures)


# ---- whole missions through the proxy, on real sockets ----------------------------------------


def _assert_safe_and_complete(run, loss: float) -> None:
    s = run.summary
    assert s["completed"] and s["goals_reached"] == s["goals_total"] == 1, run.line()
    assert s["safe"] is True and s["first_violation"] is None, run.line()
    assert s["min_separation_m"] >= 0.2 and run.true_min_separation_m >= 0.2, run.line()
    for vid, final in s["vehicles_final"].items():
        assert final == {"armed": False, "landed": "on_ground"}, (vid, run.line())
    for direction in ("fwd", "rev"):  # the proxy really lost that share of the datagrams
        st = run.proxy[direction]
        assert st.received > 300 and abs(st.dropped / st.received - loss) < 0.05, run.line()


@pytest.mark.parametrize("loss", [0.1, 0.2])
def test_mission_through_the_impairment_proxy(loss: float, tmp_path: Path) -> None:
    """3 vehicles, one goal, `gcs start`'s service on real loopback sockets through the proxy:
    ``loss`` both ways, 0-50 ms jitter, 5 % reordering. Completed and safe."""
    run = fly_impaired(
        MISSION, Impairment(loss=loss, jitter_ms=50.0, reorder=0.05), seed=1, workdir=tmp_path
    )
    print(f"loss {loss:.0%}: {run.line()}")
    _assert_safe_and_complete(run, loss)


@pytest.mark.heavy
def test_ten_missions_at_twenty_percent_loss_all_complete_safely(tmp_path: Path) -> None:
    """The issue's bar: 20 % loss, 0-50 ms jitter, 5 % reordering, 10 of 10 missions (seeds
    1-10) complete safely."""
    runs = []
    for seed in range(1, 11):
        run = fly_impaired(MISSION, LOSSY, seed=seed, workdir=tmp_path)
        print(f"seed {seed}: {run.line()}")
        runs.append(run)
    ok = [r for r in runs if r.ok]
    print(
        f"{len(ok)}/10 completed safely; true min separation "
        f"{min(r.true_min_separation_m for r in runs):.3f} m; resends "
        f"{sum(r.resends for r in runs)}; confirmed by telemetry "
        f"{sum(r.confirmed for r in runs)}; already {sum(r.already for r in runs)}"
    )
    assert len(ok) == 10, [r.line() for r in runs if not r.ok]
    for run in runs:
        _assert_safe_and_complete(run, 0.2)


@pytest.mark.heavy
def test_documented_process_chain_flies_a_mission_through_gcs_impair(tmp_path: Path) -> None:
    """As docs say: `gcs sim` (vehicles send to the proxy), `gcs impair` (20 % loss, 0-50 ms
    jitter, 5 % reordering) forwarding to `gcs start`'s udpin ports; three processes."""
    ports = free_udp_range(9)  # one range: three separate ones might overlap
    service, sim_gcs, sim_local = ports[:3], ports[3:6], ports[6:]
    text = MISSION.read_text()
    for k in range(3):
        text = text.replace(f"udpin://127.0.0.1:{14540 + k}", f"udpin://127.0.0.1:{service[k]}")
    mission = tmp_path / "mission.yaml"
    mission.write_text(text)
    gcs = [sys.executable, "-m", "gcs.cli.main"]
    sim = subprocess.Popen(
        [
            *gcs,
            "sim",
            "--mission",
            str(mission),
            "--gcs-port",
            str(sim_gcs[0]),
            "--local-port",
            str(sim_local[0]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    proxy = subprocess.Popen(
        [
            *gcs,
            "impair",
            "--listen",
            f"127.0.0.1:{sim_gcs[0]}",
            "--forward",
            f"127.0.0.1:{service[0]}",
            "--count",
            "3",
            "--loss",
            "0.2",
            "--jitter-ms",
            "50",
            "--reorder",
            "0.05",
            "--seed",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    summary = tmp_path / "s.json"
    try:
        start = subprocess.run(
            [*gcs, "start", "--mission", str(mission), "-q", "--summary", str(summary)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=240,
        )
        assert start.returncode == 0, start.stderr[-3000:]
    finally:
        for p in (proxy, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        outputs = [p.communicate(timeout=30) for p in (proxy, sim)]
    s = json.loads(summary.read_text())
    assert s["completed"] and s["safe"] is True and s["min_separation_m"] >= 0.2, s
    assert all(f == {"armed": False, "landed": "on_ground"} for f in s["vehicles_final"].values())
    assert proxy.returncode == 0 and sim.returncode == 0, outputs
    counts = {line.split(" ")[0]: line for line in outputs[0][0].splitlines() if "received" in line}
    assert set(counts) == {"fwd", "rev"} and "dropped 0," not in counts["fwd"], counts
