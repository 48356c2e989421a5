"""The MAVLink link: an asyncio shell around the sans-IO :class:`~links.mavlink.core.LinkCore`.

The shell does the I/O and nothing else: it hands every byte the transport receives to the core
with the clock's time, runs one timer task that sleeps (on the injected
:class:`links.clock.Clock`) until the core's next deadline and then ticks it, writes the frames the
core asks for to the transport, and delivers the core's snapshots and events to the
:class:`~links.base.Link` callbacks and its command answers to the waiting coroutines. Routing,
duplicate detection, retries and timers are the core's (see :mod:`links.mavlink.core`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Iterator, Sequence

from links.base import (
    CommandError,
    Link,
    LinkCounters,
    LinkTarget,
    StateCallback,
    VehicleHandle,
    VehicleTelemetry,
)
from links.clock import Clock, LoopClock
from links.mavlink.commands import Params
from links.mavlink.core import CommandDone, LinkCore, LinkNotice, Transmit
from links.mavlink.options import MavlinkOptions, parse_endpoint, with_uri_key
from links.mavlink.packing import DatagramPacker
from links.mavlink.parameters import ParamValue
from links.mavlink.transports import Address, Transport, make_transport
from links.mavlink.vehicle import MavlinkVehicle

__all__ = ["MavlinkLink"]

log = logging.getLogger(__name__)


class MavlinkLink(Link):
    """A MAVLink endpoint (``udpin``/``udpout``/``tcp``/``serial`` URI) and its vehicles.

    Args:
        uri: where to connect (see :mod:`links.mavlink.options`).
        targets: the mission's vehicles on this link; each needs a ``system_id``.
        options: parsed options (``options.clock`` is the clock; default :class:`LoopClock`);
            a ``?signing=KEYFILE`` on the URI sets ``signing_key``.
        transport: override the transport chosen from the URI (benches feed bytes directly).
    """

    def __init__(
        self,
        uri: str,
        targets: Sequence[LinkTarget],
        options: MavlinkOptions | None = None,
        transport: Transport | None = None,
    ) -> None:
        super().__init__()
        self.uri = uri
        self.endpoint = parse_endpoint(uri)
        # The URI's ?signing=KEYFILE is read here, once: a bad key file fails the link's creation.
        self.options = with_uri_key(options or MavlinkOptions(), self.endpoint)
        self._transport = transport if transport is not None else make_transport(self.endpoint)
        self.clock: Clock = self.options.clock or LoopClock()
        self.core = LinkCore(
            targets,
            self.options,
            uri=uri,
            fixed_peer=self._transport.fixed_peer,
            created_s=self.clock.now(),
        )
        self._vehicles = {vid: MavlinkVehicle(self, vid) for vid in self.core.vehicle_ids()}
        self._waiting: dict[int, asyncio.Future[object]] = {}
        self._timer: asyncio.Task[None] | None = None
        self._wake: asyncio.Future[None] | None = None  # set: the timer task wakes up now
        self._sleeping_until = math.inf
        self._open = False
        # Frames one flush sends to one address share datagrams (links.mavlink.packing).
        self._packer = DatagramPacker() if self._transport.datagrams else None
        self._held = 0  # > 0: inside batched(), flushes wait for its end

    # ---- Link API --------------------------------------------------------------------------

    def on_state(self, callback: StateCallback) -> None:
        super().on_state(callback)
        self.core.emit_snapshots = True

    async def start(self) -> None:
        if self._open:
            return
        await self._transport.open(self)
        self._open = True
        # A peer may have spoken while the transport opened (ArduPilot's TCP serial port sends a
        # HEARTBEAT as soon as it is connected): the core kept that vehicle's requests, and
        # sends them now.
        self.core.start(self.clock.now())
        self.flush()
        self._timer = asyncio.get_running_loop().create_task(
            self._run_timers(), name=f"mavlink timers {self.uri}"
        )

    async def close(self) -> None:
        if not self._open:
            return
        self._open = False
        if self._timer is not None:
            self._timer.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._timer
            self._timer = None
        self.core.close()
        self.flush()
        await self._transport.close()
        flush = getattr(self.options.tlog, "flush", None)
        if callable(flush):
            flush()

    async def __aenter__(self) -> MavlinkLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def vehicles(self) -> dict[str, VehicleHandle]:
        return dict(self._vehicles)

    def counters(self) -> LinkCounters:
        """A snapshot: the link's own counts plus what the parser rejected."""
        return self.core.counters(send_errors=self._transport.send_errors)

    @property
    def local_address(self) -> tuple | None:
        """The bound (host, port) of a UDP link (useful with ``udpin://127.0.0.1:0``)."""
        return self._transport.local_address

    # ---- receive path (the transport's Receiver) -------------------------------------------

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.core.receive_datagram(data, addr, self.clock.now())
        self.flush()

    def datagrams_received(self, batch: list[tuple[bytes, Address]]) -> None:
        """Several datagrams read in one wake-up: one clock reading, one flush."""
        core = self.core
        now = self.clock.now()
        for data, addr in batch:
            core.receive_datagram(data, addr, now)
        self.flush()

    def stream_received(self, data: bytes, addr: Address) -> None:
        self.core.receive_stream(data, addr, self.clock.now())
        self.flush()

    def stream_reset(self, addr: Address) -> None:
        self.core.reset_stream(addr)

    # ---- the core's outputs ----------------------------------------------------------------

    @contextlib.contextmanager
    def batched(self) -> Iterator[None]:
        """Hold every flush until the block ends, then flush once: the set points a block
        gives many vehicles leave together (few datagrams per address, not one each)."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1
            if not self._held:
                self.flush()

    def flush(self) -> None:
        """Carry out everything the core asked for: send, deliver, answer."""
        if self._held:
            return
        core = self.core
        packer = self._packer
        out = core.take()
        while out:
            for item in out:
                if isinstance(item, VehicleTelemetry):
                    self._deliver(self._emit_state, item)
                elif isinstance(item, Transmit):
                    if packer is None or not packer.add(item):
                        self._transmit(item)
                elif isinstance(item, LinkNotice):
                    self._deliver(self._emit_event, item.vehicle_id, item.event, item.detail)
                else:
                    self._answer(item)
            out = core.take()
            if not out and packer:
                # (A failed send may make the core answer or send more: round again.)
                packer.send(self._transport.send, core.transmitted)
                out = core.take()
        if core.timers_changed:
            core.timers_changed = False
            wake = self._wake
            if wake is not None and not wake.done() and core.next_deadline() < self._sleeping_until:
                wake.set_result(None)

    def _transmit(self, tx: Transmit) -> None:
        send = self._transport.send
        sent = False
        for addr in tx.addrs:
            sent = send(tx.data, addr) or sent
        self.core.transmitted(tx, sent)

    def _deliver(self, emit: Callable[..., None], *args: object) -> None:
        try:
            emit(*args)
        except Exception:  # a subscriber's bug must not stop the reader
            self.core.count("handler_errors")
            log.exception("%s: a state or event callback failed", self.uri)

    def _answer(self, done: CommandDone) -> None:
        fut = self._waiting.pop(done.ticket, None)
        if fut is None or fut.done():
            return
        if done.error is None:
            fut.set_result(done.value)
        else:
            fut.set_exception(done.error)

    # ---- for the vehicle handles -----------------------------------------------------------

    async def run_command(self, vehicle_id: str, command: int, params: Params) -> None:
        """COMMAND_LONG until the vehicle answers; raises CommandError / CommandTimeout."""
        ticket = self.core.send_command(vehicle_id, command, params, self.clock.now())
        await self._await_ticket(vehicle_id, ticket)

    async def run_param(
        self, vehicle_id: str, name: str, value: float | None, param_type: int
    ) -> ParamValue:
        """Read (``value`` None) or set one parameter until the vehicle's PARAM_VALUE answers;
        returns it; raises CommandError / CommandTimeout (:mod:`links.mavlink.parameters`)."""
        ticket = self.core.send_param(vehicle_id, name, value, param_type, self.clock.now())
        answer = await self._await_ticket(vehicle_id, ticket)
        if not isinstance(answer, ParamValue):  # (the core answers parameter tickets so)
            raise CommandError(vehicle_id, f"parameter {name}", "answered without a value")
        return answer

    async def _await_ticket(self, vehicle_id: str, ticket: int) -> object:
        fut: asyncio.Future[object] = asyncio.get_running_loop().create_future()
        self._waiting[ticket] = fut
        self.flush()
        try:
            return await fut
        except asyncio.CancelledError:
            if fut.cancelled() or not fut.done():  # the caller gave up: no more resends
                self.core.cancel_command(vehicle_id, ticket, self.clock.now())
                self.flush()
            raise
        finally:
            self._waiting.pop(ticket, None)

    # ---- timers ----------------------------------------------------------------------------

    async def _run_timers(self) -> None:
        """Sleep until the core's next deadline (or until a sooner one is set), then tick."""
        loop = asyncio.get_running_loop()
        clock = self.clock
        core = self.core
        while True:
            self._sleeping_until = core.next_deadline()
            wake = self._wake = loop.create_future()
            sleeper = asyncio.ensure_future(clock.sleep_until(self._sleeping_until))
            try:
                await asyncio.wait((sleeper, wake), return_when=asyncio.FIRST_COMPLETED)
            finally:
                sleeper.cancel()
                self._wake = None
            try:
                core.tick(clock.now())
                self.flush()
            except Exception:
                log.exception("%s: link timers stopped", self.uri)
                raise
