"""MAVLink 2 signing on the simulated PX4 vehicles, over real loopback UDP.

The ground station here is pymavlink and a socket: it signs with pymavlink's signer (or not, or
badly), and checks the vehicle's signatures with the link's rules. What a vehicle with a key
must do: sign everything, act only on validly signed frames (unsigned, forged and replayed
commands do nothing), follow only a ground station it accepted, and take a new key from
SETUP_SIGNING only when the key it has signed it.
"""

from __future__ import annotations

import asyncio
import io
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from links.mavlink.signing import SigningKey, SigningState, timestamp_at, write_key_file
from sim.mavlink import SimOptions, SimSwarm, run_sim
from tests.support.aio import run, until

M = mavlink
pytestmark = pytest.mark.timeout(60)
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


class Ground(asyncio.DatagramProtocol):
    """A ground station socket on 127.0.0.1: signs with ``key`` (pymavlink), hears everything,
    keeps the raw frames."""

    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.heard: list[M.MAVLink_message] = []
        self.transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, key: SigningKey | None = None) -> Ground:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(cls, local_addr=("127.0.0.1", 0))
        proto.sign_with(key)
        return proto

    def sign_with(self, key: SigningKey | None, link_id: int = 0) -> None:
        s = self.mav.signing
        s.secret_key = key.secret if key else None
        s.sign_outgoing = key is not None
        s.link_id = link_id
        s.timestamp = max(s.timestamp, timestamp_at(time.time()))

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.heard.extend(
            m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"
        )

    @property
    def port(self) -> int:
        return self.transport.get_extra_info("sockname")[1]

    def frame(self, msg: M.MAVLink_message) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def raw(self, data: bytes, port: int) -> None:
        self.transport.sendto(data, ("127.0.0.1", port))

    def arm(self, arm: bool = True) -> bytes:
        return self.frame(
            M.MAVLink_command_long_message(1, 1, ARM, 0, float(arm), 0, 0, 0, 0, 0, 0)
        )

    def of(self, kind: str) -> list[M.MAVLink_message]:
        return [m for m in self.heard if m.get_type() == kind]

    def close(self) -> None:
        self.transport.close()


def _armed(ground: Ground) -> bool:
    hb = ground.of("HEARTBEAT")
    return bool(hb) and bool(hb[-1].base_mode & ARMED)


def test_a_keyed_vehicle_signs_and_acts_only_on_valid_signatures() -> None:
    async def scenario():
        key = SigningKey.generate()
        ground = await Ground.open(key)
        rogue = await Ground.open(None)
        swarm = SimSwarm(
            [[0, 0, 0]],
            [1],
            gcs_ports=[ground.port],
            local_base_port=0,
            position_ready_s=0.2,
            signing_keys=[key],
        )
        async with swarm:
            port = swarm.endpoints()[0].local_port
            await until(lambda: ground.of("LOCAL_POSITION_NED"), what="telemetry")
            checker = SigningState(key)
            heard = ground.heard[:50]
            assert heard and all(
                checker.verify(bytes(m.get_msgbuf()), m.get_msgId(), 1, 1) is None for m in heard
            )
            # Unsigned, forged and wrongly keyed ARM commands do nothing.
            rogue.raw(rogue.arm(), port)
            genuine = ground.arm()
            ground.raw(genuine[:-6] + bytes(6), port)  # the signature zeroed
            other = await Ground.open(SigningKey.generate())
            other.raw(other.arm(), port)
            await asyncio.sleep(0.3)
            assert not swarm.vehicle(1).armed and not rogue.heard and not other.heard
            c = swarm.signing_counters()
            assert (c["unsigned_refused"], c["bad_signature"]) == (1, 2)
            # The rogue's datagram did not redirect the telemetry either.
            assert swarm._sockets[0].remote == ("127.0.0.1", ground.port)
            ground.raw(genuine, port)
            await until(lambda: swarm.vehicle(1).armed, what="armed by a signed command")
            ground.raw(ground.arm(False), port)
            await until(lambda: not swarm.vehicle(1).armed, what="disarmed")
            ground.raw(genuine, port)  # the same ARM again: a replay
            await until(lambda: swarm.signing_counters()["replayed"] == 1, what="the replay")
            assert not swarm.vehicle(1).armed
            other.close()
        ground.close()
        rogue.close()

    run(scenario())


def test_setup_signing_installs_rotates_and_clears_a_key() -> None:
    async def scenario():
        ground = await Ground.open(None)
        swarm = SimSwarm(
            [[0, 0, 0], [1, 0, 0]],
            [1, 2],
            gcs_ports=[ground.port, ground.port],
            local_base_port=0,
            position_ready_s=0.2,
        )
        async with swarm:
            port1 = swarm.endpoints()[0].local_port
            first, second = SigningKey.generate(), SigningKey.generate()

            def setup(target: int, key: bytes) -> bytes:
                return ground.frame(
                    M.MAVLink_setup_signing_message(target, 1, list(key), timestamp_at(time.time()))
                )

            ground.raw(setup(0, first.secret), port1)  # broadcast: refused
            ground.raw(setup(1, first.secret), port1)  # an unkeyed vehicle takes a key
            await until(lambda: swarm.signing[0].key == first, what="key")
            assert swarm.counters.setup_signing_refused == 1 and swarm.signing[1].key is None
            ground.raw(setup(1, second.secret), port1)  # unsigned, to a keyed vehicle: no
            await until(lambda: swarm.signing_counters()["unsigned_refused"] >= 1, what="refusal")
            assert swarm.signing[0].key == first
            ground.sign_with(first)
            ground.raw(setup(1, second.secret), port1)  # signed with its key: rotated
            await until(lambda: swarm.signing[0].key == second, what="rotation")
            ground.sign_with(second)
            ground.raw(setup(1, bytes(32)), port1)  # all zeros: signing off
            await until(lambda: swarm.signing[0].key is None, what="signing off")
            assert swarm.signing_counters()["keys_installed"] == 2
        ground.close()

    run(scenario())


def test_gcs_sim_signing_key_option(tmp_path) -> None:
    key = SigningKey.generate()
    path = write_key_file(tmp_path / "k.key", key)

    async def scenario() -> str:
        out, stop = io.StringIO(), asyncio.Event()
        task = asyncio.create_task(
            run_sim(
                SimOptions(vehicles=2, gcs_port=0, local_port=0, signing_keys=(str(path),)),
                stop=stop,
                out=out,
                freeze_gc=False,
            )
        )
        await until(lambda: "signing on" in out.getvalue(), what="the banner")
        stop.set()
        await task
        return out.getvalue()

    assert f"MAVLink signing on: key {key.fingerprint}" in run(scenario())
    path.chmod(0o640)
    with pytest.raises(ValueError, match="open to group or others"):
        run(
            run_sim(
                SimOptions(gcs_port=0, local_port=0, signing_keys=(str(path),)),
                stop=asyncio.Event(),
                out=io.StringIO(),
                freeze_gc=False,
            )
        )
