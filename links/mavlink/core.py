"""The MAVLink link's protocol state, without I/O: a sans-IO core driven by explicit times.

:class:`LinkCore` is fed bytes and times and answers with what to do; it never reads a clock,
never sleeps and never touches a socket (as h11 does for HTTP, and ``sim.mavlink.core`` for the
simulated vehicles). Inputs, each with ``now`` in seconds on the link's monotonic clock:

- ``receive_datagram(data, addr, now)`` / ``receive_stream(data, addr, now)``: bytes from the
  transport (``addr`` names the source as the transport does);
- ``tick(now)``: timers (GCS heartbeat, set-point keep-alive, link-loss watchdog, command resends
  and timeouts); call it at :meth:`LinkCore.next_deadline` at the latest;
- ``send_command``, ``cancel_command``, ``set_velocity``, ``begin_zero_stream``... from the
  vehicle handles; ``start(now)`` and ``close()``.

Outputs, in the order they arose, from :meth:`LinkCore.take`: :class:`Transmit` (bytes to send;
report the outcome with :meth:`LinkCore.transmitted`), :class:`~links.base.VehicleTelemetry`
snapshots (only while :attr:`LinkCore.emit_snapshots` is set), :class:`LinkNotice` (vehicle seen,
lost, back, duplicate id) and :class:`CommandDone` (the answer to a ``send_command`` ticket).

Routing. Vehicles are kept apart by (link, system id, component id). Each mission vehicle is
matched by system id; frames from other system ids are counted (``dropped_unknown_source``) and
ignored. The first source (address, component) of a target system id that claims to be its
autopilot (component 1, or a HEARTBEAT whose autopilot is not MAV_AUTOPILOT_INVALID) becomes the
vehicle's *owner*; only the owner's frames update telemetry and answer commands, and replies go
to the owner's address. Another source claiming the same system id is a duplicate: counted
(``duplicate_ids``, once per source), reported (``LinkEvent.DUPLICATE_ID``) and ignored. Once a
vehicle is lost and has been silent for ``owner_rebind_s`` (default 5 s), a new
autopilot source may take it over (a vehicle that rebooted onto another port); the takeover is
counted (``owner_changed``) and reported (``VEHICLE_BACK``, naming both addresses).

Signing (:mod:`links.mavlink.guard`, :mod:`links.mavlink.signing`): with a key, every frame sent
is signed, and every frame for a mission vehicle is checked *before* routing: an unsigned,
forged, replayed or stale frame is counted by reason, reported once per (system id, address,
reason) as ``DUPLICATE_ID`` (someone claims the vehicle's id without the key) and never reaches
ownership, telemetry or commands. Without signing, ownership is a detection (the first source
wins; a second one is reported); with signing, a source without the key can never own a
vehicle, nor keep it "heard".

Timers (from :meth:`LinkCore.start` on): a GCS HEARTBEAT every ``heartbeat_period_s``; the
set-point keep-alive at ``control_rate_hz`` (:mod:`links.mavlink.setpoints`); the link-loss
watchdog every ``min(0.1, loss_timeout_s / 4)`` s; command resends (:mod:`links.mavlink.commands`).
When a vehicle is first seen (or comes back) its LOCAL_POSITION_NED rate (and any
``message_rates_hz``) is requested with MAV_CMD_SET_MESSAGE_INTERVAL.
"""

from __future__ import annotations

import enum
import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from links.base import CommandError, LinkCounters, LinkEvent, LinkTarget, VehicleTelemetry
from links.mavlink.commands import DUE_EPS_S, Attempt, Finished, Params
from links.mavlink.framing import Frame, FrameParser, ParseCounters
from links.mavlink.guard import FrameGuard
from links.mavlink.messages import Encoder, Inbound, crc_extras, mavlink
from links.mavlink.options import MavlinkOptions
from links.mavlink.signing import SigningState
from links.mavlink.state import Address, VehicleState
from links.mavlink.telemetry import INBOUND_IDS

__all__ = ["CommandDone", "LinkCore", "LinkNotice", "Output", "Transmit", "TxKind"]

log = logging.getLogger(__name__)

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
COMP_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
NO_ADDRESS = "vehicle not connected (no address)"
MAX_ROGUES = 64  # duplicate sources remembered (and reported) per vehicle; more are only counted


class TxKind(enum.Enum):
    HEARTBEAT = "heartbeat"
    COMMAND = "command"
    SETPOINT = "setpoint"


@dataclass(frozen=True)
class Transmit:
    """Send ``data`` to every address in ``addrs`` (None: the transport's one fixed peer), then
    report with :meth:`LinkCore.transmitted` whether any send was handed to the OS."""

    data: bytes
    addrs: tuple[Address | None, ...]
    kind: TxKind
    vehicle_id: str | None = None
    ticket: int | None = None
    at: float = 0.0  # s, when it was packed


@dataclass(frozen=True)
class LinkNotice:
    """A link event for one vehicle (what :meth:`links.base.Link.on_event` callbacks get)."""

    vehicle_id: str
    event: LinkEvent
    detail: str = ""


@dataclass(frozen=True)
class CommandDone:
    """The answer to :meth:`LinkCore.send_command` ticket ``ticket``: accepted when ``error`` is
    None, else the :class:`~links.base.CommandError` (or ``CommandTimeout``) to raise."""

    ticket: int
    vehicle_id: str
    error: CommandError | None


Output = Transmit | VehicleTelemetry | LinkNotice | CommandDone


class LinkCore:
    """The protocol state of one MAVLink link endpoint and the vehicles behind it.

    Args:
        targets: the mission's vehicles on this link; each needs a ``system_id`` 1..255.
        options: the link's options.
        uri: named in errors.
        fixed_peer: the transport sends everything to one place (udpout, tcp, serial), so a
            vehicle can be sent to before it was heard.
        created_s: the link's creation time, s (zero of the set points' ``time_boot_ms``).
        signing: the signing state to use (tests inject one with their own wall clock);
            default: one for ``options.signing_key``, or none without a key.
    """

    def __init__(
        self,
        targets: Sequence[LinkTarget],
        options: MavlinkOptions,
        *,
        uri: str = "",
        fixed_peer: bool = False,
        created_s: float = 0.0,
        signing: SigningState | None = None,
    ) -> None:
        self.options = options
        self.uri = uri
        self.fixed_peer = fixed_peer
        self._counters = LinkCounters()
        self._pc = ParseCounters()
        self._extras = crc_extras()
        self._dgram = FrameParser(self._extras, self._pc)
        self._streams: dict[Address, FrameParser] = {}
        self._encoder = Encoder(options.gcs_system_id, options.gcs_component_id)
        if signing is None and options.signing_key is not None:
            signing = SigningState(options.signing_key)
        self.guard = FrameGuard(signing, self._extras)
        self._rebind_s = max(options.loss_timeout_s, options.owner_rebind_s)
        self._inbound = Inbound.table(INBOUND_IDS)
        self._tlog = options.tlog
        self._command_out: list[Attempt | Finished] = []
        self._by_sysid: dict[int, VehicleState] = {}
        self._vehicles: dict[str, VehicleState] = {}
        for t in targets:
            self._add_target(t, created_s)
        self._out: list[Output] = []
        self._tickets = itertools.count(1)
        self._rate_requests: dict[int, tuple[int, float]] = {}  # ticket -> (msgid, Hz)
        self._started = False
        self._heartbeat_period = options.heartbeat_period_s
        self._keepalive_period = 1.0 / options.control_rate_hz
        self._watchdog_period = min(0.1, options.loss_timeout_s / 4)
        self._next_heartbeat = self._next_keepalive = self._next_watchdog = math.inf
        self.emit_snapshots = False
        self.timers_changed = False  # a command deadline was set since the flag was cleared

    def _add_target(self, t: LinkTarget, created_s: float) -> None:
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
        v = VehicleState(
            vehicle_id=t.vehicle_id,
            system_id=sid,
            options=self.options,
            inbound=self._inbound,
            command_out=self._command_out,
            created_s=created_s,
        )
        self._by_sysid[sid] = v
        self._vehicles[t.vehicle_id] = v

    # ---- outputs and queries ---------------------------------------------------------------

    def take(self) -> list[Output]:
        """Everything to do since the last call, in order (and forget it)."""
        out = self._out
        if out:
            self._out = []
        return out

    def vehicle(self, vehicle_id: str) -> VehicleState:
        return self._vehicles[vehicle_id]

    def vehicle_ids(self) -> list[str]:
        return list(self._vehicles)

    def snapshot(self, vehicle_id: str, now: float) -> VehicleTelemetry | None:
        return self._vehicles[vehicle_id].snapshot(now)

    def connected(self, vehicle_id: str, now: float) -> bool:
        return self._vehicles[vehicle_id].connected(now)

    def counters(self, **extra: int) -> LinkCounters:
        """A snapshot: the link's own counts, what the parser rejected, and ``extra``."""
        pc = self._pc
        merged = dict(self._counters.extra)
        merged.update(
            junk_bytes=pc.junk_bytes,
            truncated=pc.truncated,
            unknown_msgid=pc.unknown_msgid,
            bad_flags=pc.bad_flags,
            signed_unverified=pc.signed_unverified - self.guard.signed_checked(),
            **self.guard.counts,
            **extra,
        )
        return replace(self._counters, bad_crc=pc.bad_crc, bad_frames=pc.bad_frames, extra=merged)

    def count(self, key: str) -> None:
        extra = self._counters.extra
        extra[key] = extra.get(key, 0) + 1

    def next_deadline(self) -> float:
        """When :meth:`tick` must run next at the latest, s (inf before :meth:`start`)."""
        if not self._started:
            return math.inf
        t = min(self._next_heartbeat, self._next_keepalive, self._next_watchdog)
        for v in self._vehicles.values():
            if v.commands.busy():
                t = min(t, v.commands.next_deadline())
        return t

    # ---- life cycle and timers ---------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin the timers (the first GCS heartbeat goes out now) and the rate requests."""
        if self._started:
            return
        self._started = True
        self._heartbeat(now)
        self._next_heartbeat = now + self._heartbeat_period
        self._next_keepalive = now + self._keepalive_period
        self._next_watchdog = now + self._watchdog_period

    def close(self) -> None:
        """Stop the timers and set points; every command in flight fails ("link closed")."""
        self._started = False
        self._next_heartbeat = self._next_keepalive = self._next_watchdog = math.inf
        for v in self._vehicles.values():
            v.setpoints.stop()
            v.commands.cancel_all("link closed")
        self._pump(math.inf)

    def tick(self, now: float) -> None:
        """Run every timer that is due at ``now``."""
        if not self._started:
            return
        due = now + DUE_EPS_S
        if due >= self._next_heartbeat:
            self._heartbeat(now)
            self._next_heartbeat = now + self._heartbeat_period
        if due >= self._next_keepalive:
            for v in self._vehicles.values():
                if v.setpoints.keepalive_due(now):
                    self._send_setpoint(v, now)
            self._next_keepalive = now + self._keepalive_period
        if due >= self._next_watchdog:
            self._watchdog(now)
            self._next_watchdog = now + self._watchdog_period
        for v in self._vehicles.values():
            if v.commands.busy():
                v.commands.tick(now)
        if self._command_out:
            self._pump(now)

    def _watchdog(self, now: float) -> None:
        timeout = self.options.loss_timeout_s
        for v in self._vehicles.values():
            if v.owner_addr is not None and not v.lost and now - v.last_heard > timeout:
                v.lost = True
                v.setpoints.stop()
                self._notice(v, LinkEvent.VEHICLE_LOST, f"silent for {now - v.last_heard:.2f} s")

    def _heartbeat(self, now: float) -> None:
        if self.fixed_peer:
            addrs: tuple[Address | None, ...] = (None,)
        else:
            owners = (v.owner_addr for v in self._vehicles.values() if v.owner_addr is not None)
            addrs = tuple(dict.fromkeys(owners))
            if not addrs:
                return
        data = self.guard.outgoing(self._encoder.heartbeat())
        self._out.append(Transmit(data, addrs, TxKind.HEARTBEAT, at=now))

    # ---- receive path ------------------------------------------------------------------------

    def receive_datagram(self, data: bytes, addr: Address, now: float) -> None:
        """One whole datagram from ``addr`` (parsed on its own: nothing carries over)."""
        self._counters.bytes_in += len(data)
        frames = self._dgram.feed_datagram(data)
        if frames:
            self._dispatch(frames, addr, now)

    def receive_stream(self, data: bytes, addr: Address, now: float) -> None:
        """The next chunk of the byte stream ``addr`` (TCP, serial); a partial frame is kept."""
        self._counters.bytes_in += len(data)
        parser = self._streams.get(addr)
        if parser is None:
            parser = self._streams[addr] = FrameParser(self._extras, self._pc)
        frames = parser.feed_stream(data)
        if frames:
            self._dispatch(frames, addr, now)

    def reset_stream(self, addr: Address) -> None:
        """The stream ``addr`` (re)connected: forget any partial frame."""
        parser = self._streams.get(addr)
        if parser is not None:
            parser.reset()

    def _dispatch(self, frames: list[Frame], addr: Address, now: float) -> None:
        c = self._counters
        tlog = self._tlog
        by_sysid = self._by_sysid
        out = self._out
        emit = self.emit_snapshots
        guard = self.guard
        signing = guard.on
        verify = guard.signing.verify if guard.signing is not None else None
        for msgid, sysid, compid, _seq, payload, raw in frames:
            c.messages_in += 1
            if tlog is not None and not signing:
                tlog.write(raw)
            v = by_sysid.get(sysid)
            if v is None:
                c.dropped_unknown_source += 1
                continue
            if verify is not None:
                why = verify(raw, msgid, sysid, compid)  # counted by reason
                if why is not None:
                    if guard.first_report(sysid, addr, why):
                        detail = guard.describe(sysid, addr, why)
                        log.warning("%s: %s", v.vehicle_id, detail)
                        self._notice(v, LinkEvent.DUPLICATE_ID, detail)
                    continue
                if tlog is not None:
                    logged = guard.for_log(raw, msgid)
                    if logged is not None:
                        tlog.write(logged)
            if (v.owner_comp != compid or v.owner_addr != addr) and not self._admit(
                v, msgid, compid, payload, addr, now
            ):
                continue
            v.last_heard = now
            if v.lost:
                v.lost = False
                self._notice(v, LinkEvent.VEHICLE_BACK, f"from {addr}")
                self._request_rates(v, now)
            handler = v.dispatch.get(msgid)
            if handler is None:
                continue
            try:
                changed = handler(payload, now)
            except Exception:  # a decoder bug must not stop the reader
                self.count("handler_errors")
                log.exception("%s: handling message %d failed", v.vehicle_id, msgid)
                continue
            if changed:
                v.changed()
                if emit:
                    out.append(v.build(now))
        if self._command_out:
            self._pump(now)

    def _claims_autopilot(self, msgid: int, compid: int, payload: bytes) -> bool:
        if compid == COMP_AUTOPILOT:
            return True
        if msgid != HEARTBEAT:
            return False
        spec = self._inbound[HEARTBEAT]
        return spec.decode(payload)[spec.slots["autopilot"]] != mavlink.MAV_AUTOPILOT_INVALID

    def _admit(
        self, v: VehicleState, msgid: int, compid: int, payload: bytes, addr: Address, now: float
    ) -> bool:
        """A frame of a target system id from a source other than its owner: take ownership,
        flag a duplicate, or ignore another component."""
        claims = self._claims_autopilot(msgid, compid, payload)
        silent = now - v.last_heard
        if v.owner_addr is None or (claims and v.lost and silent >= self._rebind_s):
            if not claims:
                self.count("before_autopilot")
                return False
            first = v.owner_addr is None
            previous = (v.owner_addr, v.owner_comp)
            v.owner_addr, v.owner_comp = addr, compid
            v.rogues.discard((addr, compid))
            if first:
                self._notice(
                    v, LinkEvent.VEHICLE_SEEN, f"system {v.system_id} comp {compid} at {addr}"
                )
                self._request_rates(v, now)
            else:
                self.count("owner_changed")
                detail = (
                    f"from {addr} comp {compid}, a new source (was {previous[0]} comp "
                    f"{previous[1]}, silent for {silent:.1f} s)"
                )
                log.warning("%s: system id %d now %s", v.vehicle_id, v.system_id, detail)
                v.lost = False
                self._notice(v, LinkEvent.VEHICLE_BACK, detail)
                self._request_rates(v, now)  # it may have rebooted
            return True
        if claims:
            key = (addr, compid)
            if key not in v.rogues and len(v.rogues) < MAX_ROGUES:
                v.rogues.add(key)
                self._counters.duplicate_ids += 1
                how = "validly signed, " if self.guard.on else ""
                detail = (
                    f"system id {v.system_id} also claimed ({how}comp {compid}) at {addr}; "
                    f"keeping comp {v.owner_comp} at {v.owner_addr}"
                )
                log.warning("%s: %s", v.vehicle_id, detail)
                self._notice(v, LinkEvent.DUPLICATE_ID, detail)
            self.count("duplicate_dropped")
            return False
        self.count("other_component")
        return False

    def _notice(self, v: VehicleState, event: LinkEvent, detail: str) -> None:
        self._out.append(LinkNotice(v.vehicle_id, event, detail))

    # ---- commands ----------------------------------------------------------------------------

    def send_command(self, vehicle_id: str, command: int, params: Params, now: float) -> int:
        """Start COMMAND_LONG ``command`` to a vehicle; returns the ticket its
        :class:`CommandDone` will carry (possibly already queued, when it cannot be sent)."""
        v = self._vehicles[vehicle_id]
        ticket = next(self._tickets)
        v.commands.submit(ticket, command, params, now)
        self._pump(now)
        return ticket

    def cancel_command(self, vehicle_id: str, ticket: int, now: float) -> None:
        """Give up on ticket ``ticket`` (no :class:`CommandDone` follows; no more resends)."""
        self._vehicles[vehicle_id].commands.cancel(ticket, now)
        self._pump(now)

    def _request_rates(self, v: VehicleState, now: float) -> None:
        if not self._started:
            return
        rates = {LOCAL_POSITION_NED: self.options.position_rate_hz}
        rates.update(self.options.message_rates_hz)
        for msgid, hz in rates.items():
            ticket = next(self._tickets)
            self._rate_requests[ticket] = (msgid, hz)
            params: Params = (float(msgid), 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0)
            v.commands.submit(ticket, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, params, now)

    def _rate_answered(self, v: VehicleState, msgid: int, hz: float, error: CommandError | None):
        if not self._started:
            return  # the link closed with the request in flight
        if error is not None:
            self.count("interval_refused")
            log.warning(
                "%s: message %d at %.1f Hz not set: %s", v.vehicle_id, msgid, hz, error.result
            )
            if msgid == LOCAL_POSITION_NED:
                v.expected_position_hz = 0.0  # judge link quality by the observed peak rate
        elif msgid == LOCAL_POSITION_NED:
            v.expected_position_hz = hz

    def _pump(self, now: float) -> None:
        """Turn the command trackers' attempts into transmits and their results into answers."""
        pending = self._command_out
        while pending:
            batch = pending[:]
            pending.clear()
            for item in batch:
                v = self._vehicles[item.vehicle_id]
                if isinstance(item, Attempt):
                    data = self._encoder.command_long(
                        v.system_id, v.owner_comp or 1, item.command, item.confirmation,
                        item.params,
                    )
                    if not self._to_vehicle(v, data, TxKind.COMMAND, now, item.ticket):
                        v.commands.fail(item.ticket, NO_ADDRESS, now)
                    self.timers_changed = True
                    continue
                rate = self._rate_requests.pop(item.ticket, None)
                if rate is not None:
                    self._rate_answered(v, rate[0], rate[1], item.error)
                else:
                    self._out.append(CommandDone(item.ticket, item.vehicle_id, item.error))

    # ---- set points and sending --------------------------------------------------------------

    def set_velocity(self, vehicle_id: str, velocity_enu: object, now: float) -> None:
        """Follow a new velocity set point, (3,) m/s world ENU, sent at once. Anything that is
        not three finite numbers is logged and ignored."""
        v = self._vehicles[vehicle_id]
        try:
            vn, ve, vd = v.telemetry.frame.velocity_to_local(
                np.asarray(velocity_enu, dtype=float)
            )
        except (TypeError, ValueError, IndexError) as e:
            log.warning("%s: set_velocity(%r) ignored: %s", vehicle_id, velocity_enu, e)
            return
        if not (math.isfinite(vn) and math.isfinite(ve) and math.isfinite(vd)):
            log.warning("%s: non-finite velocity set point ignored", vehicle_id)
            return
        v.setpoints.follow((vn, ve, vd), now)
        self._send_setpoint(v, now)

    def stop_setpoints(self, vehicle_id: str) -> None:
        self._vehicles[vehicle_id].setpoints.stop()

    def begin_zero_stream(self, vehicle_id: str, now: float) -> None:
        """Stream zero velocity (sent now, then at the keep-alive rate, however long) until
        :meth:`end_zero_stream`."""
        v = self._vehicles[vehicle_id]
        v.setpoints.begin_zero()
        self._send_setpoint(v, now)

    def end_zero_stream(self, vehicle_id: str, now: float) -> None:
        """End the forced zero stream; the keep-alive window starts now."""
        self._vehicles[vehicle_id].setpoints.end_zero(now)

    def _send_setpoint(self, v: VehicleState, now: float) -> None:
        sp = v.setpoints.setpoint
        if sp is None:
            return
        ms = int((now - v.created_s) * 1000.0)
        data = self._encoder.velocity_setpoint(
            ms, v.system_id, v.owner_comp or 1, sp[0], sp[1], sp[2]
        )
        self._to_vehicle(v, data, TxKind.SETPOINT, now)

    def _to_vehicle(
        self, v: VehicleState, data: bytes, kind: TxKind, now: float, ticket: int | None = None
    ) -> bool:
        if v.owner_addr is None and not self.fixed_peer:
            return False
        data = self.guard.outgoing(data)
        self._out.append(Transmit(data, (v.owner_addr,), kind, v.vehicle_id, ticket, now))
        return True

    def transmitted(self, tx: Transmit, ok: bool) -> None:
        """The outcome of one :class:`Transmit`: ``ok`` when the transport took the bytes."""
        if ok:
            self._counters.messages_out += 1
            if self._tlog is not None:
                logged = self.guard.for_log(tx.data, tx.data[7] | (tx.data[8] << 8))
                if logged is not None:
                    self._tlog.write(logged)
            if tx.kind is TxKind.SETPOINT and tx.vehicle_id is not None:
                self._vehicles[tx.vehicle_id].setpoints.note_sent(tx.at)
            return
        if tx.kind is TxKind.COMMAND and tx.vehicle_id is not None and tx.ticket is not None:
            self._vehicles[tx.vehicle_id].commands.fail(tx.ticket, NO_ADDRESS, tx.at)
            self._pump(tx.at)
