"""Free loopback ports (127.0.0.1 only), checked by binding."""

from __future__ import annotations

import socket

__all__ = ["free_tcp_port", "free_udp_port", "free_udp_range"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_range(count: int, attempts: int = 100) -> list[int]:
    """``count`` consecutive free UDP ports from an OS-chosen start."""
    for _ in range(attempts):
        base = free_udp_port()
        if base + count > 65535:
            continue
        socks: list[socket.socket] = []
        try:
            for port in range(base, base + count):
                k = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(k)
                k.bind(("127.0.0.1", port))
            return list(range(base, base + count))
        except OSError:
            continue
        finally:
            for k in socks:
                k.close()
    raise RuntimeError(f"no {count} consecutive free UDP ports on 127.0.0.1")
