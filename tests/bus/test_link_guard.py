"""The link side's guard (gcs/bus/guard.py) alone and in a LinkBridge on real zenoh sessions:
stale set points dropped, a silent planner's vehicles held then landed, the envelope enforced."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from gcs.bus.guard import GuardSettings, SetpointVerdict, VehicleGuard, WatchdogAction
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.remote import BusFleet
from gcs.bus.schema import BusEvent, EventKind, Setpoint, decode, encode
from links.base import LandedState
from links.envelope import Envelope
from links.memory import MemoryLink
from tests.support.aio import until as wait_until
from tests.support.bus import session_pair

KEYS = KeySpace.for_mission("guard")
ROOM = Envelope(v_max=0.5, lo=(0.0, 0.0, 0.0), hi=(6.0, 5.0, 2.0))
SLOW_HOLD = GuardSettings(envelope=ROOM, max_age_s=0.3, hold_after_s=1.5, land_after_s=0.6)
FAST = GuardSettings(envelope=ROOM, max_age_s=0.3, hold_after_s=0.3, land_after_s=0.6)


def test_freshness_is_the_round_trip_on_the_links_own_clock():
    g = VehicleGuard(GuardSettings(max_age_s=0.3))
    g.published(7, 10.0)
    assert g.admit(7, 10.25) is SetpointVerdict.APPLY
    assert g.admit(7, 10.31) is SetpointVerdict.STALE
    assert g.admit(8, 10.0) is SetpointVerdict.UNKNOWN_SAMPLE  # never published
    assert g.admit(None, 10.0) is SetpointVerdict.UNKNOWN_SAMPLE
    for seq in range(8, 8 + 300):  # old samples are forgotten: their set points never fly
        g.published(seq, 11.0)
    assert g.admit(7, 11.0) is SetpointVerdict.UNKNOWN_SAMPLE


def test_watchdog_holds_then_lands_and_a_command_hands_back():
    g = VehicleGuard(GuardSettings(hold_after_s=0.5, land_after_s=3.0))
    assert g.tick(100.0, armed=True) is WatchdogAction.NONE  # never flown with set points
    g.published(1, 0.0)
    assert g.admit(1, 0.1) is SetpointVerdict.APPLY
    assert g.tick(0.5, armed=True) is WatchdogAction.NONE
    assert g.tick(0.7, armed=True) is WatchdogAction.HOLD
    g.published(2, 0.8)
    assert g.admit(2, 0.8) is SetpointVerdict.HELD  # a set point alone does not resume
    assert g.tick(3.0, armed=True) is WatchdogAction.NONE
    assert g.tick(3.8, armed=True) is WatchdogAction.LAND
    assert g.tick(30.0, armed=True) is WatchdogAction.NONE  # once
    g.command()  # e.g. start_velocity_control when it rejoins
    g.published(3, 31.0)
    assert g.admit(3, 31.0) is SetpointVerdict.APPLY
    assert g.tick(40.0, armed=False) is WatchdogAction.NONE  # on the ground: nothing to do


def test_settings_for_a_control_rate():
    s = GuardSettings.for_rate(20.0)
    assert s.max_age_s == pytest.approx(0.4) and s.hold_after_s == pytest.approx(1.0)
    slow = GuardSettings.for_rate(2.0)
    assert slow.max_age_s == pytest.approx(1.75) and slow.hold_after_s == pytest.approx(2.5)
    with pytest.raises(ValueError):
        GuardSettings(max_age_s=0.0)


def _flying(v, x=1.0):
    return v.report([x, 1.0, 1.0], armed=True, landed=LandedState.IN_AIR, mode="OFFBOARD")


def test_bridge_drops_stale_setpoints_and_lands_for_a_silent_planner():
    async def main():
        with session_pair() as (link_side, planner_side, _):
            link = MemoryLink(["v1"])
            await link.start()
            events = []
            sub = planner_side.declare_subscriber(
                KEYS.events, lambda s: events.append(decode(s.payload.to_bytes(), BusEvent)))
            async with (
                LinkBridge(link_side, link, KEYS, guard=SLOW_HOLD) as bridge,
                BusFleet(planner_side, KEYS, ["v1"]) as fleet,
            ):
                v, h = link.vehicle("v1"), fleet.handles["v1"]

                def applied():
                    _flying(v)
                    h.set_velocity(np.array([0.2, 0.0, 0.0]))
                    return v.last_velocity is not None

                await wait_until(applied)
                # A set point computed from a sample 1 s old: dropped, reported.
                old = h.state.seq
                await asyncio.sleep(0.5)
                n = v.setpoints
                pub = planner_side.declare_publisher(KEYS.setpoint("v1"))
                pub.put(encode(Setpoint(vehicle_id="v1", seq=999, velocity=(0.4, 0, 0),
                                        sent_s=0.0, state_seq=old)))
                await wait_until(lambda: bridge.counters.dropped.get("setpoint_stale", 0) == 1)
                assert v.setpoints == n
                await wait_until(lambda: EventKind.STALE_SETPOINT in {e.event for e in events})
                # The planner is silent: hold, then land.
                await wait_until(lambda: [c for c, _ in v.commands] == ["hold", "hold", "land"],
                                 timeout_s=5.0)
                await wait_until(lambda: {EventKind.PLANNER_SILENT}
                                 <= {e.event for e in events})
                pub.undeclare()
            sub.undeclare()

    asyncio.run(main())


def test_a_planner_land_is_not_undone_by_the_watchdogs_late_hold():
    """Found flying 1000 vehicles: the planner's set points stop while it sends a thousand
    land commands; the watchdog of a vehicle whose land comes late has started a hold by then,
    and the hold (resent until acknowledged, on a loaded link) reached the vehicle after the
    land: it hovered at the handover height until the landing timed out. The planner's
    command cancels the watchdog's, and runs only once that one is over."""
    async def main():
        with session_pair() as (link_side, planner_side, _):
            link = MemoryLink(["v1"])
            await link.start()
            late_hold = GuardSettings(envelope=ROOM, max_age_s=0.3, hold_after_s=0.3,
                                      land_after_s=3.0)
            async with (
                LinkBridge(link_side, link, KEYS, guard=late_hold),
                BusFleet(planner_side, KEYS, ["v1"]) as fleet,
            ):
                v, h = link.vehicle("v1"), fleet.handles["v1"]

                def applied():
                    _flying(v)
                    h.set_velocity(np.array([0.0, 0.0, -0.2]))
                    return v.last_velocity is not None

                await wait_until(applied)
                v.slow["hold"] = 1.0  # the hold takes effect a second late
                await wait_until(lambda: ("hold", None) in v.commands, timeout_s=5.0)
                await h.land()
                assert v.telemetry().mode == "LAND"
                await asyncio.sleep(1.5)  # past the hold's second
                assert v.telemetry().mode == "LAND"
                assert v.commands == [("hold", None), ("land", None)]

    asyncio.run(main())


def test_bridge_cuts_rogue_setpoints_to_the_envelope_and_lands_beyond_the_fence():
    async def main():
        with session_pair() as (link_side, planner_side, _):
            link = MemoryLink(["v1", "v2"])
            await link.start()
            async with (
                LinkBridge(link_side, link, KEYS, guard=FAST) as bridge,
                BusFleet(planner_side, KEYS, ["v1", "v2"]) as fleet,
            ):
                v, h = link.vehicle("v1"), fleet.handles["v1"]

                def applied():
                    _flying(v, x=5.9)
                    h.set_velocity(np.array([3.0, 0.0, 0.0]))  # 3 m/s towards the wall
                    return v.last_velocity is not None

                await wait_until(applied)
                # 5 cm from the shrunk wall: (6 - 0.05 - 5.9) / 1 s = 0.05 m/s at most.
                assert v.last_velocity[0] == pytest.approx(0.05)
                h.set_velocity(np.array([-3.0, 0.0, 0.0]))  # away: only the speed limit
                await wait_until(lambda: v.last_velocity[0] < 0)
                np.testing.assert_allclose(v.last_velocity, [-0.5, 0.0, 0.0])
                assert bridge.counters.dropped.get("implausible", 0) == 0
                # 1e4 m away: not believed, not published.
                w = link.vehicle("v2")
                _flying(w)
                await wait_until(lambda: fleet.handles["v2"].telemetry() is not None)
                w.report([1e4, 1.0, 1.0], armed=True, landed=LandedState.IN_AIR)
                await wait_until(lambda: bridge.counters.dropped.get("implausible", 0) == 1)
                assert fleet.handles["v2"].telemetry().position[0] == 1.0
                # 0.5 m beyond the wall (a plausible flight, but out of the fence): land.
                for x in np.linspace(1.0, 6.5, 30):
                    w.report([x, 1.0, 1.0], armed=True, landed=LandedState.IN_AIR,
                             stamp_s=None)
                    await asyncio.sleep(0.05)
                await wait_until(lambda: ("land", None) in w.commands)
                await wait_until(lambda: bridge.counters.dropped.get("setpoint_held", 0) >= 1
                                 or _push(fleet, "v2"))

    asyncio.run(main())


def _push(fleet, vid):
    fleet.handles[vid].set_velocity(np.array([0.1, 0.0, 0.0]))
    return False
