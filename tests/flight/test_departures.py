"""Vehicles that leave the formation by themselves (an autopilot's failsafe lands or disarms
them in flight): the detector (:mod:`gcs.flight.departures`) and the supervisor's handling of
it, flown in fast time with the simulator's scripted failsafe (``SimOptions.failsafe_lands``).
"""

from __future__ import annotations

import asyncio
import types
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.app.fastsim import SimOptions, simulate
from gcs.app.fastsim.world import (
    FastWorld,
    PerfectTelemetry,
    TruthObserver,
    WorldClock,
    WorldSettings,
)
from gcs.cli.common import ExitCode, mission_exit
from gcs.flight.departures import (
    IN_AIR,
    LANDED_CODES,
    LANDING,
    ON_GROUND,
    UNKNOWN,
    Departure,
    DepartureWatch,
    HandleStates,
)
from gcs.flight.losses import LossMixin
from gcs.flight.steplog import read_log
from gcs.flight.supervisor import FlightRules, MissionAborted, Supervisor
from gcs.mission import Mission, load_mission
from gcs.mission.status import OUTCOMES, MissionEvent, Phase
from links.base import LandedState
from links.mavlink import open_mavlink_link
from links.registry import LinkTarget
from sim.mavlink.swarm import SimSwarm
from tests.links.test_link_mavlink_sim import OPTIONS, patiently, pos, sim_world
from tests.support.aio import run, until

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"
ARROW = ROOT / "missions" / "arrow.yaml"

IDS = ["a", "b", "c"]


def _states(armed: list[bool], landed: list[int]) -> tuple[np.ndarray, np.ndarray]:
    return np.array(armed, dtype=bool), np.array(landed, dtype=np.int8)


def _flying(watch: DepartureWatch, t: float = 0.0) -> None:
    assert watch.judge(t, IDS, *_states([True] * 3, [IN_AIR] * 3)) == []


# ----- the detector ------------------------------------------------------------------------
def test_landing_counts_only_after_the_debounce_and_is_reported_once() -> None:
    watch = DepartureWatch(IDS, debounce_s=1.0)
    _flying(watch)
    for t in np.arange(0.1, 1.05, 0.1)[:-1]:  # 0.1 .. 0.9 s of evidence (began at 0.1)
        assert watch.judge(float(t), IDS, *_states([True] * 3, [IN_AIR, LANDING, IN_AIR])) == []
    (d,) = watch.judge(1.1, IDS, *_states([True] * 3, [IN_AIR, LANDING, IN_AIR]))
    assert d == Departure("b", "landing", pytest.approx(0.1))
    assert d.describe("LAND") == "landing by itself (mode LAND)"
    # The caller takes it out; were it judged again, a new spell would have to last as long.
    assert watch.judge(1.2, IDS, *_states([True] * 3, [IN_AIR, LANDING, IN_AIR])) == []


def test_evidence_that_stops_restarts_the_debounce() -> None:
    watch = DepartureWatch(IDS, debounce_s=1.0)
    _flying(watch)
    ground = _states([True] * 3, [ON_GROUND, IN_AIR, IN_AIR])
    assert watch.judge(0.1, IDS, *ground) == []
    assert watch.judge(0.8, IDS, *ground) == []
    _flying(watch, 0.9)  # in the air again (a bounce, a mistaken landed state): not left
    assert watch.judge(1.5, IDS, *ground) == []
    assert watch.judge(2.4, IDS, *ground) == []
    (d,) = watch.judge(2.5, IDS, *ground)
    assert (d.vehicle_id, d.kind) == ("a", "landed")


def test_disarmed_counts_once_seen_armed() -> None:
    watch = DepartureWatch(IDS, debounce_s=0.5)
    _flying(watch)
    off = _states([True, True, False], [IN_AIR] * 3)
    assert watch.judge(1.0, IDS, *off) == []
    (d,) = watch.judge(1.5, IDS, *off)
    assert (d.vehicle_id, d.kind) == ("c", "disarmed")
    assert d.describe("MANUAL") == "disarmed by itself"


def test_what_is_no_evidence_never_makes_a_vehicle_leave() -> None:
    watch = DepartureWatch(IDS, debounce_s=0.5)
    # A link that never reports arming (False throughout) nor a landed state (UNKNOWN): never.
    for t in np.arange(0.0, 10.0, 0.1):
        assert watch.judge(float(t), IDS, *_states([False] * 3, [UNKNOWN] * 3)) == []
    # A link that says "on the ground" from the start, never in the air: no change seen, never.
    for t in np.arange(10.0, 20.0, 0.1):
        assert watch.judge(float(t), IDS, *_states([False] * 3, [ON_GROUND] * 3)) == []
    # Once in the air, UNKNOWN is no evidence either.
    _flying(watch, 20.0)
    for t in np.arange(20.1, 30.0, 0.1):
        assert watch.judge(float(t), IDS, *_states([True] * 3, [UNKNOWN] * 3)) == []


def test_a_subset_and_a_forgotten_vehicle() -> None:
    watch = DepartureWatch(IDS, debounce_s=0.5)
    _flying(watch)
    # Only the vehicles judged count (the active ones), in the order given.
    assert watch.judge(0.1, ["c", "a"], *_states([True, True], [LANDING, IN_AIR])) == []
    (d,) = watch.judge(0.6, ["c", "a"], *_states([True, True], [LANDING, IN_AIR]))
    assert d.vehicle_id == "c"
    watch.forget("c")  # it rejoins after a loss: what it said before counts no more
    for t in (1.0, 2.0, 3.0):
        assert watch.judge(t, IDS, *_states([True, True, True], [IN_AIR, IN_AIR, ON_GROUND])) == []
    assert watch.judge(4.0, [], *_states([], [])) == []


def test_handle_states_and_the_world_say_the_same() -> None:
    world = FastWorld(IDS, np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]), 0.0,
                      WorldSettings(control_rate_hz=10.0))
    handles = HandleStates(world.handles)
    for vid in IDS:
        asyncio.run(world.handles[vid].arm())
        asyncio.run(world.handles[vid].takeoff(1.0))
    world.advance_to(1.0)
    world.failsafe_land("b")
    asyncio.run(world.handles["c"].land())
    world.advance_to(1.5)
    for ids in (IDS, ["c", "a"]):
        a1, l1 = handles.flight_states(ids)
        a2, l2 = world.flight_states(ids)
        assert a1.tolist() == a2.tolist() and l1.tolist() == l2.tolist()
    assert world.flight_states(IDS)[1].tolist() == [IN_AIR, LANDING, LANDING]
    assert world.handles["b"].telemetry().landed == LandedState.LANDING  # type: ignore[union-attr]
    world.remove("a")
    armed, landed = world.flight_states(IDS)
    assert armed.tolist() == [False, True, True] and landed[0] == UNKNOWN
    assert set(LANDED_CODES) == set(LandedState)


# ----- the supervisor, in fast time ----------------------------------------------------------
def _events(log: Path, kind: MissionEvent) -> list[dict]:
    return [e for e in read_log(log).events if e["event"] == kind.value]


def test_a_vehicle_whose_autopilot_lands_it_leaves_and_the_others_finish(tmp_path: Path) -> None:
    mission = load_mission(ARROW)
    gone = mission.vehicle_list()[2].id
    log = tmp_path / "log.jsonl"
    # At 20 s the swarm flies from the first goal to the second. (Landed at 12 s it ends under
    # a slot of the last goal's formation: tests/flight/test_landing_aside.py flies that.)
    res = simulate(mission, SimOptions(failsafe_lands={20.0: gone}, log_path=log))
    s = res.summary.as_dict()
    # The others reached every goal, but the run is not "completed" as if nothing happened.
    assert s["goals_reached"] == s["goals_total"] == 3 and s["failure"] is None
    assert not s["completed"] and s["outcome"] == "vehicles left" and s["vehicles_lost"] == [gone]
    assert s["outcome"] in OUTCOMES
    assert mission_exit(s["completed"], s["safe"], s["outcome"]) == ExitCode.ABORTED
    (lost,) = _events(log, MissionEvent.VEHICLE_LOST)
    assert lost["detail"] == f"{gone}: left the formation: landing by itself (mode LAND)"
    assert 21.0 - 1e-6 <= lost["t"] <= 21.5  # the 1 s debounce after the failsafe at 20 s
    # On the ground it is connected and its telemetry fresh, yet it never came back.
    assert _events(log, MissionEvent.VEHICLE_BACK) == []
    # Its autopilot landed and disarmed it where it was.
    k = res.ids.index(gone)
    assert res.positions[k, 2] <= mission.arena.lo[2] + 0.02
    assert s["safe"] and s["min_separation_m"] >= 0.2


def test_every_vehicle_landing_by_itself_aborts_at_once(tmp_path: Path) -> None:
    mission = load_mission(ARROW)
    ids = tuple(v.id for v in mission.vehicle_list())
    log = tmp_path / "log.jsonl"
    s = simulate(mission, SimOptions(failsafe_lands={12.0: ids}, log_path=log)).summary.as_dict()
    assert s["failure"] == "every vehicle was lost" and s["outcome"] == "failed"
    assert not s["completed"] and sorted(s["vehicles_lost"]) == sorted(ids)
    (abort,) = _events(log, MissionEvent.MISSION_ABORTED)
    assert abort["t"] <= 12.0 + 3.0  # seconds, not the goal's timeout (120 s)
    details = {e["detail"] for e in _events(log, MissionEvent.VEHICLE_LOST)}
    assert details == {f"{v}: left the formation: landing by itself (mode LAND)" for v in ids}
    assert _events(log, MissionEvent.COMMAND_FAILED) == []  # nobody commanded after it left


def _fly(mission: Mission, failsafes: dict[float, str], tmp_path: Path,
         ) -> tuple[dict, list[tuple[MissionEvent, str | None, str]], FastWorld, Supervisor]:
    """The supervisor on the fast-time world, with rules and events at hand."""
    cfg = mission.planner_config()
    ids = [v.id for v in mission.vehicle_list()]
    world = FastWorld(ids, mission.start_positions(), float(mission.arena.lo[2]),
                      WorldSettings(control_rate_hz=mission.control.rate_hz, v_max=cfg.gains.v_max))
    truth = PerfectTelemetry(world)
    clock = WorldClock(world, 300.0, lambda: MissionAborted("out of simulated time"))
    events: list[tuple[MissionEvent, str | None, str]] = []
    sup = Supervisor(mission, world.handles, clock, estimator=truth, feed=truth,
                     observer=TruthObserver(world, cfg.obstacles, cfg.room),
                     rules=FlightRules(takeoff_tolerance_m=0.05, offloop_allocation=False),
                     on_event=lambda e, v, d: events.append((e, v, d)))
    for t, vid in failsafes.items():
        world.at(t, lambda vid=vid: world.failsafe_land(vid))
    summary = asyncio.run(sup.run()).as_dict()
    return summary, events, world, sup


def test_landing_the_swarm_ourselves_is_no_departure(tmp_path: Path) -> None:
    # Without the safety filter the vehicles stay on velocity control until the autopilots
    # land them: those landings are ours, not departures.
    m = load_mission(SHORT)
    m = m.model_copy(update={"safety": replace(m.safety, filter=False)})
    summary, events, world, _ = _fly(m, {}, tmp_path)
    assert summary["completed"] and summary["outcome"] == "completed"
    assert [e for e in events if e[0] == MissionEvent.VEHICLE_LOST] == []
    assert not world.armed.any()


def test_a_vehicle_that_left_by_itself_does_not_rejoin(tmp_path: Path) -> None:
    # Even with timeouts.rejoin (a lost vehicle heard again rejoins), one that left by itself
    # stays out: on the ground, connected and fresh, it is neither taken back nor commanded.
    m = load_mission(SHORT)
    m = m.model_copy(update={"timeouts": m.timeouts.model_copy(update={"rejoin": True})})
    summary, events, world, sup = _fly(m, {8.0: "b"}, tmp_path)
    assert summary["vehicles_lost"] == ["b"] and summary["outcome"] == "vehicles left"
    assert summary["goals_reached"] == summary["goals_total"]
    assert (MissionEvent.VEHICLE_LOST, "b", "left the formation: landing by itself (mode LAND)"
            ) in events
    assert [e for e in events if e[0] in (MissionEvent.VEHICLE_BACK,
                                          MissionEvent.COMMAND_FAILED)] == []
    assert not world.armed[world.row("b")]
    assert sup.status.phase == Phase.DONE and sup.status.message == (
        "left the formation by themselves: b: landing by itself (mode LAND)")
    assert sup.status.lost == ("b",) and "b" not in sup.status.active


# ----- what a real link reports: the MAVLink link and the simulated PX4, over loopback UDP ---
def test_a_px4_offboard_loss_failsafe_is_a_departure_and_nothing_before_it() -> None:
    """Two simulated PX4s on the MAVLink link; ``a``'s set points stop, so its offboard-loss
    failsafe lands it (COM_OBL_RC_ACT 0 without RC: land). Watched from before arming, the
    link's reports (armed False and on the ground before arming) make nobody leave; ``a``
    leaves once landing, ``b`` (still streaming) never."""
    async def scenario() -> tuple[list[Departure], list[str], float, float]:
        link = open_mavlink_link("udpin://127.0.0.1:0", [LinkTarget("a", 1), LinkTarget("b", 2)],
                                 **OPTIONS, world=sim_world())
        loop = asyncio.get_running_loop()
        left: list[Departure] = []
        modes: list[str] = []
        async with link:
            port = link.local_address[1]
            async with SimSwarm([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], [1, 2],
                                gcs_ports=[port, port], local_base_port=0,
                                position_ready_s=0.2, params={"COM_FAIL_ACT_T": 0.0}):
                h = link.vehicles()
                states, watch, ids = HandleStates(h), DepartureWatch(["a", "b"], 1.0), ["a", "b"]

                def judge() -> None:
                    gone = watch.judge(loop.time(), ids, *states.flight_states(ids))
                    for d in gone:
                        ids.remove(d.vehicle_id)
                        modes.append(h[d.vehicle_id].telemetry().mode)  # type: ignore[union-attr]
                    left.extend(gone)

                async def watching(seconds: float, stream: list[str]) -> None:
                    end = loop.time() + seconds
                    while loop.time() < end and not left:
                        for v in stream:
                            h[v].set_velocity(np.zeros(3))
                        judge()
                        await asyncio.sleep(0.1)

                await until(lambda: all(h[v].telemetry() and pos(h[v]) is not None for v in h))
                await watching(1.5, [])  # on the ground, disarmed: no evidence
                await asyncio.gather(patiently(h["a"].arm, "arm a"), patiently(h["b"].arm, "arm b"))
                await asyncio.gather(h["a"].takeoff(1.0), h["b"].takeoff(1.0))
                while not all(h[v].telemetry().landed == LandedState.IN_AIR for v in "ab"):
                    judge()
                    await asyncio.sleep(0.1)
                assert left == []
                await asyncio.gather(h["a"].start_velocity_control(),
                                     h["b"].start_velocity_control())
                await watching(2.0, ["a", "b"])
                assert left == []
                t_stop = loop.time()
                await watching(20.0, ["b"])  # a's set points stop
                return left, modes, t_stop, loop.time()

    left, modes, t_stop, t_left = run(scenario(), timeout_s=60)
    (d,) = left
    assert d.describe(modes[0]) == "landing by itself (mode LAND)"
    assert (d.vehicle_id, d.kind) == ("a", "landing")
    assert d.since_s > t_stop and t_left - d.since_s >= 1.0 - 1e-6


def test_the_commands_of_vehicles_coming_back_share_the_command_limit() -> None:
    # A shard heard again after a stall: 250 rejoins, each a mode command. They go through the
    # supervisor's gate, max_concurrent_commands at a time (here 3), and every one runs.
    async def scenario() -> tuple[int, int]:
        stub = types.SimpleNamespace(_command_gate=asyncio.Semaphore(3), _tasks=set())
        stub._gated = types.MethodType(LossMixin._gated, stub)
        running = top = done = 0

        async def command() -> None:
            nonlocal running, top, done
            running += 1
            top = max(top, running)
            await asyncio.sleep(0.01)
            running -= 1
            done += 1

        for _ in range(20):
            LossMixin._background(stub, command())  # type: ignore[arg-type]
        while stub._tasks:
            await asyncio.gather(*stub._tasks)
        return top, done

    assert asyncio.run(scenario()) == (3, 20)
