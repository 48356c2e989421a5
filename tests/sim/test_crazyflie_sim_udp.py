"""The simulated Crazyflie swarm on real loopback UDP, driven by a :class:`ManualClock`.

Simulated time moves only when the test moves it, so physics and log pacing are exact and a
test never waits in real time; the sockets stay real (OS-assigned ports on 127.0.0.1).
"""

from __future__ import annotations

import asyncio
import struct

import pytest

from links.clock import ManualClock
from sim.crazyflie import CrazyflieSwarm
from sim.crazyflie.crtp import Port, build, parse
from tests.support.aio import run, until

pytestmark = pytest.mark.timeout(60)
TICK_S = 0.005  # CrazyflieSwarm's default physics tick (200 Hz)
TAKEOFF = 7  # high-level commander: take off (group mask, height m, yaw, use current yaw, s)


class Client(asyncio.DatagramProtocol):
    """A bare CRTP-over-UDP client: records every packet it hears."""

    def __init__(self) -> None:
        self.heard: list[bytes] = []
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.DatagramTransport)
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.heard.append(data)


async def settle(rounds: int = 20) -> None:
    """Let the loop run what is ready, without moving simulated time."""
    for _ in range(rounds):
        await asyncio.sleep(0)


def test_physics_steps_only_as_simulated_time_moves_and_a_takeoff_flies() -> None:
    async def scenario() -> None:
        clock = ManualClock()
        loop = asyncio.get_running_loop()
        async with CrazyflieSwarm([[0.0, 0.0, 0.0]], base_port=0, clock=clock) as swarm:
            await settle()
            assert swarm.steps == 0  # no simulated time has passed
            await clock.run_for(0.5, TICK_S)
            assert swarm.steps == pytest.approx(0.5 / TICK_S, abs=1)
            assert swarm.skipped_s == 0.0

            transport, client = await loop.create_datagram_endpoint(
                Client, remote_addr=("127.0.0.1", swarm.ports[0])
            )
            try:
                body = struct.pack("<BBff?f", TAKEOFF, 0, 0.5, 0.0, True, 1.0)
                transport.sendto(build(Port.SETPOINT_HL, 0, body))
                await until(lambda: client.heard, what="the take-off reply")
                reply = parse(client.heard[0])
                assert reply.port == Port.SETPOINT_HL and reply.payload[0] == TAKEOFF
                assert reply.payload[3] == 0  # accepted
                await clock.run_for(2.5, TICK_S)
                assert swarm.positions()[0, 2] == pytest.approx(0.5, abs=0.03)
            finally:
                transport.close()

    run(scenario())
