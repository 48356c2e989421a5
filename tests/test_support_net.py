"""The test helpers' free ports never come from the kernel's ephemeral range."""

from __future__ import annotations

import socket

import pytest

from tests.support.net import ephemeral_range, free_tcp_port, free_udp_port, free_udp_range

LOW, HIGH = ephemeral_range()
pytestmark = pytest.mark.skipif(LOW <= 10000 and HIGH >= 65535 - 9,
                                reason="the ephemeral range covers every port here")


def test_free_ports_are_bindable_and_outside_the_ephemeral_range() -> None:
    ports = [free_udp_port(), free_tcp_port(), *free_udp_range(9)]
    assert all(not LOW <= p <= HIGH for p in ports), (ports, LOW, HIGH)
    block = free_udp_range(9)
    assert block == list(range(block[0], block[0] + 9))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", block[0]))  # free when handed out


def test_an_ephemeral_bind_never_lands_on_a_handed_out_range() -> None:
    """The race of a CI failure: a simulator's ``--local-port 0`` took a link's chosen port."""
    block = set(free_udp_range(4))
    socks = []
    try:
        for _ in range(200):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", 0))
            assert s.getsockname()[1] not in block
    finally:
        for s in socks:
            s.close()
