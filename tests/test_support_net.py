"""The test helpers' free ports never come from the kernel's ephemeral range, where a process
binding port 0 (a simulator's ``--local-port 0``) could be given one before its user binds it."""

from __future__ import annotations

import socket

import pytest

from tests.support.net import ephemeral_range, free_tcp_port, free_udp_port, free_udp_range


def test_free_ports_are_bindable_and_outside_the_ephemeral_range() -> None:
    low, high = ephemeral_range()
    if low < 10000 + 9 and high > 65535 - 9:
        pytest.skip("the ephemeral range covers every port here")
    ports = [free_udp_port(), free_tcp_port(), *free_udp_range(9)]
    assert all(not low <= p <= high for p in ports), (ports, low, high)
    block = free_udp_range(9)
    assert block == list(range(block[0], block[0] + 9))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", block[0]))  # free when handed out
