"""LinkBridge (link side) talking to BusVehicleHandles (planner side) over real zenoh sessions."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.remote import BusFleet
from gcs.bus.schema import BusEvent, EventKind, decode
from links.base import CommandError, CommandTimeout, LandedState, LinkEvent
from links.clock import ManualClock
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import connecting_session, listening_session, session_pair, wait_until

pytestmark = pytest.mark.timeout(120)

KEYS = KeySpace.for_mission("test")


async def _setpoint_until_applied(handle, vehicle, velocity):
    """Stream a set point until the vehicle has it (the first ones may precede discovery).
    The vehicle keeps reporting: the link side flies only set points computed from fresh
    telemetry."""

    def sent_and_applied():
        vehicle.report([1.0, 1.0, 1.0])
        handle.set_velocity(np.array(velocity))
        return vehicle.last_velocity is not None and np.allclose(vehicle.last_velocity, velocity)

    await wait_until(sent_and_applied)


def test_telemetry_setpoints_and_commands():
    async def main():
        with session_pair() as (link_side, planner_side, _):
            link = MemoryLink(["v1", "v2"])
            await link.start()
            clock = ManualClock()  # the bridge's command timeouts: 30 s that take no time
            async with (
                LinkBridge(
                    link_side, link, KEYS, max_rate_hz=50.0, command_timeout_s=30.0, clock=clock
                ) as bridge,
                BusFleet(planner_side, KEYS, ["v1", "v2", "ghost"], command_timeout_s=5.0) as fleet,
            ):
                h1, h2 = fleet.handles["v1"], fleet.handles["v2"]
                v1, v2 = link.vehicle("v1"), link.vehicle("v2")
                seen = []
                fleet.on_state(seen.append)

                # Telemetry arrives, newest value wins.
                def reported_latest():
                    v1.report(
                        [1.0, 2.0, 3.0],
                        [0.1, 0.0, 0.0],
                        mode="OFFBOARD",
                        landed=LandedState.IN_AIR,
                        battery_v=12.1,
                        autopilot="px4",
                    )
                    t = h1.telemetry()
                    return t is not None and t.position[0] == 1.0

                await wait_until(reported_latest)
                for x in range(2, 200):  # a burst, faster than the rate limit
                    v1.report([float(x), 2.0, 3.0])
                await wait_until(lambda: h1.telemetry().position[0] == 199.0)
                t = h1.telemetry()
                np.testing.assert_array_equal(t.position, [199.0, 2.0, 3.0])
                assert h1.connected() and h1.alive
                assert not fleet.handles["ghost"].connected()
                assert bridge.counters.published < 150  # the burst was coalesced
                assert seen and seen[-1].vehicle_id == "v1"

                # Set points reach the right handle.
                await _setpoint_until_applied(h2, v2, [0.5, -0.5, 0.25])
                await _setpoint_until_applied(h1, v1, [1.0, 0.0, 0.0])
                np.testing.assert_allclose(v2.last_velocity, [0.5, -0.5, 0.25])

                # Commands are acknowledged; refusals and timeouts come back typed.
                await h1.arm()
                await h1.takeoff(2.5)
                await h1.start_velocity_control()
                assert v1.commands[-3:] == [
                    ("arm", None),
                    ("takeoff", 2.5),
                    ("start_velocity_control", None),
                ]
                v2.refuse["arm"] = "MAV_RESULT_TEMPORARILY_REJECTED"
                with pytest.raises(CommandError) as info:
                    await h2.arm()
                assert info.value.result == "MAV_RESULT_TEMPORARILY_REJECTED"
                assert info.value.vehicle_id == "v2" and info.value.command == "arm"
                v2.hang.add("land")
                landing = asyncio.create_task(h2.land())
                await wait_until(lambda: clock.next_deadline() == 30.0)  # the bridge waits
                assert v2.commands[-1] == ("land", None)
                clock.advance(30.0)
                with pytest.raises(CommandTimeout) as info:
                    await landing
                assert "30 s" in info.value.result
                with pytest.raises(CommandError) as info:
                    await fleet.handles["ghost"].hold()
                assert "no link bridge" in info.value.result
                # Non-finite set points are dropped on the planner side, never sent.
                h1.set_velocity(np.array([np.nan, 0.0, 0.0]))
                assert fleet.counters.dropped.get("invalid_setpoint") == 1
            await link.close()

    run(main())


def test_closed_bridge_session_marks_vehicles_lost():
    async def main():
        link_side, ep = listening_session()
        planner_side = connecting_session(ep)
        try:
            link = MemoryLink(["a", "b"])
            bridge = LinkBridge(link_side, link, KEYS)
            await bridge.start()
            fleet = BusFleet(planner_side, KEYS, ["a", "b"], loss_timeout_s=60.0)
            changes = []
            fleet.on_liveliness(lambda vid, alive: changes.append((vid, alive)))
            await fleet.start()

            def fresh():
                for vid in ("a", "b"):
                    link.vehicle(vid).report([0.0, 0.0, 1.0])
                return all(h.connected() for h in fleet.handles.values())

            await wait_until(fresh)
            link_side.close()  # the link process's session goes away without a goodbye
            await wait_until(lambda: not any(h.connected() for h in fleet.handles.values()))
            await wait_until(lambda: {("a", False), ("b", False)} <= set(changes))
            await fleet.close()
        finally:
            planner_side.close()
            if not link_side.is_closed():
                link_side.close()

    run(main())


def test_link_events_and_lost_vehicle_state():
    async def main():
        with session_pair() as (link_side, planner_side, _):
            events = []
            sub = planner_side.declare_subscriber(
                KEYS.events, lambda s: events.append(decode(s.payload.to_bytes(), BusEvent))
            )
            link = MemoryLink(["v1"])
            async with (
                BusFleet(planner_side, KEYS, ["v1"], loss_timeout_s=60.0) as fleet,
                LinkBridge(link_side, link, KEYS, name="bridge-x"),
            ):
                h = fleet.handles["v1"]

                def fresh():
                    link.vehicle("v1").report([0.0, 0.0, 0.0])
                    return h.connected()

                await wait_until(fresh)
                link.emit_event("v1", LinkEvent.VEHICLE_LOST, "silent for 1.0 s")
                await wait_until(lambda: not h.connected())  # the link's own view travels
                await wait_until(lambda: any(e.event is EventKind.VEHICLE_LOST for e in events))
                lost = next(e for e in events if e.event is EventKind.VEHICLE_LOST)
                assert lost.vehicle_id == "v1" and lost.source == "bridge-x"
                assert lost.detail == "silent for 1.0 s"
                link.emit_event("v1", LinkEvent.VEHICLE_BACK)
                await wait_until(h.connected)
            sub.undeclare()

    run(main())


def test_duplicate_vehicle_id_across_links_is_reported():
    async def main():
        with session_pair() as (link_side, _planner_side, _):
            a, b = MemoryLink(["v1"], uri="memory://a"), MemoryLink(["v1"], uri="memory://b")
            bridge = LinkBridge(link_side, [a, b], KEYS)
            await bridge.start()
            assert bridge.vehicle_ids == ["v1"]
            assert bridge.counters.dropped.get("duplicate_id") == 1
            await bridge.close()

    run(main())


def test_killed_link_process_marks_vehicles_lost_at_once():
    async def main():
        planner_side, ep = listening_session()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "gcs.bus.demo_link",
                "--connect",
                ep,
                "--prefix",
                KEYS.prefix,
                "--vehicles",
                "k1,k2",
                "--rate-hz",
                "20",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            # loss_timeout long: only liveliness can make the handles lost quickly.
            async with BusFleet(planner_side, KEYS, ["k1", "k2"], loss_timeout_s=3600.0) as fleet:
                await wait_until(
                    lambda: all(h.connected() for h in fleet.handles.values()), timeout_s=60.0
                )
                proc.send_signal(signal.SIGKILL)
                await asyncio.to_thread(proc.wait, 30)
                await wait_until(lambda: not any(h.connected() for h in fleet.handles.values()))
                assert all(not h.alive for h in fleet.handles.values())
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            planner_side.close()

    run(main(), timeout_s=100.0)
