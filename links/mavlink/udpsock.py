"""A UDP socket on the event loop that reads every waiting datagram per wake-up (asyncio).

asyncio's datagram transport reads one datagram per selector wake-up and hands it on alone, so
a link serving hundreds of vehicles pays a ``select`` call, a callback dispatch and a
downstream flush for each of thousands of datagrams a second. :class:`DrainingUdp` watches the
socket with ``loop.add_reader`` and, when it is readable, reads up to :data:`MAX_BATCH`
datagrams in one go and hands them to the receiver together (its ``datagrams_received`` when
it has one, else ``datagram_received`` for each): one wake-up, one clock reading, one flush.

Sending goes straight to ``socket.sendto``; only when the OS buffer is full (``EAGAIN``) are
the bytes queued (at most :data:`MAX_BACKLOG` bytes, beyond that the send fails) and written
when the socket is writable again, as asyncio's transport does. Errors an unconnected UDP socket
reports (ICMP port unreachable from a vehicle that went away) are logged at debug level and
ignored.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import socket
from collections.abc import Hashable

__all__ = ["MAX_BACKLOG", "MAX_BATCH", "DrainingUdp"]

log = logging.getLogger(__name__)

MAX_BATCH = 256  # datagrams read per wake-up at most (others wait for the next one)
MAX_BACKLOG = 1 << 20  # bytes queued while the OS send buffer is full, at most
RECV_SIZE = 65536


class DrainingUdp:
    """A bound, non-blocking UDP socket read in batches and written without a transport.

    Args:
        loop: the running event loop (a selector loop: ``add_reader`` must work).
        sock: the bound, non-blocking socket (owned from now on: :meth:`close` closes it).
        receiver: gets ``datagrams_received([(data, addr), ...])`` or, without that method,
            ``datagram_received(data, addr)`` per datagram.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, sock: socket.socket, receiver: object):
        self._loop = loop
        self._sock = sock
        self._fd = sock.fileno()
        self._batch = getattr(receiver, "datagrams_received", None)
        self._single = getattr(receiver, "datagram_received", None)
        self._backlog: collections.deque[tuple[bytes, Hashable]] = collections.deque()
        self._backlog_bytes = 0
        self._closed = False
        self.send_errors = 0
        loop.add_reader(self._fd, self._readable)  # raises NotImplementedError on proactors

    def is_closing(self) -> bool:
        return self._closed

    def _readable(self) -> None:
        recv = self._sock.recvfrom
        got: list[tuple[bytes, Hashable]] = []
        for _ in range(MAX_BATCH):
            try:
                got.append(recv(RECV_SIZE))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # ICMP errors surface here on Linux
                log.debug("udp receive error: %s", e)
                break
        if not got:
            return
        if self._batch is not None:
            self._batch(got)
        elif self._single is not None:
            for data, addr in got:
                self._single(data, addr)

    def sendto(self, data: bytes, addr: Hashable) -> bool:
        """Hand ``data`` to the OS (or queue it while the buffer is full); False if dropped."""
        if self._closed:
            return False
        if not self._backlog:
            try:
                self._sock.sendto(data, addr)  # type: ignore[arg-type]
                return True
            except (BlockingIOError, InterruptedError):
                pass
            except (OSError, ValueError, TypeError) as e:
                self.send_errors += 1
                log.debug("udp send to %s failed: %s", addr, e)
                return False
        if self._backlog_bytes + len(data) > MAX_BACKLOG:
            self.send_errors += 1
            return False
        if not self._backlog:
            self._loop.add_writer(self._fd, self._writable)
        self._backlog.append((data, addr))
        self._backlog_bytes += len(data)
        return True

    def _writable(self) -> None:
        q = self._backlog
        while q:
            data, addr = q[0]
            try:
                self._sock.sendto(data, addr)  # type: ignore[arg-type]
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self.send_errors += 1
                log.debug("udp send to %s failed: %s", addr, e)
            q.popleft()
            self._backlog_bytes -= len(data)
        self._loop.remove_writer(self._fd)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._loop.remove_reader(self._fd)
        if self._backlog:
            self._loop.remove_writer(self._fd)
            self._backlog.clear()
        self._sock.close()
