"""Simulated PX4 multicopters on UDP: :class:`SimSwarm` wraps :class:`SwarmCore` in asyncio.

Ports follow PX4's multi-vehicle SITL convention: vehicle i (0-based) listens on local UDP
``local_base_port + i`` (14580 + i) and sends to the ground station at
``gcs_host:gcs_base_port + i`` (127.0.0.1:14540 + i). With ``shared_port=True`` all vehicles use
one local port and one GCS port and are told apart by system id (1..N by default). Like PX4, a
vehicle replies to wherever the ground station last sent from; before it has heard anything it
sends to the configured GCS address. Port 0 means "let the OS choose" for the local side, and
"none configured" for the GCS side (the vehicle then stays quiet until contacted).

Frames from one socket in one tick go out batched into datagrams of at most ~1.4 kB, as PX4's
MAVLink module batches its send buffer. Garbage datagrams are counted and dropped.

Receiving (``drain=True``, the default): each socket is a non-blocking socket watched by
``loop.add_reader``; one wake-up reads every waiting datagram (up to :data:`MAX_BURST`), so a
ground station's burst of one set point per vehicle costs one event-loop turn, not one per
datagram as asyncio's datagram transport does. Sends go straight to ``sendto``; a full send
buffer or an ICMP error from a peer that went away is counted (``send_errors``), never raised.
``drain=False`` (or a loop without ``add_reader``) keeps asyncio's datagram transport.

Signing (``signing_keys``, :mod:`.signing`): a vehicle with a key signs what it sends and acts
only on frames that pass the link's own rules; it learns where the ground station is only from
frames it accepted, so an unsigned or forged datagram cannot redirect its telemetry.
SETUP_SIGNING installs a key (:class:`~sim.mavlink.signing.VehicleSigning`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from links.clock import Clock, LoopClock
from links.mavlink.signing import SigningKey

from .codec import DatagramParser, VehicleEncoder
from .core import SwarmCore
from .signing import SETUP_SIGNING, VehicleSigning
from .ticking import SwarmControls, run_ticks, worth_logging
from .vehicle import Px4Vehicle

__all__ = ["Endpoint", "SimSwarm", "SwarmCounters", "port_plan"]

log = logging.getLogger(__name__)
MAX_DATAGRAM = 1400
MAX_BURST = 512  # datagrams read per wake-up at most; the rest wait for the next loop turn
RECV_SIZE = 65536  # bytes: the largest UDP datagram fits


@dataclass(frozen=True)
class Endpoint:
    """How to reach one simulated vehicle.

    ``uri`` is what a ground-station link should use: ``udpin://host:port`` when the vehicle sends
    to a configured GCS port, ``udpout://host:port`` (the vehicle's own port) when it waits to be
    contacted.
    """

    system_id: int
    local_host: str
    local_port: int
    gcs_host: str
    gcs_port: int
    uri: str


@dataclass
class SwarmCounters:
    datagrams_in: int = 0
    datagrams_out: int = 0
    dropped_silenced: int = 0
    dropped_no_remote: int = 0
    send_errors: int = 0
    handler_errors: int = 0
    tick_errors: int = 0
    encode_errors: int = 0
    setup_signing_refused: int = 0  # SETUP_SIGNING not addressed to the vehicle itself


def port_plan(
    n: int, gcs_base_port: int, local_base_port: int, shared_port: bool
) -> tuple[list[int], list[int]]:
    """(GCS ports, local ports), one per socket, by PX4's multi-vehicle SITL convention.

    Per-vehicle: vehicle i gets ``gcs_base_port + i`` and ``local_base_port + i``; shared: one
    of each. A base of 0 stays 0 for every socket (local: OS-assigned; GCS: none configured).
    """
    sockets = 1 if shared_port else n
    gcs = [gcs_base_port + k if gcs_base_port else 0 for k in range(sockets)]
    local = [local_base_port + k if local_base_port else 0 for k in range(sockets)]
    return gcs, local


async def _bind_udp(host: str, port: int) -> socket.socket:
    """A bound, non-blocking UDP socket on ``host:port``, resolved as
    ``loop.create_datagram_endpoint(local_addr=...)`` does: the first address that binds, else
    the first address's error."""
    loop = asyncio.get_running_loop()
    infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    errors: list[OSError] = []
    for family, kind, proto, _, address in infos:
        sock = None
        try:
            sock = socket.socket(family, kind, proto)
            sock.setblocking(False)
            sock.bind(address)
        except OSError as exc:
            if sock is not None:
                sock.close()
            errors.append(exc)
            continue
        return sock
    if errors:
        raise errors[0]
    raise OSError("getaddrinfo returned empty list")


class _Socket(asyncio.DatagramProtocol):
    """One bound UDP socket and the vehicles (rows) behind it: either a raw non-blocking socket
    drained by ``loop.add_reader`` (``sock``) or asyncio's datagram transport (``transport``)."""

    def __init__(self, swarm: SimSwarm, rows: list[int], remote: tuple[str, int] | None) -> None:
        self.swarm = swarm
        self.rows = rows
        self.remote = remote
        self.parser = DatagramParser(fast=swarm.fast)
        self.transport: asyncio.DatagramTransport | None = None
        self.sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._buf: memoryview | None = None  # the receive buffer (RECV_SIZE bytes), once needed

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def attach(self, loop: asyncio.AbstractEventLoop, sock: socket.socket) -> None:
        """Serve ``sock`` (bound, non-blocking; owned from now on). NotImplementedError if the
        loop cannot watch file descriptors (the caller then closes ``sock``)."""
        loop.add_reader(sock.fileno(), self._readable)
        self.sock, self._loop = sock, loop

    def _readable(self) -> None:
        """Read every waiting datagram (up to MAX_BURST) and handle each as it comes."""
        sock = self.sock
        if sock is None:
            return
        # Into one buffer kept for the socket: recvfrom(RECV_SIZE) would allocate 64 KiB per
        # datagram (and shrink it); a datagram is copied out at its own size instead.
        buf = self._buf
        if buf is None:
            buf = self._buf = memoryview(bytearray(RECV_SIZE))
        recv = sock.recvfrom_into
        handle = self.datagram_received
        for _ in range(MAX_BURST):
            try:
                size, addr = recv(buf)
                data = bytes(buf[:size])
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # A pending ICMP error (a peer that went away) surfaces here; it is consumed
                # by this call, so go on reading what is behind it.
                self.swarm.counters.send_errors += 1
                continue
            handle(data, addr)
            if self.sock is None:  # closed while handling
                return

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        """Send one datagram; OSError (full buffer, unreachable peer) is the caller's to count."""
        if self.sock is not None:
            self.sock.sendto(data, addr)
        elif self.transport is not None:
            self.transport.sendto(data, addr)
        else:
            raise OSError("socket closed")

    @property
    def is_open(self) -> bool:
        return self.sock is not None or self.transport is not None

    def close(self) -> None:
        sock, self.sock = self.sock, None
        if sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(sock.fileno())
            sock.close()
        if self.transport is not None:
            self.transport.close()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self.swarm._on_datagram(self, data, addr)
        except Exception:  # a bug must not take the simulator down; count it and go on
            self.swarm.counters.handler_errors += 1
            if worth_logging(self.swarm.counters.handler_errors):
                log.exception("error handling a datagram from %s (%d so far)", addr,
                              self.swarm.counters.handler_errors)

    def error_received(self, exc: Exception) -> None:
        self.swarm.counters.send_errors += 1

    @property
    def local_port(self) -> int:
        if self.sock is not None:
            return int(self.sock.getsockname()[1])
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])


class SimSwarm(SwarmControls):
    """N simulated PX4 multicopters, each speaking MAVLink 2 over UDP, in one asyncio task.

    ``positions`` are start positions, (N, 3) m world ENU. Each vehicle reports
    LOCAL_POSITION_NED from its own EKF origin (its start, or ``ekf_origins``, plus
    ``origin_noise_m``), as real PX4 vehicles do; ``true_positions()`` stays world ENU.
    ``core_options`` go to :class:`SwarmCore` (``params``, ``position_ready_s``, ``charge``,
    ``origin`` (the world datum), ``ekf_origins``, ``origin_noise_m``, ``floor_z``, ...).

    ``clock`` is the time source (s): :class:`~links.clock.LoopClock` by default, the asyncio
    loop's time (``time.monotonic`` on the default loop); a :class:`~links.clock.ManualClock`
    lets a test move simulated time itself. The clock paces the physics ticks and stamps every
    message handed to the core; sockets stay real.

    ``signing_keys``: one :class:`~links.mavlink.signing.SigningKey` (or None) per vehicle, or
    one for all; default: no vehicle signs until SETUP_SIGNING gives it a key.

    ``drain``: read each socket's waiting datagrams in one wake-up (see the module doc); False
    keeps asyncio's datagram transport (one datagram per event-loop turn).
    """

    def __init__(
        self,
        positions: np.ndarray | Sequence[Sequence[float]],
        system_ids: Sequence[int] | None = None,
        *,
        gcs_host: str = "127.0.0.1",
        gcs_base_port: int = 14540,
        gcs_ports: Sequence[int] | None = None,
        local_host: str = "127.0.0.1",
        local_base_port: int = 14580,
        shared_port: bool = False,
        telemetry_hz: float = 50.0,
        physics_hz: float = 200.0,
        tick_hz: float | None = None,
        clock: Clock | None = None,
        signing_keys: Sequence[SigningKey | None] | None = None,
        fast: bool = True,
        drain: bool = True,
        **core_options: Any,
    ) -> None:
        self.fast = fast
        self.drain = drain
        self.clock: Clock = clock or LoopClock()
        self.core = SwarmCore(
            positions, system_ids, start_s=self.clock.now(), physics_hz=physics_hz,
            telemetry_hz=telemetry_hz, fast=fast, **core_options,
        )
        n = self.core.n
        if gcs_ports is not None and len(gcs_ports) != (1 if shared_port else n):
            raise ValueError("gcs_ports needs one port per vehicle (one in shared mode)")
        self.gcs_host = gcs_host
        self.local_host = local_host
        self.shared_port = shared_port
        planned_gcs, self._local_ports = port_plan(n, gcs_base_port, local_base_port, shared_port)
        self._gcs_ports = list(gcs_ports) if gcs_ports is not None else planned_gcs
        for what, ports in (("GCS", self._gcs_ports), ("local", self._local_ports)):
            bad = [p for p in ports if not 0 <= p <= 65535]
            if bad:
                raise ValueError(f"{what} UDP port {bad[0]} is out of range 0..65535 "
                                 f"({n} vehicle(s) need one port each from the base port)")
        self._tick = 1.0 / (tick_hz or physics_hz)
        self.counters = SwarmCounters()
        keys = list(signing_keys) if signing_keys is not None else [None]
        if len(keys) == 1:
            keys = keys * n
        if len(keys) != n:
            raise ValueError(f"signing_keys needs one key per vehicle ({n}) or one for all, "
                             f"got {len(keys)}")
        self.signing = [VehicleSigning(k) for k in keys]
        self._encoders = [
            VehicleEncoder(sid, signing=sg, fast=fast)
            for sid, sg in zip(self.core.system_ids, self.signing, strict=True)
        ]
        self._silent = np.zeros(n, dtype=bool)
        self._sockets: list[_Socket] = []
        self._socket_of: list[_Socket] = []
        self._task: asyncio.Task[None] | None = None

    # ----------------------------------------------------------------- lifecycle

    async def start(self) -> None:
        """Bind the sockets and start simulating."""
        if self._task is not None:
            return
        loop = asyncio.get_running_loop()
        n = self.core.n
        groups = [list(range(n))] if self.shared_port else [[i] for i in range(n)]
        try:
            for k, rows in enumerate(groups):
                gcs_port = self._gcs_ports[k]
                remote = (self.gcs_host, gcs_port) if gcs_port else None
                self._sockets.append(await self._open(loop, rows, remote, self._local_ports[k]))
        except BaseException:
            self._close_sockets()
            raise
        self._socket_of = [s for s in self._sockets for _ in s.rows]
        self._task = asyncio.create_task(self._run(), name="sim-px4-swarm")

    async def _open(self, loop: asyncio.AbstractEventLoop, rows: list[int],
                    remote: tuple[str, int] | None, local_port: int) -> _Socket:
        proto = _Socket(self, rows, remote)
        if self.drain:
            sock = await _bind_udp(self.local_host, local_port)
            try:
                proto.attach(loop, sock)
                return proto
            except NotImplementedError:  # e.g. a proactor loop: fall back to the transport
                sock.close()
        await loop.create_datagram_endpoint(
            lambda: proto, local_addr=(self.local_host, local_port))
        return proto

    async def close(self) -> None:
        """Stop simulating and close every socket. Idempotent."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._close_sockets()

    def _close_sockets(self) -> None:
        for sock in self._sockets:
            sock.close()
        self._sockets.clear()

    async def __aenter__(self) -> SimSwarm:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ----------------------------------------------------------------- what tests and CLIs see

    def endpoints(self) -> list[Endpoint]:
        """For each vehicle: system id, its local port, the GCS address and the URI to use."""
        if not self._sockets:
            raise RuntimeError("start() the swarm first")
        out = []
        for i, sid in enumerate(self.core.system_ids):
            k = 0 if self.shared_port else i
            local_port = self._sockets[k].local_port
            gcs_port = self._gcs_ports[k]
            if gcs_port:
                uri = f"udpin://{self.gcs_host}:{gcs_port}"
            else:
                host = "127.0.0.1" if self.local_host in ("0.0.0.0", "") else self.local_host
                uri = f"udpout://{host}:{local_port}"
            out.append(Endpoint(system_id=sid, local_host=self.local_host, local_port=local_port,
                                gcs_host=self.gcs_host, gcs_port=gcs_port, uri=uri))
        return out

    def vehicle(self, system_id: int) -> Px4Vehicle:
        return self.core.vehicles[self.core.index_of(system_id)]

    def signing_counters(self) -> dict[str, int]:
        """Totals over all vehicles: frames accepted and refused by reason, keys installed."""
        totals: dict[str, int] = {}
        for sg in self.signing:
            for name, value in sg.counters.as_dict().items():
                totals[name] = totals.get(name, 0) + value
        return totals

    def parse_counters(self) -> dict[str, int]:
        """Totals over all sockets: messages parsed, bad frames, parser resets."""
        totals = {"messages": 0, "bad_frames": 0, "resets": 0}
        for sock in self._sockets:
            c = sock.parser.counters
            totals["messages"] += c.messages
            totals["bad_frames"] += c.bad_frames
            totals["resets"] += c.resets
        return totals

    # ----------------------------------------------------------------- plumbing

    async def _run(self) -> None:
        await run_ticks(self.clock, self._tick,
                        lambda now: self._send(self.core.advance(now, packed=self.fast)),
                        self._tick_failed)

    def _tick_failed(self) -> int:
        self.counters.tick_errors += 1
        return self.counters.tick_errors

    def _on_datagram(self, sock: _Socket, data: bytes, addr: tuple[str, int]) -> None:
        self.counters.datagrams_in += 1
        if self.fast and not self._silent.any():
            live = sock.rows  # (not copied: nothing below changes it)
        else:
            live = [i for i in sock.rows if not self._silent[i]]
        if not live:
            self.counters.dropped_silenced += 1
            return
        messages = sock.parser.feed(data)
        if not messages:
            return
        now = self.clock.now()
        replies: list[tuple[int, mavlink.MAVLink_message]] = []
        accepted = False
        signing, receive, route = self.signing, self.core.receive, self._route
        for msg in messages:  # per frame only what each frame needs (a datagram has dozens)
            for i in route(sock, live, msg):
                if not signing[i].accept(msg):
                    continue
                accepted = True
                if msg.get_msgId() == SETUP_SIGNING:
                    self._setup_signing(i, msg)
                    continue
                said = receive(i, msg, now)
                if said:
                    replies.extend((i, r) for r in said)
        if accepted:  # like PX4, reply to where the ground station last spoke from
            sock.remote = (addr[0], addr[1])
        self._send(replies)

    def _setup_signing(self, i: int, msg: mavlink.MAVLink_message) -> None:
        """SETUP_SIGNING for vehicle ``i``: only addressed to it, never broadcast (the spec)."""
        if msg.target_system != self.core.system_ids[i]:
            self.counters.setup_signing_refused += 1
            return
        self.signing[i].setup(msg)

    def _route(self, sock: _Socket, live: list[int], msg: mavlink.MAVLink_message) -> list[int]:
        if not self.shared_port:
            return live
        target = getattr(msg, "target_system", 0)
        if target == 0:
            return live
        try:
            i = self.core.index_of(int(target))
        except KeyError:
            return []
        if live is sock.rows:  # a shared socket serves every vehicle
            return [i]
        return [i] if i in live else []

    def _send(self, messages: list[tuple[int, mavlink.MAVLink_message]]) -> None:
        if not messages:
            return
        # A shard (one shared socket, no vehicle silenced): the same frames in the same order,
        # without sorting them by socket.
        one = (self._sockets[0] if self.fast and len(self._sockets) == 1
               and not self._silent.any() else None)
        frames: list[bytes] = []
        batches: dict[int, tuple[_Socket, list[bytes]]] = {}
        encoders = self._encoders
        for i, msg in messages:
            if one is None and self._silent[i]:
                self.counters.dropped_silenced += 1
                continue
            try:
                frame = encoders[i].encode(msg)
            except (struct.error, ValueError, OverflowError, TypeError):
                # A value that does not fit its field: drop this message, keep the rest.
                self.counters.encode_errors += 1
                if worth_logging(self.counters.encode_errors):
                    log.warning("cannot encode %s for vehicle %d", msg.get_type(), i)
                continue
            if one is not None:
                frames.append(frame)
            else:
                sock = self._socket_of[i]
                batches.setdefault(id(sock), (sock, []))[1].append(frame)
        if one is not None and frames:
            self._flush(one, frames)
        for sock, frames in batches.values():
            self._flush(sock, frames)

    def _flush(self, sock: _Socket, frames: list[bytes]) -> None:
        if sock.remote is None or not sock.is_open:
            self.counters.dropped_no_remote += len(frames)
            return
        chunk = bytearray()
        for frame in frames:
            if chunk and len(chunk) + len(frame) > MAX_DATAGRAM:
                self._sendto(sock, bytes(chunk))
                chunk.clear()
            chunk += frame
        if chunk:
            self._sendto(sock, bytes(chunk))

    def _sendto(self, sock: _Socket, data: bytes) -> None:
        try:
            assert sock.remote is not None
            sock.sendto(data, sock.remote)
            self.counters.datagrams_out += 1
        except OSError:
            self.counters.send_errors += 1
