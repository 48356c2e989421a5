"""A link to one Crazyflie over cflib: ``radio://`` (Crazyradio) or ``udp://`` (simulation).

One :class:`CrazyflieLink` per URI, one vehicle each. Several Crazyflies on one Crazyradio are
several URIs on the same dongle (``radio://0/80/2M/E7E7E7E701``, ``...02``): cflib shares the
radio between the links it opens, so the service opens one link per URI.

Threads: cflib runs its callbacks on its own threads (packet handler, UDP/radio receiver, param
updater). They only stamp times and hand data to the event loop with
``loop.call_soon_threadsafe``; telemetry is latest-value (a newer sample replaces one the loop
has not picked up yet). Blocking cflib calls (``open_link``, ``close_link``) run on worker threads.
The set point keep-alive has its own thread (see :mod:`links.crazyflie.keepalive`).

Loss: no packet for ``loss_timeout_s`` (or cflib reporting the link lost) -> ``VEHICLE_LOST``;
packets again -> ``VEHICLE_BACK``. A link that cflib closed stays lost (no reconnect).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

from links.base import (
    CommandError,
    CommandTimeout,
    Link,
    LinkCounters,
    LinkEvent,
    LinkTarget,
    VehicleHandle,
)
from links.crazyflie.drivers import close_link_quickly, driver_inbox, ensure_drivers
from links.crazyflie.frames import CrazyflieFrame
from links.crazyflie.options import CrazyflieLinkOptions
from links.crazyflie.telemetry import RateQuality, StampUnwrapper, state_block_variables
from links.crazyflie.vehicle import CrazyflieVehicle

__all__ = ["ConnectFailed", "ConnectTimedOut", "CrazyflieLink"]

log = logging.getLogger(__name__)
MonotonicSeconds = Callable[[], float]  # (a links.clock.Clock's now; cflib threads call it)


class ConnectFailed(CommandError, ConnectionError):
    """The link could not connect (no Crazyradio, a URI cflib cannot open): a
    :class:`CommandError` and a :class:`ConnectionError`, so that whoever opens links and
    catches ``OSError`` answers with its one line. The message names the URI and what to do."""


class ConnectTimedOut(CommandTimeout, ConnectionError):
    """No full connection within ``connect_timeout_s`` (nobody answers at the URI)."""


# What to do, by what the Crazyflie link's open failed with (cflib's own words).
_NO_RADIO = "Cannot find a Crazyradio Dongle"
_SIM_HINT = "or pass --sim to fly simulated Crazyflies instead"


def _connect_advice(uri: str, detail: str) -> str:
    """One line: what went wrong connecting to ``uri`` and what to do about it."""
    if _NO_RADIO in detail:
        return (f"no Crazyradio found for {uri}: plug one in (and check its USB permissions, "
                f"udev rules), {_SIM_HINT}")
    if "Cannot find radio with serial" in detail:
        return (f"{uri}: {detail.rsplit(':', 1)[-1].strip()}: check the dongle's serial in the "
                f"URI, {_SIM_HINT}")
    if "Connection refused" in detail:
        return (f"nothing listens at {uri} (connection refused): start the simulated Crazyflie "
                f"there or check the address, {_SIM_HINT}")
    return f"{uri}: {detail}; check the URI and that the Crazyflie is on, {_SIM_HINT}"


def _timeout_advice(uri: str, timeout_s: float) -> str:
    where = ("a simulator or Crazyflie listens at that address" if uri.lower().startswith("udp")
             else "the Crazyflie is on and its channel, rate and address are the URI's")
    return (f"no full connection to {uri} within {timeout_s:g} s: check that {where}, "
            f"{_SIM_HINT}")


class CrazyflieLink(Link):
    """One Crazyflie behind one cflib URI. See the module docstring."""

    def __init__(
        self, uri: str, target: LinkTarget, options: CrazyflieLinkOptions | None = None,
        *, clock: MonotonicSeconds = time.monotonic,
    ) -> None:
        super().__init__()
        self.uri = uri
        self.options = options or CrazyflieLinkOptions()
        self.clock = clock
        self.frame = CrazyflieFrame(self.options.origin_enu, self.options.frame_yaw_deg)
        self.cf: Crazyflie | None = None
        self.protocol_version = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._vehicle = CrazyflieVehicle(target.vehicle_id, self)
        self._counters = LinkCounters()
        self._last_rx = -float("inf")
        self._lost = False
        self._dead = False
        self._open = False
        self._closing = False
        self._watchdog: asyncio.Task[None] | None = None
        self._pending_lock = threading.Lock()
        self._pending: tuple[int, dict[str, float], float] | None = None
        self._drain_scheduled = False
        self._unwrap = StampUnwrapper()
        self.quality = RateQuality(1000.0 / self.options.log_period_ms)
        self._radio_quality: tuple[float, float] | None = None  # (0..1, time)
        self._waiters: dict[tuple[int, int], list[asyncio.Future[bytes]]] = {}
        self._log_config: LogConfig | None = None
        self._inbox: queue.Queue[object] | None = None  # the driver's receive queue (quick close)

    # --- Link -----------------------------------------------------------------------------------
    def vehicles(self) -> dict[str, VehicleHandle]:
        return {self._vehicle.vehicle_id: self._vehicle}

    def counters(self) -> LinkCounters:
        """Packets in/out (cflib's packet callbacks), log packets, set points sent, ignored
        (not in velocity mode) or bad, and what the keep-alive sent."""
        self._counters.extra.update(self._vehicle.stats())
        return self._counters

    @property
    def vehicle(self) -> VehicleHandle:
        return self._vehicle

    async def start(self) -> None:
        """Connect (both TOCs and all parameters), start the telemetry log block and the
        keep-alive. Raises :class:`CommandTimeout` / :class:`CommandError` if that fails."""
        self._loop = asyncio.get_running_loop()
        vid = self._vehicle.vehicle_id
        await asyncio.to_thread(ensure_drivers)
        cf = Crazyflie(rw_cache=self.options.toc_cache_dir)
        self.cf = cf
        connected: asyncio.Future[str] = self._loop.create_future()
        cf.fully_connected.add_callback(lambda uri: self._resolve(connected, uri))
        cf.connection_failed.add_callback(
            lambda uri, msg: self._fail(connected, ConnectFailed(
                vid, "connect", _connect_advice(self.uri, _first_line(msg))))
        )
        cf.connection_lost.add_callback(self._on_connection_lost)
        cf.packet_received.add_callback(self._on_packet)
        cf.packet_sent.add_callback(self._on_packet_sent)
        cf.link_statistics.link_quality_updated.add_callback(self._on_radio_quality)
        cf.add_port_callback(CRTPPort.SETPOINT_HL, self._on_reply)
        cf.add_port_callback(CRTPPort.SUPERVISOR, self._on_reply)
        await asyncio.to_thread(cf.open_link, self.uri)
        self._inbox = driver_inbox(cf)
        try:
            await asyncio.wait_for(connected, self.options.connect_timeout_s)
            self.protocol_version = cf.platform.get_protocol_version()
            await self._start_log_block(cf)
        except asyncio.TimeoutError:
            await self._close_cflib()
            raise ConnectTimedOut(
                vid, "connect", _timeout_advice(self.uri, self.options.connect_timeout_s),
            ) from None
        except CommandError:
            await self._close_cflib()
            raise
        self._open = True
        self._last_rx = self.clock()
        self._vehicle.on_connected()
        self._watchdog = asyncio.create_task(self._watch(), name=f"cf-watchdog-{vid}")
        self._emit_event(vid, LinkEvent.VEHICLE_SEEN, self.uri)

    async def close(self) -> None:
        """Stop the keep-alive and close cflib's link.

        cflib's ``close_link`` sends a zero-thrust set point: a Crazyflie still flying when its
        link closes stops its motors (land first).
        """
        self._vehicle.on_closing()
        if self._watchdog is not None:
            self._watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watchdog
            self._watchdog = None
        await self._close_cflib()
        self._open = False

    # --- helpers for the vehicle handle ---------------------------------------------------------
    def connected(self) -> bool:
        return self._open and not self._lost and not self._dead

    def link_quality(self) -> float:
        now = self.clock()
        if self._radio_quality is not None and now - self._radio_quality[1] < 1.0:
            return self._radio_quality[0]
        return self.quality.quality(now)

    async def request(
        self, port: int, key: int, send: Callable[[], None], what: str
    ) -> bytes | None:
        """Send (and re-send) a command until its answer arrives; the answer's payload, or
        None if none came after every retry. ``key`` is the answer's first byte."""
        assert self._loop is not None
        fut: asyncio.Future[bytes] = self._loop.create_future()
        self._waiters.setdefault((port, key), []).append(fut)
        try:
            for _attempt in range(self.options.command_retries):
                try:
                    send()
                except Exception as e:  # cflib raises bare Exception on a closed link
                    raise CommandError(self._vehicle.vehicle_id, what, f"send failed: {e}") from e
                with contextlib.suppress(asyncio.TimeoutError):
                    return await asyncio.wait_for(
                        asyncio.shield(fut), self.options.command_timeout_s
                    )
            return None
        finally:
            waiters = self._waiters.get((port, key), [])
            if fut in waiters:
                waiters.remove(fut)
            fut.cancel()

    def send_packet(self, port: int, channel: int, data: bytes) -> None:
        if self.cf is None:
            raise CommandError(self._vehicle.vehicle_id, "send", "link not open")
        pk = CRTPPacket()
        pk.set_header(port, channel)
        pk.data = data
        self.cf.send_packet(pk)

    # --- cflib threads -> loop ------------------------------------------------------------------
    def _call(self, fn: Callable[..., object], *args: object) -> None:
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # loop closed while cflib still delivers
            loop.call_soon_threadsafe(fn, *args)

    def _resolve(self, fut: asyncio.Future[str], value: str) -> None:
        self._call(lambda: fut.done() or fut.set_result(value))

    def _fail(self, fut: asyncio.Future[str], exc: Exception) -> None:
        self._call(lambda: fut.done() or fut.set_exception(exc))

    def _on_packet(self, pk: CRTPPacket) -> None:
        self._last_rx = self.clock()
        self._counters.messages_in += 1
        self._counters.bytes_in += 1 + len(pk.data)

    def _on_packet_sent(self, pk: CRTPPacket) -> None:
        self._counters.messages_out += 1

    def _on_radio_quality(self, percent: float) -> None:
        self._radio_quality = (max(0.0, min(1.0, float(percent) / 100.0)), self.clock())

    def _on_reply(self, pk: CRTPPacket) -> None:
        data = bytes(pk.data)
        if data:
            key = data[0] & 0x7F if pk.port == CRTPPort.SUPERVISOR else data[0]
            self._call(self._dispatch_reply, pk.port, key, data)

    def _dispatch_reply(self, port: int, key: int, data: bytes) -> None:
        for fut in self._waiters.pop((port, key), []):
            if not fut.done():
                fut.set_result(data)

    def _on_connection_lost(self, uri: str, msg: str) -> None:
        self._call(self._cflib_lost, _first_line(msg))

    def _cflib_lost(self, detail: str) -> None:
        if self._closing:
            return
        self._dead = True
        self._vehicle.on_lost()
        if not self._lost:
            self._lost = True
            self._emit_event(self._vehicle.vehicle_id, LinkEvent.VEHICLE_LOST, detail)

    def _on_log(self, timestamp: int, data: dict[str, float], _conf: LogConfig) -> None:
        now = self.clock()
        self.quality.note(now)
        with self._pending_lock:
            self._pending = (timestamp, data, now)
            if self._drain_scheduled:
                return
            self._drain_scheduled = True
        self._call(self._drain_log)

    def _drain_log(self) -> None:
        with self._pending_lock:
            item, self._pending = self._pending, None
            self._drain_scheduled = False
        if item is None:
            return
        ts, data, received = item
        self._counters.extra["log_packets"] = self._counters.extra.get("log_packets", 0) + 1
        try:
            snapshot = self._vehicle.on_log(self._unwrap(ts), received, data)
        except (KeyError, TypeError, ValueError):
            self._counters.bad_frames += 1
            return
        self._emit_state(snapshot)

    # --- internals ------------------------------------------------------------------------------
    async def _start_log_block(self, cf: Crazyflie) -> None:
        assert self._loop is not None
        vid = self._vehicle.vehicle_id
        names = [f"{g}.{n}" for g, group in cf.log.toc.toc.items() for n in group]
        try:
            variables = state_block_variables(names)
        except KeyError as e:
            raise CommandError(vid, "log", str(e.args[0])) from None
        lc = LogConfig(name="gcs-state", period_in_ms=self.options.log_period_ms)
        for name, fetch in variables:
            lc.add_variable(name, fetch)
        started: asyncio.Future[str] = self._loop.create_future()
        lc.started_cb.add_callback(
            lambda conf, ok: ok and self._resolve(started, "started")
        )
        lc.error_cb.add_callback(
            lambda conf, msg: self._fail(started, CommandError(vid, "log", str(msg)))
        )
        lc.data_received_cb.add_callback(self._on_log)
        try:
            cf.log.add_config(lc)
        except (KeyError, AttributeError) as e:
            raise CommandError(vid, "log", str(e)) from None
        lc.start()
        self._log_config = lc
        await asyncio.wait_for(started, self.options.connect_timeout_s)

    async def _close_cflib(self) -> None:
        cf, self.cf = self.cf, None
        if cf is None:
            return
        self._closing = True
        try:
            await asyncio.to_thread(close_link_quickly, cf, self._inbox)
        except Exception as e:  # closing must not raise; cflib's threads may already be gone
            log.warning("closing %s: %s", self.uri, e)

    async def _watch(self) -> None:
        period = min(0.1, self.options.loss_timeout_s / 4)
        vid = self._vehicle.vehicle_id
        while True:
            await asyncio.sleep(period)
            silent_s = self.clock() - self._last_rx
            silent = silent_s > self.options.loss_timeout_s
            if silent and not self._lost:
                self._lost = True
                self._emit_event(vid, LinkEvent.VEHICLE_LOST, f"no packet for {silent_s:.2f} s")
            elif not silent and self._lost and not self._dead:
                self._lost = False
                self._emit_event(vid, LinkEvent.VEHICLE_BACK, "packets again")


def _first_line(msg: object) -> str:
    """cflib's error text without its traceback: "what happened: Exception: why"."""
    lines = [ln.strip() for ln in str(msg).splitlines() if ln.strip()]
    head = [ln for ln in lines[:2] if not ln.startswith("Traceback")]
    return ": ".join(head) if head else "unknown error"
