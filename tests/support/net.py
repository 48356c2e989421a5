"""Free loopback ports (127.0.0.1 only), checked by binding.

The ports come from outside the kernel's ephemeral range (``ip_local_port_range``). A port the
OS hands out for ``bind(0)`` is free at that moment only: between the test picking it and the
process under test binding it, any socket bound to port 0 (a simulator's ``--local-port 0``, a
zenoh client's outgoing TCP connection) may be given the same number, and the process under test
then fails with "port already in use". A port outside the ephemeral range is never handed out so.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

__all__ = ["ephemeral_range", "free_tcp_port", "free_udp_port", "free_udp_range"]

_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_LOWEST = 10000  # below this: well-known and registered services a machine may run


def ephemeral_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (Linux's default where it cannot be read)."""
    try:
        low, high = (int(v) for v in _RANGE_FILE.read_text().split())
    except (OSError, ValueError):
        return 32768, 60999
    return low, high


def _candidates(count: int) -> tuple[int, int]:
    """The widest span of ports outside the ephemeral range that fits ``count`` ports."""
    low, high = ephemeral_range()
    below = (_LOWEST, low - count)
    above = (high + 1, 65535 - count + 1)
    return max((below, above), key=lambda span: span[1] - span[0])


def _bindable(kind: int, ports: range) -> bool:
    socks: list[socket.socket] = []
    try:
        for port in ports:
            k = socket.socket(socket.AF_INET, kind)
            socks.append(k)
            k.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        for k in socks:
            k.close()


def _os_chosen(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_range(kind: int, count: int, attempts: int = 200) -> list[int]:
    first, last = _candidates(count)
    rng = random.Random()
    for _ in range(attempts):
        # A machine whose ephemeral range covers every port leaves only the racy way.
        base = rng.randint(first, last) if first <= last else _os_chosen(kind)
        if base + count > 65536:
            continue
        if _bindable(kind, range(base, base + count)):
            return list(range(base, base + count))
    raise RuntimeError(f"no {count} consecutive free ports on 127.0.0.1 after {attempts} tries")


def free_udp_port() -> int:
    return _free_range(socket.SOCK_DGRAM, 1)[0]


def free_tcp_port() -> int:
    return _free_range(socket.SOCK_STREAM, 1)[0]


def free_udp_range(count: int, attempts: int = 200) -> list[int]:
    """``count`` consecutive free UDP ports, outside the ephemeral range."""
    return _free_range(socket.SOCK_DGRAM, count, attempts)
