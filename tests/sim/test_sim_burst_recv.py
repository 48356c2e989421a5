"""The simulator reads bursts of datagrams in one wake-up: every datagram of a burst from a real
UDP socket on 127.0.0.1 is handled, garbage among them is counted and dropped, and a ground
station that goes away does not make anything raise.

The ground station here is a plain blocking socket: a burst is sent in one go, before the
event loop runs again, so it is waiting in the simulator's receive buffer as a whole (small
enough to fit the OS's default buffer). Both receive paths (draining, and asyncio's datagram
transport with ``drain=False``) must behave the same.
"""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as M

from sim.mavlink import SimSwarm
from sim.mavlink import swarm as swarm_module
from tests.support.aio import run, until

pytestmark = pytest.mark.timeout(60)
N = 20
GARBAGE = [b"", b"\x00", b"\xfd\x09garbage", bytes(range(256)), b"\xfe" * 40]


class Ground:
    """A blocking UDP socket for bursts, read without blocking: counts COMMAND_ACKs by system."""

    def __init__(self, host: str = "127.0.0.1") -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.host = host
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser.robust_parsing = True
        self.acks: dict[int, int] = {}
        self.heard = 0

    def command(self, sysid: int) -> bytes:
        """REQUEST_MESSAGE(AUTOPILOT_VERSION) for ``sysid``: harmless, always ACKed."""
        return M.MAVLink_command_long_message(
            sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(self.mav)

    def send(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, (self.host, port))

    def poll(self) -> None:
        self.sock.setblocking(False)
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            self.heard += 1
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_ACK" and msg.command == M.MAV_CMD_REQUEST_MESSAGE:
                    sid = msg.get_srcSystem()
                    self.acks[sid] = self.acks.get(sid, 0) + 1
        self.sock.setblocking(True)

    def acked(self) -> int:
        self.poll()
        return sum(self.acks.values())

    def close(self) -> None:
        self.sock.close()


def _swarm(ground: Ground, *, shared: bool, drain: bool, host: str = "127.0.0.1") -> SimSwarm:
    positions = [[2.0 * i, 0.0, 0.0] for i in range(N)]
    return SimSwarm(positions, gcs_host=host, local_host=host, local_base_port=0,
                    gcs_ports=[ground.port] if shared else [ground.port] * N,
                    shared_port=shared, drain=drain, telemetry_hz=2.0, physics_hz=50.0)


def _burst(ground: Ground, swarm: SimSwarm, rounds: int, garbage: bool) -> int:
    """Send ``rounds`` commands to every vehicle in one go (garbage between them); returns the
    number of datagrams sent."""
    ports = [ep.local_port for ep in swarm.endpoints()]
    sent = 0
    for r in range(rounds):
        for i, sid in enumerate(swarm.core.system_ids):
            ground.send(ground.command(sid), ports[i])
            sent += 1
            if garbage and i % 4 == r % 4:
                ground.send(GARBAGE[(i + r) % len(GARBAGE)], ports[i])
                sent += 1
    return sent


@pytest.mark.parametrize("drain", [True, False], ids=["drain", "asyncio"])
@pytest.mark.parametrize("shared", [True, False], ids=["shared-port", "per-vehicle"])
def test_every_datagram_of_a_burst_is_handled(shared: bool, drain: bool) -> None:
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=shared, drain=drain)
        try:
            await swarm.start()
            assert all((s.sock is not None) == drain for s in swarm._sockets)  # the path tested
            sent = _burst(ground, swarm, rounds=3, garbage=False)
            await until(lambda: ground.acked() == 3 * N, 15.0, "an ACK for every command")
            assert swarm.counters.datagrams_in == sent
            assert ground.acks == {sid: 3 for sid in swarm.core.system_ids}
            assert swarm.counters.handler_errors == 0
            assert swarm.parse_counters()["bad_frames"] == 0
        finally:
            await swarm.close()
            ground.close()

    run(scenario())


@pytest.mark.parametrize("drain", [True, False], ids=["drain", "asyncio"])
def test_garbage_in_a_burst_is_counted_and_dropped(drain: bool) -> None:
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=drain)
        try:
            await swarm.start()
            sent = _burst(ground, swarm, rounds=4, garbage=True)
            assert sent > 4 * N
            await until(lambda: ground.acked() == 4 * N, 15.0, "an ACK for every command")
            await until(lambda: swarm.counters.datagrams_in == sent, 5.0, "every datagram read")
            assert swarm.parse_counters()["bad_frames"] > 0
            assert swarm.parse_counters()["messages"] == 4 * N
            assert swarm.counters.handler_errors == 0
        finally:
            await swarm.close()
            ground.close()

    run(scenario())


def test_a_burst_larger_than_one_wake_up_is_read_over_several(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(swarm_module, "MAX_BURST", 7)

    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=True)
        try:
            await swarm.start()
            sent = _burst(ground, swarm, rounds=5, garbage=True)
            await until(lambda: ground.acked() == 5 * N, 15.0, "an ACK for every command")
            await until(lambda: swarm.counters.datagrams_in == sent, 5.0, "every datagram read")
        finally:
            await swarm.close()
            ground.close()

    run(scenario())


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback here")
def test_a_burst_over_ipv6_is_handled() -> None:
    async def scenario() -> None:
        ground = Ground("::1")
        swarm = _swarm(ground, shared=True, drain=True, host="::1")
        try:
            await swarm.start()
            _burst(ground, swarm, rounds=2, garbage=True)
            await until(lambda: ground.acked() == 2 * N, 15.0, "an ACK for every command")
        finally:
            await swarm.close()
            ground.close()

    run(scenario())


@pytest.mark.parametrize("drain", [True, False], ids=["drain", "asyncio"])
def test_a_ground_station_that_goes_away_does_not_raise(drain: bool) -> None:
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=drain)
        try:
            await swarm.start()
            _burst(ground, swarm, rounds=1, garbage=False)
            await until(lambda: ground.acked() == N, 15.0, "an ACK for every command")
            port = swarm.endpoints()[0].local_port
            # Gone: replies and telemetry now go to a closed port (ICMP port unreachable).
            ground.close()
            out = swarm.counters.datagrams_out
            await until(lambda: swarm.counters.datagrams_out + swarm.counters.send_errors
                        > out + 5, 15.0, "telemetry sent on to the closed port")
            # Ask for replies to the closed port too, from a socket that is gone at once.
            gone = Ground()
            for sid in swarm.core.system_ids:
                gone.send(gone.command(sid), port)
            gone.close()
            await until(lambda: swarm.counters.datagrams_in >= 2 * N, 5.0, "the second burst")
            for _ in range(20):
                await asyncio.sleep(0.01)
            # The swarm still works for a ground station that comes back.
            back = Ground()
            try:
                for sid in swarm.core.system_ids:
                    back.send(back.command(sid), port)
                await until(lambda: back.acked() == N, 15.0, "ACKs to the new ground station")
            finally:
                back.close()
            assert swarm.counters.tick_errors == 0
            assert swarm.counters.handler_errors == 0
        finally:
            await swarm.close()
            await swarm.close()  # idempotent

    run(scenario())


def test_close_releases_the_port_and_stops_reading() -> None:
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=True)
        await swarm.start()
        port = swarm.endpoints()[0].local_port
        await swarm.close()
        seen = swarm.counters.datagrams_in
        ground.send(ground.command(1), port)
        for _ in range(10):
            await asyncio.sleep(0.01)
        assert swarm.counters.datagrams_in == seen
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
            again.bind(("127.0.0.1", port))  # the port is free again
        ground.close()

    run(scenario())


def _setpoint(ground: Ground, sysid: int, x: float) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED (position only, local NED) for ``sysid``."""
    return M.MAVLink_set_position_target_local_ned_message(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, x, -x, -2.0,
        0, 0, 0, 0, 0, 0, 0, 0).pack(ground.mav)


def _packed(frames: list[bytes], limit: int) -> list[bytes]:
    out: list[bytes] = []
    for frame in frames:
        if out and len(out[-1]) + len(frame) <= limit:
            out[-1] += frame
        else:
            out.append(frame)
    return out


@pytest.mark.parametrize("limit", [1400, 60_000], ids=["1400B", "60kB"])
@pytest.mark.parametrize("drain", [True, False], ids=["drain", "asyncio"])
def test_every_frame_of_packed_setpoint_datagrams_reaches_its_vehicle(
    drain: bool, limit: int
) -> None:
    """A link that batches a step's set points for one shared-port address sends many frames
    per datagram (~1400 B, or up to a UDP datagram's 64 KiB): every frame reaches its vehicle,
    in order, and the last one is the set point each vehicle keeps."""
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=drain)
        try:
            await swarm.start()
            port = swarm.endpoints()[0].local_port
            rounds = 40 if limit > 10_000 else 3
            frames = [_setpoint(ground, sid, 0.5 * r + 0.01 * sid)
                      for r in range(rounds) for sid in swarm.core.system_ids]
            datagrams = _packed(frames, limit)
            assert len(datagrams) < len(frames) and max(map(len, datagrams)) <= limit
            for data in datagrams:
                ground.send(data, port)
            want = rounds * N
            await until(lambda: sum(v.counters.setpoints for v in swarm.core.vehicles) == want,
                        15.0, "every set point of every datagram")
            assert swarm.counters.datagrams_in == len(datagrams)
            assert swarm.parse_counters() == {"messages": want, "bad_frames": 0, "resets": 0}
            last = 0.5 * (rounds - 1)
            for sid in swarm.core.system_ids:
                v = swarm.vehicle(sid)
                assert v.counters.setpoints == rounds
                assert v.counters.setpoints_rejected == 0
                # local NED x (north) -> world ENU y, from the vehicle's EKF origin (its start)
                assert v.setpoint is not None
                assert v.setpoint.position[1] == pytest.approx(
                    v.ekf_origin[1] + last + 0.01 * sid)
            assert swarm.counters.handler_errors == 0
        finally:
            await swarm.close()
            ground.close()

    run(scenario())


def test_a_datagram_after_a_large_one_is_read_whole() -> None:
    """The draining path reads into one kept buffer: a small datagram after a large one is
    exactly itself (nothing of the large one left behind), and both are handled."""
    async def scenario() -> None:
        ground = Ground()
        swarm = _swarm(ground, shared=True, drain=True)
        try:
            await swarm.start()
            port = swarm.endpoints()[0].local_port
            big = b"".join(_setpoint(ground, 1 + k % N, 1.0) for k in range(600))
            assert len(big) > 30_000
            ground.send(big, port)
            ground.send(ground.command(2), port)
            await until(lambda: ground.acked() == 1, 15.0, "the ACK of the small datagram")
            assert swarm.parse_counters() == {"messages": 601, "bad_frames": 0, "resets": 0}
            assert sum(v.counters.setpoints for v in swarm.core.vehicles) == 600
        finally:
            await swarm.close()
            ground.close()

    run(scenario())
