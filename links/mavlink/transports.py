"""Transports of our own under the MAVLink codec (asyncio): UDP in/out, TCP client, serial.

A transport moves bytes and nothing else. It hands what it receives to a :class:`Receiver`
(the link): whole datagrams for UDP, chunks of a byte stream for TCP and serial, each with a
hashable *address* naming where they came from. ``send(data, addr)`` never blocks and never
raises; it returns False when the bytes could not be handed to the OS.

- ``udpin``: bound to HOST:PORT; replies go to the address given (the link passes the address
  each vehicle last sent from).
- ``udpout``: an ephemeral local port; everything goes to HOST:PORT (``fixed_peer``).
- ``tcp``: client; reconnects with back-off while the link is open (``fixed_peer``).
- ``serial``: pyserial, read through the event loop's file-descriptor watcher (POSIX); pyserial
  is imported when the link is created, so its absence is reported then, clearly.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import errno
import logging
import os
import socket
from collections.abc import Hashable
from types import ModuleType
from typing import Protocol

from links.mavlink.options import Endpoint
from links.mavlink.udpsock import DrainingUdp

__all__ = [
    "AddressInUse",
    "Receiver",
    "SerialTransport",
    "SerialUnavailable",
    "TcpTransport",
    "Transport",
    "UdpInTransport",
    "UdpOutTransport",
    "make_transport",
]

log = logging.getLogger(__name__)

Address = Hashable
TCP_WRITE_LIMIT = 256 * 1024  # bytes queued before we drop instead of buffering more
UDP_RCVBUF = 1 << 20


class Receiver(Protocol):
    def datagram_received(self, data: bytes, addr: Address) -> None: ...

    # Optional: ``datagrams_received(batch)``, several (data, addr) read in one wake-up.

    def stream_received(self, data: bytes, addr: Address) -> None: ...

    def stream_reset(self, addr: Address) -> None: ...


class SerialUnavailable(RuntimeError):
    """serial:// was asked for but pyserial is not installed."""


class Transport(abc.ABC):
    fixed_peer: bool = False  # every send goes to the same place (addr is ignored)
    datagrams: bool = False  # each send is one datagram (frames to one address may share one)

    def __init__(self) -> None:
        self.send_errors = 0

    @abc.abstractmethod
    async def open(self, receiver: Receiver) -> None: ...

    @abc.abstractmethod
    def send(self, data: bytes, addr: Address | None) -> bool: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @property
    def local_address(self) -> tuple | None:
        return None


async def _resolve(host: str, port: int) -> tuple[int, tuple]:
    loop = asyncio.get_running_loop()
    infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    if not infos:
        raise OSError(f"cannot resolve {host}:{port}")
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, receiver: Receiver) -> None:
        self.receiver = receiver

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.receiver.datagram_received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port-unreachable from a vehicle that went away: nothing to do.
        log.debug("udp error: %s", exc)


class AddressInUse(OSError):
    """A port the link must bind is taken; the message names it and what to do (no
    ``[Errno 98]`` prefix: it is printed to the user as is)."""

    def __str__(self) -> str:
        return str(self.strerror)


class _UdpBase(Transport):
    datagrams = True

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._transport: asyncio.DatagramTransport | None = None
        self._fast: DrainingUdp | None = None
        self._sock: socket.socket | None = None

    async def _open_socket(self, receiver: Receiver, family: int, bind: tuple) -> None:
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF)
            sock.bind(bind)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise AddressInUse(
                    exc.errno,
                    f"UDP port {bind[0]}:{bind[1]} of the link {self.endpoint.scheme}://"
                    f"{self.endpoint.host}:{self.endpoint.port} is already in use (another gcs "
                    "start, gcs link or simulator there?): stop that process or give the "
                    "vehicle another port in the mission",
                ) from None
            raise
        loop = asyncio.get_running_loop()
        self._sock = sock
        try:
            # Every waiting datagram per wake-up (links.mavlink.udpsock); asyncio's own
            # transport where the loop cannot watch a socket (a proactor loop).
            self._fast = DrainingUdp(loop, sock, receiver)
            return
        except NotImplementedError:
            self._fast = None
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _DatagramProtocol(receiver), sock=sock
        )

    def _sendto(self, data: bytes, addr: tuple) -> bool:
        fast = self._fast
        if fast is not None:
            errors = fast.send_errors
            ok = fast.sendto(data, addr)
            self.send_errors += fast.send_errors - errors
            return ok
        t = self._transport
        if t is None or t.is_closing():
            return False
        try:
            t.sendto(data, addr)
        except (OSError, ValueError, TypeError) as e:
            self.send_errors += 1
            log.debug("udp send to %s failed: %s", addr, e)
            return False
        return True

    @property
    def local_address(self) -> tuple | None:
        return self._sock.getsockname() if self._sock is not None else None

    async def close(self) -> None:
        if self._fast is not None:
            self._fast.close()
            self._fast = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class UdpInTransport(_UdpBase):
    """Bind HOST:PORT and listen; send to the address the link names."""

    async def open(self, receiver: Receiver) -> None:
        family, sockaddr = await _resolve(self.endpoint.host, self.endpoint.port)
        await self._open_socket(receiver, family, sockaddr)

    def send(self, data: bytes, addr: Address | None) -> bool:
        if addr is None:
            return False
        return self._sendto(data, addr)  # type: ignore[arg-type]


class UdpOutTransport(_UdpBase):
    """Send to HOST:PORT from an ephemeral port; receive whatever comes back to that port."""

    fixed_peer = True

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        self._remote: tuple | None = None

    async def open(self, receiver: Receiver) -> None:
        family, self._remote = await _resolve(self.endpoint.host, self.endpoint.port)
        bind = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
        await self._open_socket(receiver, family, bind)

    def send(self, data: bytes, addr: Address | None) -> bool:
        if self._remote is None:
            return False
        return self._sendto(data, self._remote)


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, receiver: Receiver, key: Address, lost: asyncio.Event) -> None:
        self.receiver = receiver
        self.key = key
        self.lost = lost

    def data_received(self, data: bytes) -> None:
        self.receiver.stream_received(data, self.key)

    def connection_lost(self, exc: Exception | None) -> None:
        self.lost.set()


class TcpTransport(Transport):
    """TCP client to HOST:PORT that reconnects (0.2 s doubling to 5 s) while open."""

    fixed_peer = True
    BACKOFF_MIN_S = 0.2
    BACKOFF_MAX_S = 5.0
    CONNECT_TIMEOUT_S = 2.0

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.key = ("tcp", endpoint.host, endpoint.port)
        self._transport: asyncio.Transport | None = None
        self._task: asyncio.Task | None = None
        self.connections = 0

    async def open(self, receiver: Receiver) -> None:
        """Try once to connect (returns either way), then keep reconnecting in the background."""
        first = asyncio.get_running_loop().create_future()
        self._task = asyncio.create_task(self._run(receiver, first), name=f"mavlink {self.key}")

        def crashed(task: asyncio.Task) -> None:
            if not first.done():
                if task.cancelled():
                    first.cancel()
                else:
                    first.set_exception(task.exception() or RuntimeError("tcp task ended"))

        self._task.add_done_callback(crashed)
        await asyncio.shield(first)

    async def _run(self, receiver: Receiver, first: asyncio.Future) -> None:
        loop = asyncio.get_running_loop()
        backoff = self.BACKOFF_MIN_S
        while True:
            lost = asyncio.Event()
            try:
                transport, _ = await asyncio.wait_for(
                    loop.create_connection(
                        lambda lost=lost: _StreamProtocol(receiver, self.key, lost),
                        self.endpoint.host,
                        self.endpoint.port,
                    ),
                    self.CONNECT_TIMEOUT_S,
                )
            except (OSError, asyncio.TimeoutError) as e:
                log.debug("tcp %s:%s: %s", self.endpoint.host, self.endpoint.port, e)
                if not first.done():
                    log.warning(
                        "tcp %s:%s not reachable yet (%s); retrying in the background",
                        self.endpoint.host,
                        self.endpoint.port,
                        e,
                    )
                    first.set_result(None)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, self.BACKOFF_MAX_S)
                continue
            receiver.stream_reset(self.key)
            self._transport = transport  # type: ignore[assignment]
            self.connections += 1
            backoff = self.BACKOFF_MIN_S
            if not first.done():
                first.set_result(None)
            try:
                await lost.wait()
            finally:
                self._transport = None
                transport.close()
            log.info(
                "tcp %s:%s: connection lost, reconnecting", self.endpoint.host, self.endpoint.port
            )
            await asyncio.sleep(self.BACKOFF_MIN_S)

    def send(self, data: bytes, addr: Address | None) -> bool:
        t = self._transport
        if t is None or t.is_closing():
            return False
        if t.get_write_buffer_size() > TCP_WRITE_LIMIT:
            self.send_errors += 1
            return False
        t.write(data)
        return True

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None


def _import_serial() -> ModuleType:
    try:
        # Imported here: pyserial is an optional dependency, needed by serial:// links only.
        import serial
    except ImportError:
        raise SerialUnavailable(
            "serial:// MAVLink links need pyserial, which is not installed "
            "(pip install 'pyserial>=3.5')"
        ) from None
    return serial


class SerialTransport(Transport):
    """A serial line through pyserial, non-blocking; reopened every second after an error."""

    fixed_peer = True
    REOPEN_S = 1.0

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self._serial_mod = _import_serial()
        self.endpoint = endpoint
        self.key = ("serial", endpoint.path)
        self._port = None
        self._receiver: Receiver | None = None
        self._reopen: asyncio.TimerHandle | None = None
        self._closed = False

    async def open(self, receiver: Receiver) -> None:
        self._receiver = receiver
        self._open_port()  # raises if the device cannot be opened at start

    def _open_port(self) -> None:
        port = self._serial_mod.Serial(
            self.endpoint.path, baudrate=self.endpoint.baud, timeout=0, write_timeout=0
        )
        self._port = port
        assert self._receiver is not None
        self._receiver.stream_reset(self.key)
        asyncio.get_running_loop().add_reader(port.fileno(), self._readable)

    def _readable(self) -> None:
        port = self._port
        if port is None:
            return
        try:
            data = os.read(port.fileno(), 4096)
        except BlockingIOError:
            return
        except OSError as e:
            self._fail(e)
            return
        if not data:
            self._fail(OSError("end of file"))
            return
        assert self._receiver is not None
        self._receiver.stream_received(data, self.key)

    def _fail(self, exc: Exception) -> None:
        log.warning("serial %s: %s; reopening", self.endpoint.path, exc)
        self._drop_port()
        if not self._closed:
            loop = asyncio.get_running_loop()
            self._reopen = loop.call_later(self.REOPEN_S, self._try_reopen)

    def _try_reopen(self) -> None:
        if self._closed:
            return
        try:
            self._open_port()
        except (OSError, self._serial_mod.SerialException) as e:
            log.debug("serial %s: reopen failed: %s", self.endpoint.path, e)
            self._reopen = asyncio.get_running_loop().call_later(self.REOPEN_S, self._try_reopen)

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        with contextlib.suppress(Exception):
            asyncio.get_running_loop().remove_reader(port.fileno())
        with contextlib.suppress(Exception):
            port.close()

    def send(self, data: bytes, addr: Address | None) -> bool:
        port = self._port
        if port is None:
            return False
        try:
            written = port.write(data)
        except Exception as e:  # pyserial raises its own exception types
            self.send_errors += 1
            log.debug("serial write failed: %s", e)
            return False
        if written is not None and written < len(data):
            self.send_errors += 1
            return False
        return True

    async def close(self) -> None:
        self._closed = True
        if self._reopen is not None:
            self._reopen.cancel()
        self._drop_port()


def make_transport(endpoint: Endpoint) -> Transport:
    """The transport for a parsed endpoint (by scheme)."""
    kinds = {
        "udpin": UdpInTransport,
        "udpout": UdpOutTransport,
        "tcp": TcpTransport,
        "serial": SerialTransport,
    }
    return kinds[endpoint.scheme](endpoint)
