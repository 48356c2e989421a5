"""Frames to one address share datagrams (links.mavlink.packing): the packer alone, then a
real link on loopback whose vehicles all sit behind one UDP port, as a simulator shard's do."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.clock import ManualClock
from links.mavlink import open_mavlink_link
from links.mavlink.outputs import Transmit, TxKind
from links.mavlink.packing import PACKED_DATAGRAM_BYTES, DatagramPacker
from links.registry import LinkTarget
from tests.support.aio import run, until

A, B = ("127.0.0.1", 1), ("127.0.0.1", 2)


def tx(data: bytes, *addrs) -> Transmit:
    return Transmit(data, tuple(addrs), TxKind.SETPOINT)


def test_packer_keeps_each_address_in_order_within_the_limit() -> None:
    packer = DatagramPacker(limit=10)
    items = [tx(b"aaaa", A), tx(b"bbbb", B), tx(b"cccc", A), tx(b"dddd", A), tx(b"ee", B)]
    assert all(packer.add(t) for t in items)
    sent: list[tuple[bytes, tuple]] = []
    reported: list[tuple[Transmit, bool]] = []
    packer.send(lambda data, addr: sent.append((data, addr)) or addr == A,
                lambda t, ok: reported.append((t, ok)))
    assert sent == [(b"aaaacccc", A), (b"dddd", A), (b"bbbbee", B)]
    assert sorted(id(t) for t, _ in reported) == sorted(id(t) for t in items)
    assert all(ok == (t.addrs[0] == A) for t, ok in reported)  # each its datagram's outcome
    assert not packer and (packer.datagrams, packer.frames) == (3, 5)


def test_packer_leaves_many_address_sends_alone_and_sends_oversized_frames_whole() -> None:
    packer = DatagramPacker(limit=4)
    assert not packer.add(tx(b"x", A, B)) and not packer.add(tx(b"x"))
    assert packer.add(tx(b"0123456789", A)) and packer.add(tx(b"z", A))
    sent: list[bytes] = []
    packer.send(lambda data, addr: sent.append(data) or True, lambda t, ok: None)
    assert sent == [b"0123456789", b"z"]
    with pytest.raises(ValueError):
        DatagramPacker(limit=0)


def test_a_batch_of_set_points_to_one_shared_port_leaves_in_few_datagrams() -> None:
    n = 40

    async def scenario() -> None:
        link = open_mavlink_link("udpin://127.0.0.1:0",
                                 [LinkTarget(f"v{i}", i) for i in range(1, n + 1)],
                                 clock=ManualClock())  # no timers: no resends
        far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # every vehicle's one port
        far.bind(("127.0.0.1", 0))
        far.setblocking(False)
        try:
            async with link:
                for i in range(1, n + 1):
                    hb = mavlink.MAVLink(None, srcSystem=i, srcComponent=1).heartbeat_encode(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
                    far.sendto(hb.pack(mavlink.MAVLink(None, srcSystem=i, srcComponent=1)),
                               link.local_address)
                handles = link.vehicles()
                await until(lambda: all(h.telemetry() is not None for h in handles.values()),
                            what="every vehicle heard")
                await asyncio.sleep(0.1)
                drain(far)  # (what the link sent on hearing them)

                def setpoints() -> tuple[list[bytes], dict[int, int]]:
                    datagrams = drain(far)
                    parser = mavlink.MAVLink(None)
                    got: dict[int, int] = {}
                    for d in datagrams:
                        for m in parser.parse_buffer(d) or []:
                            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                                got[m.target_system] = got.get(m.target_system, 0) + 1
                    return datagrams, got

                with link.batched():
                    for k, h in enumerate(handles.values()):
                        h.set_velocity(np.array([0.01 * k, 0.0, 0.0]))
                await asyncio.sleep(0.2)
                datagrams, got = setpoints()
                assert got == {i: 1 for i in range(1, n + 1)}  # each vehicle its set point
                frame = 12 + 53  # MAVLink 2 header + checksum, and the message
                assert len(datagrams) <= -(-n * frame // PACKED_DATAGRAM_BYTES) + 1
                assert all(len(d) <= PACKED_DATAGRAM_BYTES for d in datagrams)

                for h in handles.values():  # no block: each set point leaves at once
                    h.set_velocity(np.array([0.1, 0.0, 0.0]))
                await asyncio.sleep(0.2)
                datagrams, got = setpoints()
                assert got == {i: 1 for i in range(1, n + 1)} and len(datagrams) >= n
        finally:
            far.close()

    run(scenario())


def drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65536))
        except BlockingIOError:
            return out
