"""The MAVLink link: one transport, one reader that dispatches every frame, the vehicles behind it.

Routing. Vehicles are kept apart by (link, system id, component id). Each mission vehicle is
matched by system id; frames from other system ids are counted (``dropped_unknown_source``) and
ignored. The first source (address, component) of a target system id that claims to be its
autopilot (component 1, or a HEARTBEAT whose autopilot is not MAV_AUTOPILOT_INVALID) becomes the
vehicle's *owner*; only the owner's frames update telemetry and answer commands, and replies go
to the owner's address. Another source claiming the same system id is a duplicate: counted
(``duplicate_ids``, once per source), reported (``LinkEvent.DUPLICATE_ID``) and ignored. Once a
vehicle is lost (silent for ``link_loss_timeout_s``), a new autopilot source may take it over
(a vehicle that rebooted onto another port).

Timers: a GCS HEARTBEAT every ``heartbeat_period_s``; the set-point keep-alive at
``control_rate_hz``; the link-loss watchdog. When a vehicle is first seen (or comes back) its
LOCAL_POSITION_NED rate is requested with MAV_CMD_SET_MESSAGE_INTERVAL.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Sequence
from dataclasses import replace

from links.base import CommandError, Link, LinkCounters, LinkEvent, VehicleHandle
from links.mavlink.framing import FrameParser, ParseCounters
from links.mavlink.messages import Encoder, Inbound, crc_extras, mavlink
from links.mavlink.options import MavlinkOptions, parse_endpoint
from links.mavlink.transports import Address, Transport, make_transport
from links.mavlink.vehicle import INBOUND_IDS, MavlinkVehicle
from links.registry import LinkTarget

__all__ = ["MavlinkLink"]

log = logging.getLogger(__name__)

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
COMP_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1


class MavlinkLink(Link):
    """A MAVLink endpoint (``udpin``/``udpout``/``tcp``/``serial`` URI) and its vehicles.

    Args:
        uri: where to connect (see :mod:`links.mavlink.options`).
        targets: the mission's vehicles on this link; each needs a ``system_id``.
        options: parsed options.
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
        self.options = options or MavlinkOptions()
        self.endpoint = parse_endpoint(uri)
        self._transport = transport if transport is not None else make_transport(self.endpoint)
        self._clock = self.options.clock or time.monotonic
        self._c = LinkCounters()
        self._pc = ParseCounters()
        extras = crc_extras()
        self._dgram = FrameParser(extras, self._pc)
        self._extras = extras
        self._streams: dict[Address, FrameParser] = {}
        self._encoder = Encoder(self.options.gcs_system_id, self.options.gcs_component_id)
        self._inbound = Inbound.table(INBOUND_IDS)
        self._tlog = self.options.tlog
        self._by_sysid: dict[int, MavlinkVehicle] = {}
        self._vehicles: dict[str, MavlinkVehicle] = {}
        for t in targets:
            self._add_target(t)
        self._tasks: set[asyncio.Task] = set()
        self._open = False

    def _add_target(self, t: LinkTarget) -> None:
        sid = t.system_id
        if sid is None or not 1 <= sid <= 255:
            raise ValueError(
                f"vehicle {t.vehicle_id!r}: MAVLink needs a system_id 1..255, got {sid!r}"
            )
        if sid in self._by_sysid:
            raise ValueError(
                f"vehicles {self._by_sysid[sid].vehicle_id!r} and "
                f"{t.vehicle_id!r} share system id {sid} on {self.uri}"
            )
        if t.vehicle_id in self._vehicles:
            raise ValueError(f"vehicle id {t.vehicle_id!r} appears twice on {self.uri}")
        if sid == self.options.gcs_system_id:
            raise ValueError(f"vehicle {t.vehicle_id!r}: system id {sid} is the GCS's own")
        v = MavlinkVehicle(
            t.vehicle_id,
            sid,
            self.options,
            self._encoder,
            self._send_to,
            self._inbound,
            self._clock,
            None,
        )
        self._by_sysid[sid] = v
        self._vehicles[t.vehicle_id] = v

    # ---- Link API --------------------------------------------------------------------------

    def on_state(self, callback) -> None:
        super().on_state(callback)
        for v in self._vehicles.values():
            v.emit = self._emit_state

    async def start(self) -> None:
        if self._open:
            return
        await self._transport.open(self)
        self._open = True
        self._spawn(self._heartbeat_loop(), "heartbeat")
        self._spawn(self._keepalive_loop(), "keepalive")
        self._spawn(self._watchdog_loop(), "watchdog")

    async def close(self) -> None:
        if not self._open:
            return
        self._open = False
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        for v in self._vehicles.values():
            v.stop_setpoints()
            v.commands.cancel_all("link closed")
        await self._transport.close()
        flush = getattr(self._tlog, "flush", None)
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
        pc = self._pc
        extra = dict(self._c.extra)
        extra.update(
            junk_bytes=pc.junk_bytes,
            truncated=pc.truncated,
            unknown_msgid=pc.unknown_msgid,
            bad_flags=pc.bad_flags,
            signed_unverified=pc.signed_unverified,
            send_errors=self._transport.send_errors,
        )
        return replace(self._c, bad_crc=pc.bad_crc, bad_frames=pc.bad_frames, extra=extra)

    @property
    def local_address(self) -> tuple | None:
        """The bound (host, port) of a UDP link (useful with ``udpin://127.0.0.1:0``)."""
        return self._transport.local_address

    # ---- receive path (Receiver protocol) --------------------------------------------------

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self._c.bytes_in += len(data)
        frames = self._dgram.feed_datagram(data)
        if frames:
            self._dispatch(frames, addr)

    def stream_received(self, data: bytes, addr: Address) -> None:
        self._c.bytes_in += len(data)
        parser = self._streams.get(addr)
        if parser is None:
            parser = self._streams[addr] = FrameParser(self._extras, self._pc)
        frames = parser.feed_stream(data)
        if frames:
            self._dispatch(frames, addr)

    def stream_reset(self, addr: Address) -> None:
        parser = self._streams.get(addr)
        if parser is not None:
            parser.reset()

    def _dispatch(self, frames: list, addr: Address) -> None:
        now = self._clock()
        c = self._c
        tlog = self._tlog
        by_sysid = self._by_sysid
        for msgid, sysid, compid, _seq, payload, raw in frames:
            c.messages_in += 1
            if tlog is not None:
                tlog.write(raw)
            v = by_sysid.get(sysid)
            if v is None:
                c.dropped_unknown_source += 1
                continue
            if (v.owner_comp != compid or v.owner_addr != addr) and not self._admit(
                v, msgid, compid, payload, addr
            ):
                continue
            v.last_heard = now
            if v.lost:
                v.lost = False
                self._emit_event(v.vehicle_id, LinkEvent.VEHICLE_BACK, f"from {addr}")
                self._request_rates(v)
            handler = v.dispatch.get(msgid)
            if handler is not None:
                try:
                    handler(payload, now)
                except Exception:  # a decoder or callback bug must not stop the reader
                    self._count("handler_errors")
                    log.exception("%s: handling message %d failed", v.vehicle_id, msgid)

    def _claims_autopilot(self, msgid: int, compid: int, payload: bytes) -> bool:
        if compid == COMP_AUTOPILOT:
            return True
        if msgid != HEARTBEAT:
            return False
        spec = self._inbound[HEARTBEAT]
        return spec.decode(payload)[spec.slots["autopilot"]] != mavlink.MAV_AUTOPILOT_INVALID

    def _admit(
        self, v: MavlinkVehicle, msgid: int, compid: int, payload: bytes, addr: Address
    ) -> bool:
        """A frame of a target system id from a source other than its owner: take ownership,
        flag a duplicate, or ignore another component."""
        claims = self._claims_autopilot(msgid, compid, payload)
        if v.owner_addr is None or (v.lost and claims):
            if not claims:
                self._count("before_autopilot")
                return False
            first = v.owner_addr is None
            if not first:
                self._count("owner_changed")
                log.warning(
                    "%s: lost vehicle now heard from %s comp %d (was %s comp %s)",
                    v.vehicle_id,
                    addr,
                    compid,
                    v.owner_addr,
                    v.owner_comp,
                )
            v.owner_addr, v.owner_comp = addr, compid
            v.rogues.discard((addr, compid))
            if first:
                self._emit_event(
                    v.vehicle_id,
                    LinkEvent.VEHICLE_SEEN,
                    f"system {v.system_id} comp {compid} at {addr}",
                )
                self._request_rates(v)
            return True
        if claims:
            key = (addr, compid)
            if key not in v.rogues:
                v.rogues.add(key)
                self._c.duplicate_ids += 1
                detail = (
                    f"system id {v.system_id} also claimed by comp {compid} at {addr}; "
                    f"keeping comp {v.owner_comp} at {v.owner_addr}"
                )
                log.warning("%s: %s", v.vehicle_id, detail)
                self._emit_event(v.vehicle_id, LinkEvent.DUPLICATE_ID, detail)
            self._count("duplicate_dropped")
            return False
        self._count("other_component")
        return False

    def _count(self, key: str) -> None:
        extra = self._c.extra
        extra[key] = extra.get(key, 0) + 1

    # ---- send path -------------------------------------------------------------------------

    def _send_to(self, v: MavlinkVehicle, data: bytes) -> bool:
        if v.owner_addr is None and not self._transport.fixed_peer:
            return False
        if not self._transport.send(data, v.owner_addr):
            return False
        self._c.messages_out += 1
        if self._tlog is not None:
            self._tlog.write(data)
        return True

    def _send_heartbeat(self) -> None:
        data = self._encoder.heartbeat()
        if self._transport.fixed_peer:
            sent = self._transport.send(data, None)
        else:
            sent = False
            for addr in {v.owner_addr for v in self._vehicles.values() if v.owner_addr}:
                sent = self._transport.send(data, addr) or sent
        if sent:
            self._c.messages_out += 1
            if self._tlog is not None:
                self._tlog.write(data)

    def _request_rates(self, v: MavlinkVehicle) -> None:
        rates = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.options.position_rate_hz}
        rates.update(self.options.message_rates_hz)
        for msgid, hz in rates.items():
            self._spawn(self._request_rate(v, msgid, hz), f"interval {v.vehicle_id} {msgid}")

    async def _request_rate(self, v: MavlinkVehicle, msgid: int, hz: float) -> None:
        try:
            await v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), 1e6 / hz)
        except CommandError as e:
            self._count("interval_refused")
            log.warning("%s: message %d at %.1f Hz not set: %s", v.vehicle_id, msgid, hz, e.result)
            if msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                v.expected_position_hz = 0.0  # judge link quality by the observed peak rate
        else:
            if msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                v.expected_position_hz = hz

    # ---- timers ----------------------------------------------------------------------------

    def _spawn(self, coro, name: str) -> None:
        if not self._open:
            coro.close()
            return
        task = asyncio.get_running_loop().create_task(coro, name=f"mavlink {name}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _heartbeat_loop(self) -> None:
        while True:
            self._send_heartbeat()
            await asyncio.sleep(self.options.heartbeat_period_s)

    async def _keepalive_loop(self) -> None:
        period = 1.0 / self.options.control_rate_hz
        while True:
            await asyncio.sleep(period)
            now = self._clock()
            for v in self._vehicles.values():
                v.keepalive(now)

    async def _watchdog_loop(self) -> None:
        timeout = self.options.link_loss_timeout_s
        period = min(0.1, timeout / 4)
        while True:
            await asyncio.sleep(period)
            now = self._clock()
            for v in self._vehicles.values():
                if v.owner_addr is not None and not v.lost and now - v.last_heard > timeout:
                    v.lost = True
                    v.stop_setpoints()
                    self._emit_event(
                        v.vehicle_id,
                        LinkEvent.VEHICLE_LOST,
                        f"silent for {now - v.last_heard:.2f} s",
                    )
