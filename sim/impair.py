"""A UDP impairment proxy: datagram loss, jitter, reordering and duplication, seeded.

It sits on loopback between MAVLink vehicles and a ground station (or any two UDP peers) and
impairs what passes, so that the link's loss tolerance is tested on real sockets::

    vehicle i  --->  listen port i  [proxy]  ephemeral port  --->  forward port i  (the GCS link)
               <---                 [proxy]                  <---

A :class:`Route` is one listen address and one forward address. Whoever sends to the listen
address is the route's *client*; its datagrams go on (impaired) to the forward address from a port
of the proxy's own, and what the forward address sends back to that port goes (impaired) to the
client's last address (as PX4 and the simulated vehicles reply to wherever the GCS last sent from).
Datagrams to that port from anywhere else are counted and dropped. With PX4's SITL ports
(``gcs sim`` vehicle i on 14580 + i sending to 14540 + i), ``gcs sim --gcs-port 24540`` and
``gcs impair --listen 127.0.0.1:24540 --forward 127.0.0.1:14540 --count N`` put the proxy between
the vehicles and a service that listens on ``udpin://127.0.0.1:14540 + i``.

Each direction of each route is impaired on its own (:class:`Impairment`), in this order:

1. loss: the datagram is dropped with probability ``loss``;
2. duplication: with probability ``duplicate`` it is sent twice;
3. delay: ``delay_ms`` plus a uniform 0..``jitter_ms``; a direction is a queue, so jitter alone
   never reorders (a datagram never leaves before the one in front of it);
4. reordering: with probability ``reorder`` a datagram leaves the queue and is held back
   ``reorder_ms`` more, so that the ones behind it overtake it.

Every direction draws from its own ``random.Random`` seeded from (seed, route index, direction),
so one stream's fate does not depend on how the other streams interleave with it. Times are the
event loop's (s); the proxy is an asyncio datagram endpoint pair per route and stops cleanly
(:meth:`ImpairProxy.close`: pending datagrams are dropped, sockets closed, timers cancelled).
IPv4 only.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import random
import signal
import socket
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import TextIO

__all__ = [
    "DirectionStats",
    "ImpairProxy",
    "Impairment",
    "Route",
    "Scheduler",
    "parse_address",
    "routes",
    "run_proxy",
    "summary_lines",
]

Address = tuple[str, int]
FORWARD, REVERSE = "fwd", "rev"  # client -> forward address, and back


def parse_address(text: str) -> Address:
    """``HOST:PORT`` -> (host, port); ValueError says what is wrong."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"{text!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{text!r}: the port must be an integer, got {port_text!r}") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{text!r}: the port must be 0..65535, got {port}")
    return host, port


@dataclass(frozen=True)
class Route:
    """Datagrams to ``listen`` go on to ``forward``; the answers come back to the sender."""

    listen: Address
    forward: Address


def routes(listen: Sequence[Address], forward: Sequence[Address], count: int = 1) -> list[Route]:
    """One route per (listen, forward) pair, each widened to ``count`` consecutive ports on both
    sides (vehicle i of a SITL-style swarm: listen port + i to forward port + i)."""
    if len(listen) != len(forward):
        raise ValueError(
            f"{len(listen)} listen address(es) but {len(forward)} forward address(es): "
            "give them in pairs"
        )
    if not listen:
        raise ValueError("at least one listen/forward pair is needed")
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    out = []
    for (lh, lp), (fh, fp) in zip(listen, forward, strict=True):
        if fp == 0:
            raise ValueError(f"forward address {fh}:{fp}: port 0 is nowhere to send to")
        for k in range(count):
            last = max(lp + k, fp + k)
            if last > 65535:
                raise ValueError(f"count {count} from ports {lp}/{fp} runs past 65535")
            out.append(Route((lh, lp + k if lp else 0), (fh, fp + k)))
    return out


def _probability(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name}: expected a probability 0..1, got {value!r}")


@dataclass(frozen=True)
class Impairment:
    """What happens to the datagrams of one direction.

    Attributes:
        loss: probability that a datagram is dropped, 0..1.
        duplicate: probability that a datagram is sent twice, 0..1.
        delay_ms: fixed delay, ms.
        jitter_ms: extra delay drawn uniform in 0..jitter_ms, ms (order kept).
        reorder: probability that a datagram is held back ``reorder_ms`` so that later ones
            overtake it, 0..1.
        reorder_ms: how long a reordered datagram is held back, ms.
    """

    loss: float = 0.0
    duplicate: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    reorder: float = 0.0
    reorder_ms: float = 50.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            _probability(name, getattr(self, name))
        for name in ("delay_ms", "jitter_ms", "reorder_ms"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a duration >= 0 ms, got {value!r}")

    def describe(self) -> str:
        parts = [f"loss {self.loss:.0%}"]
        if self.delay_ms or self.jitter_ms:
            parts.append(f"delay {self.delay_ms:g}+U(0,{self.jitter_ms:g}) ms")
        if self.reorder:
            parts.append(f"reorder {self.reorder:.0%} by {self.reorder_ms:g} ms")
        if self.duplicate:
            parts.append(f"duplicate {self.duplicate:.0%}")
        return ", ".join(parts)


@dataclass
class DirectionStats:
    """Datagram counts of one direction of one route."""

    received: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    sent: int = 0
    send_errors: int = 0
    discarded_at_close: int = 0

    def add(self, other: DirectionStats) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


class Scheduler:
    """The pure part of one direction: when (if ever) each datagram leaves.

    :meth:`admit` takes the arrival time (s) and answers the departure times, each with whether
    it was held back for reordering (outside the queue); none when the datagram is dropped.
    """

    def __init__(self, impairment: Impairment, rng: random.Random) -> None:
        self.impairment = impairment
        self.rng = rng
        self.stats = DirectionStats()
        self._queue_tail = -math.inf  # the latest departure of the in-order queue, s

    def admit(self, now: float) -> list[tuple[float, bool]]:
        imp, rng, st = self.impairment, self.rng, self.stats
        st.received += 1
        if imp.loss and rng.random() < imp.loss:
            st.dropped += 1
            return []
        copies = 1
        if imp.duplicate and rng.random() < imp.duplicate:
            st.duplicated += 1
            copies = 2
        out = []
        for _ in range(copies):
            t = now + 1e-3 * (
                imp.delay_ms + (rng.uniform(0, imp.jitter_ms) if imp.jitter_ms else 0)
            )
            if imp.reorder and rng.random() < imp.reorder:
                st.reordered += 1
                out.append((t + 1e-3 * imp.reorder_ms, True))
                continue
            t = max(t, self._queue_tail)
            self._queue_tail = t
            out.append((t, False))
        return out


class _Direction:
    """One direction on the event loop: a :class:`Scheduler`, its FIFO and its timers."""

    def __init__(
        self, scheduler: Scheduler, loop: asyncio.AbstractEventLoop, send: Callable[[bytes], bool]
    ) -> None:
        self.scheduler = scheduler
        self.stats = scheduler.stats
        self._loop = loop
        self._send = send
        self._fifo: collections.deque[tuple[float, bytes]] = collections.deque()
        self._fifo_timer: asyncio.TimerHandle | None = None
        self._held: dict[int, tuple[asyncio.TimerHandle, bytes]] = {}
        self._next_held = 0

    def push(self, data: bytes) -> None:
        now = self._loop.time()
        for t, held in self.scheduler.admit(now):
            if held:
                key = self._next_held
                self._next_held += 1
                handle = self._loop.call_at(t, self._release_held, key)
                self._held[key] = (handle, data)
            elif t <= now and not self._fifo:
                self._deliver(data)
            else:
                self._fifo.append((t, data))
                if self._fifo_timer is None:
                    self._fifo_timer = self._loop.call_at(self._fifo[0][0], self._drain)

    def _deliver(self, data: bytes) -> None:
        if self._send(data):
            self.stats.sent += 1
        else:
            self.stats.send_errors += 1

    def _release_held(self, key: int) -> None:
        _, data = self._held.pop(key)
        self._deliver(data)

    def _drain(self) -> None:
        self._fifo_timer = None
        now = self._loop.time()
        fifo = self._fifo
        # (A timer may fire a clock resolution early: what is due within a microsecond goes.)
        while fifo and fifo[0][0] <= now + 1e-6:
            self._deliver(fifo.popleft()[1])
        if fifo:
            self._fifo_timer = self._loop.call_at(fifo[0][0], self._drain)

    def close(self) -> None:
        if self._fifo_timer is not None:
            self._fifo_timer.cancel()
            self._fifo_timer = None
        for handle, _ in self._held.values():
            handle.cancel()
        self.stats.discarded_at_close += len(self._fifo) + len(self._held)
        self._fifo.clear()
        self._held.clear()


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Address], None], on_error: Callable[[], None]):
        self.transport: asyncio.DatagramTransport | None = None
        self._on_datagram = on_datagram
        self._on_error = on_error

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self._on_datagram(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable (the peer is not up yet) arrives here on Linux: a lost datagram.
        self._on_error()


@dataclass
class _RouteState:
    route: Route
    forward_addr: Address
    front: _Endpoint
    back: _Endpoint
    directions: dict[str, _Direction] = field(default_factory=dict)
    client: Address | None = None
    foreign: int = 0
    socket_errors: int = 0


class ImpairProxy:
    """Async context manager: every route's pair of UDP endpoints and its two impaired directions.

    Args:
        routes: where to listen and where to forward (see :func:`routes`).
        forward: the impairment of datagrams from a client to the forward address.
        reverse: the impairment of the answers back to the client (default: ``forward``'s).
        seed: seeds every direction's random generator.
    """

    def __init__(
        self,
        routes: Sequence[Route],
        forward: Impairment,
        reverse: Impairment | None = None,
        seed: int = 0,
    ) -> None:
        if not routes:
            raise ValueError("the proxy needs at least one route")
        self.routes = list(routes)
        self.impairments = {FORWARD: forward, REVERSE: reverse if reverse is not None else forward}
        self.seed = seed
        self._states: list[_RouteState] = []
        self._open = False

    async def __aenter__(self) -> ImpairProxy:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Bind every listen address and every route's own sending port (OSError if one is
        taken; what was opened is closed again)."""
        if self._open:
            return
        loop = asyncio.get_running_loop()
        try:
            for k, route in enumerate(self.routes):
                self._states.append(await self._open_route(loop, k, route))
        except BaseException:
            self._close_all()
            raise
        self._open = True

    async def _open_route(
        self, loop: asyncio.AbstractEventLoop, k: int, route: Route
    ) -> _RouteState:
        infos = await loop.getaddrinfo(
            route.forward[0], route.forward[1], family=socket.AF_INET, type=socket.SOCK_DGRAM
        )
        if not infos:
            raise OSError(f"cannot resolve {route.forward[0]}")
        sockaddr = infos[0][4]
        forward_addr = (str(sockaddr[0]), int(sockaddr[1]))
        holder: list[_RouteState] = []
        front = _Endpoint(
            lambda data, addr: self._from_client(holder[0], data, addr),
            lambda: self._socket_error(holder[0]),
        )
        back = _Endpoint(
            lambda data, addr: self._from_forward(holder[0], data, addr),
            lambda: self._socket_error(holder[0]),
        )
        state = _RouteState(route, forward_addr, front, back)
        holder.append(state)
        await loop.create_datagram_endpoint(
            lambda: front, local_addr=route.listen, family=socket.AF_INET
        )
        try:
            await loop.create_datagram_endpoint(
                lambda: back, local_addr=(route.listen[0], 0), family=socket.AF_INET
            )
        except BaseException:
            if front.transport is not None:
                front.transport.close()
            raise
        for direction in (FORWARD, REVERSE):
            rng = random.Random(f"{self.seed}:{k}:{direction}")
            scheduler = Scheduler(self.impairments[direction], rng)
            send = self._sender(state, direction)
            state.directions[direction] = _Direction(scheduler, loop, send)
        return state

    def _sender(self, state: _RouteState, direction: str) -> Callable[[bytes], bool]:
        def send(data: bytes) -> bool:
            if direction == FORWARD:
                transport, addr = state.back.transport, state.forward_addr
            else:
                transport, addr = state.front.transport, state.client
            if transport is None or addr is None or transport.is_closing():
                return False
            try:
                transport.sendto(data, addr)
            except OSError:
                return False
            return True

        return send

    def _from_client(self, state: _RouteState, data: bytes, addr: Address) -> None:
        state.client = addr
        state.directions[FORWARD].push(data)

    def _from_forward(self, state: _RouteState, data: bytes, addr: Address) -> None:
        if addr != state.forward_addr:
            state.foreign += 1
            return
        state.directions[REVERSE].push(data)

    def _socket_error(self, state: _RouteState) -> None:
        state.socket_errors += 1

    async def close(self) -> None:
        """Drop what is still delayed, cancel the timers and close every socket."""
        self._close_all()
        self._open = False
        await asyncio.sleep(0)  # let the transports finish closing

    def _close_all(self) -> None:
        for state in self._states:
            for d in state.directions.values():
                d.close()
            for ep in (state.front, state.back):
                if ep.transport is not None:
                    ep.transport.close()

    @property
    def listen_addresses(self) -> list[Address]:
        """The bound listen address of every route (the OS's port where the route said 0)."""
        out = []
        for state in self._states:
            t = state.front.transport
            name = t.get_extra_info("sockname") if t is not None else state.route.listen
            out.append((str(name[0]), int(name[1])))
        return out

    def stats(self) -> dict[str, DirectionStats]:
        """Counts of each direction, summed over the routes (``fwd``, ``rev``)."""
        out = {FORWARD: DirectionStats(), REVERSE: DirectionStats()}
        for state in self._states:
            for direction, d in state.directions.items():
                out[direction].add(d.stats)
        return out

    def route_stats(self) -> list[dict[str, DirectionStats]]:
        """Counts of each direction of each route, in route order."""
        return [{k: d.stats for k, d in s.directions.items()} for s in self._states]

    def foreign(self) -> int:
        """Datagrams to a sending port from somewhere other than its forward address."""
        return sum(s.foreign for s in self._states)


def summary_lines(proxy: ImpairProxy) -> list[str]:
    """One line per direction: what was received, dropped, duplicated, reordered and sent."""
    lines = []
    for direction, st in proxy.stats().items():
        what = "client -> forward" if direction == FORWARD else "forward -> client"
        lines.append(
            f"{direction} ({what}): received {st.received}, dropped {st.dropped}, "
            f"duplicated {st.duplicated}, reordered {st.reordered}, sent {st.sent}, "
            f"send errors {st.send_errors}, discarded at close {st.discarded_at_close}"
        )
    return lines


async def run_proxy(
    proxy: ImpairProxy,
    *,
    stop: asyncio.Event | None = None,
    duration_s: float | None = None,
    out: TextIO | None = None,
) -> int:
    """Run ``proxy`` until SIGINT/SIGTERM, ``stop`` or ``duration_s`` s; print its routes first
    and its counts last. Returns 0."""
    out = out or sys.stdout
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    timer = loop.call_later(duration_s, stop.set) if duration_s is not None else None
    try:
        async with proxy:
            imp = proxy.impairments
            print(f"impairing {len(proxy.routes)} route(s), seed {proxy.seed}", file=out)
            print(f"  {FORWARD}: {imp[FORWARD].describe()}", file=out)
            print(f"  {REVERSE}: {imp[REVERSE].describe()}", file=out)
            for route, (host, port) in zip(proxy.routes, proxy.listen_addresses, strict=True):
                print(f"  {host}:{port} -> {route.forward[0]}:{route.forward[1]}", file=out)
            print("Ctrl-C stops.", file=out, flush=True)
            await stop.wait()
    finally:
        if timer is not None:
            timer.cancel()
        for sig in installed:
            loop.remove_signal_handler(sig)
    for line in summary_lines(proxy):
        print(line, file=out)
    print("proxy stopped", file=out, flush=True)
    return 0
