"""The Crazyflie link (over cflib's UDP driver) flying simulated Crazyflies."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time

import numpy as np
import pytest

from links.base import CommandError, CommandTimeout, LandedState, LinkEvent
from links.clock import ManualClock
from links.crazyflie import CrazyflieLink, register
from links.registry import LinkRegistry, LinkTarget, default_registry
from sim.crazyflie import CrazyflieSwarm
from tests.support.aio import run, until
from tests.support.net import free_udp_port


def open_link(uri: str, vehicle_id: str = "cf1", **options) -> CrazyflieLink:
    reg = LinkRegistry()
    register(reg)
    link = reg.open(uri, [LinkTarget(vehicle_id)], **options)
    assert isinstance(link, CrazyflieLink)
    return link


class Events:
    def __init__(self, link: CrazyflieLink) -> None:
        self.seen: list[tuple[str, LinkEvent, str]] = []
        self._changed = asyncio.Event()
        link.on_event(self._on)

    def _on(self, vid: str, ev: LinkEvent, detail: str) -> None:
        self.seen.append((vid, ev, detail))
        self._changed.set()

    async def wait(self, ev: LinkEvent, count: int = 1, timeout: float = 5.0) -> None:
        async def until():
            while sum(1 for _, e, _ in self.seen if e == ev) < count:
                self._changed.clear()
                await self._changed.wait()

        await asyncio.wait_for(until(), timeout)


async def stream(vehicle, v, seconds: float, rate_hz: float = 20.0) -> None:
    for _ in range(round(seconds * rate_hz)):
        vehicle.set_velocity(np.asarray(v, dtype=float))
        await asyncio.sleep(1.0 / rate_hz)


def test_registry_and_options():
    reg = default_registry()
    assert reg.factories["udp"] is reg.factories["radio"]
    link = reg.open("radio://0/80/2M/E7E7E7E701", [LinkTarget("cf1")], log_period_ms=10)
    assert isinstance(link, CrazyflieLink) and link.options.log_period_ms == 10
    with pytest.raises(ValueError, match="exactly one vehicle"):
        reg.open("udp://127.0.0.1:1", [LinkTarget("a"), LinkTarget("b")])
    with pytest.raises(ValueError, match="keepalive_seconds"):
        reg.open("udp://127.0.0.1:1", [LinkTarget("a")], keepalive_seconds=0.1)
    with pytest.raises(ValueError, match="keepalive_s"):
        reg.open("udp://127.0.0.1:1", [LinkTarget("a")], keepalive_s=1.0)
    with pytest.raises(ValueError, match="log_period_ms"):
        reg.open("udp://127.0.0.1:1", [LinkTarget("a")], log_period_ms="fast")
    # The clock option takes a links.clock.Clock (as the MAVLink link's does) or a callable.
    clock = ManualClock(42.0)
    link = reg.open("udp://127.0.0.1:1", [LinkTarget("a")], clock=clock)
    assert isinstance(link, CrazyflieLink) and link.clock() == 42.0
    with pytest.raises(ValueError, match="option clock"):
        reg.open("udp://127.0.0.1:1", [LinkTarget("a")], clock=42.0)


def test_link_flies_a_crazyflie_and_rides_out_a_planner_stall():
    async def scenario():
        async with CrazyflieSwarm([[1.0, 2.0, 0.0]], base_port=0) as swarm:
            link = open_link(swarm.uris()[0], origin_enu=(10.0, 20.0, 0.0))
            events = Events(link)
            await link.start()
            try:
                await events.wait(LinkEvent.VEHICLE_SEEN)
                v = link.vehicles()["cf1"]
                await until(lambda: v.telemetry() is not None, what="telemetry")
                tel = v.telemetry()
                assert tel.position == pytest.approx([11.0, 22.0, 0.0])
                assert tel.battery_v == pytest.approx(4.2, abs=0.02)
                assert tel.autopilot == "crazyflie" and tel.armed
                assert tel.landed == LandedState.ON_GROUND and tel.mode == "IDLE"
                await v.arm()

                await v.takeoff(0.5)
                assert swarm.positions()[0, 2] == pytest.approx(0.5, abs=0.06)
                await until(lambda: v.telemetry().landed == LandedState.IN_AIR)

                await v.start_velocity_control()
                await stream(v, [0.5, 0.0, 0.0], 1.0)
                x_moved = swarm.positions()[0, 0] - 1.0
                assert x_moved > 0.2
                assert v.telemetry().velocity[0] == pytest.approx(0.53, abs=0.1)

                await asyncio.sleep(2.5)  # the planner stalls: no set points for 2.5 s
                s = swarm.status(0)
                assert s.motors_on and s.level_out_events == 0 and s.cut_events == 0
                assert np.linalg.norm(s.velocity) < 0.05  # the keep-alive hovers it
                assert abs(s.position[2] - 0.5) < 0.1

                await stream(v, [0.0, 0.3, 0.0], 0.5)  # the planner resumes
                await v.hold()
                assert v.telemetry().mode in ("VELOCITY", "HOLD")
                await v.takeoff(0.8)  # in the air: climbs to 0.8 m above the take-off point
                assert swarm.positions()[0, 2] == pytest.approx(0.8, abs=0.06)
                await v.land()
                s = swarm.status(0)
                assert not s.motors_on and s.position[2] < 0.05
                assert s.level_out_events == 0 and s.cut_events == 0
                await until(lambda: v.telemetry().landed == LandedState.ON_GROUND)
                await until(lambda: v.telemetry().position[2] < 0.01, what="on the floor")
                c = link.counters()
                assert c.messages_in > 50 and c.messages_out > 20 and c.extra["log_packets"] > 50
                assert c.extra["keepalive_resent"] > 0 and c.extra["keepalive_hover"] > 5
            finally:
                await link.close()

    run(scenario())


def test_keepalive_survives_a_blocked_event_loop():
    """The simulator runs on its own thread and loop; the link's loop blocks for 1.2 s."""
    ready = threading.Event()
    box: dict[str, object] = {}

    def serve():
        async def main():
            async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0) as swarm:
                box["swarm"], box["stop"] = swarm, asyncio.Event()
                box["loop"] = asyncio.get_running_loop()
                ready.set()
                await box["stop"].wait()

        asyncio.run(main())

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    assert ready.wait(10)
    swarm: CrazyflieSwarm = box["swarm"]

    async def scenario():
        link = open_link(swarm.uris()[0])
        await link.start()
        try:
            v = link.vehicles()["cf1"]
            await until(lambda: v.telemetry() is not None)
            await v.takeoff(0.4)
            await v.start_velocity_control()
            await stream(v, [0.2, 0.0, 0.0], 0.5)
            time.sleep(1.2)  # a planner step that hogs the loop: no asyncio task runs
            s = swarm.status(0)
            assert s.level_out_events == 0 and s.motors_on
            await v.land()
        finally:
            await link.close()

    try:
        run(scenario())
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        server.join(10)


def test_silent_crazyflie_is_reported_lost_then_back():
    async def scenario():
        async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0) as swarm:
            link = open_link(swarm.uris()[0], loss_timeout_s=0.5)
            events = Events(link)
            await link.start()
            try:
                v = link.vehicles()["cf1"]
                assert v.connected()
                swarm.silence(0)
                await events.wait(LinkEvent.VEHICLE_LOST)
                assert not v.connected()
                with pytest.raises(CommandError, match="not connected"):
                    await v.takeoff(0.5)
                swarm.silence(0, False)
                await events.wait(LinkEvent.VEHICLE_BACK)
                assert v.connected()
            finally:
                await link.close()

    run(scenario())


def test_powered_off_crazyflie_is_lost_through_cflib():
    async def scenario():
        async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0) as swarm:
            link = open_link(swarm.uris()[0], loss_timeout_s=5.0)
            events = Events(link)
            await link.start()
            try:
                swarm.power_off(0)  # ICMP port unreachable: cflib's driver reports a link error
                await events.wait(LinkEvent.VEHICLE_LOST, timeout=3.0)
                lost = [d for _, e, d in events.seen if e == LinkEvent.VEHICLE_LOST]
                assert "refused" in lost[0].lower()
                with pytest.raises(CommandError):
                    await link.vehicles()["cf1"].takeoff(0.5)
            finally:
                await link.close()

    run(scenario())


def test_emergency_stop_disarm_and_refusals():
    async def scenario():
        async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0) as swarm:
            link = open_link(swarm.uris()[0])
            await link.start()
            try:
                v = link.vehicles()["cf1"]
                await until(lambda: v.telemetry() is not None)
                with pytest.raises(CommandError, match="take off first"):
                    await v.start_velocity_control()
                with pytest.raises(CommandError, match="not flying"):
                    await v.hold()
                await v.disarm()
                assert not swarm.status(0).armed
                await until(lambda: not v.telemetry().armed)
                with pytest.raises(CommandError, match="cannot fly"):
                    await v.takeoff(0.5)
                await v.arm()
                await until(lambda: v.telemetry().armed)

                await v.takeoff(0.5)
                await v.start_velocity_control()
                await stream(v, [0.2, 0.0, 0.0], 0.3)
                await v.emergency_stop()
                s = swarm.status(0)
                assert s.locked and not s.motors_on
                await until(lambda: v.telemetry().mode == "EMERGENCY")
                await until(lambda: not v.telemetry().armed)
                v.set_velocity(np.array([1.0, 0.0, 0.0]))  # ignored, never raises
                with pytest.raises(CommandError, match="emergency"):
                    await v.takeoff(0.5)
                await until(lambda: swarm.positions()[0, 2] == 0.0, what="the fall")
            finally:
                await link.close()

    run(scenario())


def test_connect_failures_raise_typed_errors():
    async def scenario():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as mute:
            mute.bind(("127.0.0.1", 0))  # a socket that never answers
            link = open_link(f"udp://127.0.0.1:{mute.getsockname()[1]}", connect_timeout_s=1.0)
            with pytest.raises(CommandTimeout, match="no full connection"):
                await link.start()
            await link.close()
        port = free_udp_port()  # nobody listens there: ICMP port unreachable
        link = open_link(f"udp://127.0.0.1:{port}", connect_timeout_s=3.0)
        with pytest.raises(CommandError, match="refused"):
            await link.start()
        await link.close()

    run(scenario())


def test_several_crazyflies_fly_at_once():
    async def scenario():
        positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
        async with CrazyflieSwarm(positions, base_port=0) as swarm:
            links = [open_link(u, f"cf{i}") for i, u in enumerate(swarm.uris())]
            await asyncio.gather(*(link.start() for link in links))
            try:
                vs = [link.vehicles()[f"cf{i}"] for i, link in enumerate(links)]
                await until(lambda: all(v.telemetry() is not None for v in vs))
                await asyncio.gather(*(v.takeoff(0.3 + 0.2 * i) for i, v in enumerate(vs)))
                assert swarm.positions()[:, 2] == pytest.approx([0.3, 0.5, 0.7], abs=0.06)
                await asyncio.gather(*(v.start_velocity_control() for v in vs))
                for _ in range(10):
                    for i, v in enumerate(vs):
                        v.set_velocity(np.array([0.0, 0.2 * (i + 1), 0.0]))
                    await asyncio.sleep(0.05)
                ys = swarm.positions()[:, 1]
                assert ys[0] < ys[1] < ys[2]
                await asyncio.gather(*(v.land() for v in vs))
                assert not any(swarm.status(i).motors_on for i in range(3))
            finally:
                with contextlib.suppress(Exception):
                    await asyncio.gather(*(link.close() for link in links))

    run(scenario())


def test_toc_cache_makes_the_second_connection_skip_the_toc_download(tmp_path):
    async def scenario():
        async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0) as swarm:
            fw = swarm.firmwares[0]
            for attempt in range(2):
                before = fw.counters["port5"] + fw.counters["port2"]
                link = open_link(swarm.uris()[0], toc_cache_dir=str(tmp_path))
                await link.start()
                await link.close()
                requests = fw.counters["port5"] + fw.counters["port2"] - before
                if attempt == 0:
                    first = requests
            assert requests < first - len(fw.log.toc)  # no TOC items asked for again

    run(scenario())
