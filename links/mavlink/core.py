"""The MAVLink link's protocol state, without I/O: a sans-IO core driven by explicit times.

:class:`LinkCore` is fed bytes and times and answers with what to do; it never reads a clock,
never sleeps and never touches a socket (as h11 does for HTTP, and ``sim.mavlink.core`` for the
simulated vehicles). Inputs, each with ``now`` in seconds on the link's monotonic clock:

- ``receive_datagram(data, addr, now)`` / ``receive_stream(data, addr, now)``: bytes from the
  transport (``addr`` names the source as the transport does);
- ``tick(now)``: timers (GCS heartbeat, set-point keep-alive, link-loss watchdog, command resends
  and timeouts); call it at :meth:`LinkCore.next_deadline` at the latest;
- ``send_command``, ``cancel_command``, ``send_param`` (a parameter read or set,
  :mod:`links.mavlink.parameters`: PARAM_REQUEST_READ / PARAM_SET, answered by the autopilot
  component's PARAM_VALUE), ``set_velocity``, ``begin_zero_stream``... from the vehicle
  handles; ``start(now)`` and ``close()``.

Outputs, in the order they arose, from :meth:`LinkCore.take`: :class:`Transmit` (bytes to send;
report the outcome with :meth:`LinkCore.transmitted`), :class:`~links.base.VehicleTelemetry`
snapshots (only while :attr:`LinkCore.emit_snapshots` is set), :class:`LinkNotice` (vehicle seen,
lost, back, duplicate id) and :class:`CommandDone` (the answer to a ``send_command`` or
``send_param`` ticket).

Routing. Vehicles are kept apart by (link, system id, component id). Each mission vehicle is
matched by system id; frames from other system ids are counted (``dropped_unknown_source``) and
ignored. The first source (address, component) of a target system id that claims to be its
autopilot (component 1, or a HEARTBEAT whose autopilot is not MAV_AUTOPILOT_INVALID from a
component whose type is a vehicle's: a companion computer, camera or gimbal never claims)
becomes the vehicle's *owner*; an owner that is not component 1 gives way to component 1 of the
same address (the autopilot proper, heard after a generic voice); only the owner's frames
update telemetry and answer commands, and replies go to the owner's address. Another source
claiming the same system id is a duplicate: counted (``duplicate_ids``, once per source),
reported (``LinkEvent.DUPLICATE_ID``) and ignored. Once a vehicle is lost and has been silent
for ``owner_rebind_s`` (default 5 s), a new autopilot source may take it over (a vehicle that
rebooted onto another port); the takeover is counted (``owner_changed``) and reported
(``VEHICLE_BACK``, naming both addresses).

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
When a vehicle is first seen (or comes back) the handshake's streams are requested
(:mod:`links.mavlink.streams`: LOCAL_POSITION_NED at ``position_rate_hz``, EXTENDED_SYS_STATE,
SYS_STATUS, BATTERY_STATUS, HOME_POSITION, GPS_GLOBAL_ORIGIN and any ``message_rates_hz``, with
MAV_CMD_SET_MESSAGE_INTERVAL; GPS_GLOBAL_ORIGIN and HOME_POSITION once more with
MAV_CMD_REQUEST_MESSAGE), and any stream that does not start is requested again. A vehicle heard
before :meth:`LinkCore.start` (a TCP peer that speaks the moment it is connected) gets its
requests at ``start``: no request is ever dropped.

Refusals (:mod:`links.mavlink.refusals`): a refused command's error carries the autopilot's
STATUSTEXT reason; when none arrived yet, the answer is held back ``statustext_grace_s`` for
one that follows the COMMAND_ACK.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import replace

from links.base import (
    LinkCounters,
    LinkEvent,
    LinkTarget,
    VehicleTelemetry,
)
from links.mavlink.commands import DUE_EPS_S, Attempt, Finished
from links.mavlink.framing import Frame, FrameParser, ParseCounters
from links.mavlink.guard import FrameGuard
from links.mavlink.handshake import HandshakeMixin
from links.mavlink.messages import Encoder, Inbound, crc_extras, mavlink
from links.mavlink.options import MavlinkOptions
from links.mavlink.outbound import OutboundMixin
from links.mavlink.outputs import CommandDone, LinkNotice, Output, Transmit, TxKind
from links.mavlink.ownership import OwnershipMixin
from links.mavlink.parameters import ParamDone, ParamSend
from links.mavlink.signing import SigningState
from links.mavlink.state import Address, VehicleState
from links.mavlink.telemetry import INBOUND_IDS

__all__ = ["CommandDone", "LinkCore", "LinkNotice", "Output", "Transmit", "TxKind"]

log = logging.getLogger(__name__)

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
COMP_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
MAX_UNKNOWN_SYSIDS = 16  # foreign system ids remembered for diagnoses


class LinkCore(HandshakeMixin, OwnershipMixin, OutboundMixin):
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
        # Telemetry, and PARAM_VALUE for the parameter protocol (links.mavlink.parameters).
        self._inbound = Inbound.table(dict.fromkeys((*INBOUND_IDS, PARAM_VALUE)))
        self._tlog = options.tlog
        self._command_out: list[Attempt | Finished | ParamSend | ParamDone] = []
        self._by_sysid: dict[int, VehicleState] = {}
        self._vehicles: dict[str, VehicleState] = {}
        # The vehicles that may have a command, parameter or stream-request deadline: the
        # timers scan these, not every vehicle (a large shard is idle nearly always). Added
        # wherever such a deadline can begin (:meth:`_arm_timers`), dropped when idle.
        self._timed: dict[str, VehicleState] = {}
        for t in targets:
            self._add_target(t, created_s)
        self._out: list[Output] = []
        self._tickets = itertools.count(1)
        self._init_handshake(options)
        # For diagnoses: bytes of the frames of each target system id, and foreign system ids.
        self.bytes_by_sysid: dict[int, int] = {}
        self.unknown_sysids: set[int] = set()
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
        plans = self._plans
        idle = []
        for vid, v in self._timed.items():
            busy = False
            if v.commands.busy():
                busy = True
                t = min(t, v.commands.next_deadline())
            if v.params.busy():
                busy = True
                t = min(t, v.params.next_deadline())
            p = plans[vid].next_deadline()
            if p < t:
                t = p
            if not busy and p == math.inf:
                idle.append(vid)
        for vid in idle:
            del self._timed[vid]
        return min(t, self._handshake_deadline())

    def _arm_timers(self, v: VehicleState) -> None:
        """``v`` may have a deadline from now on (a command, parameter or stream request)."""
        self._timed[v.vehicle_id] = v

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
        # Vehicles heard before the start (a TCP peer speaks as soon as it is connected, while
        # the link is still opening) get their requests now.
        for v in self._vehicles.values():
            if v.owner_addr is not None:
                self._request_streams(v, now)
        if self._command_out:
            self._pump(now)
        self.timers_changed = True

    def close(self) -> None:
        """Stop the timers and set points; every command in flight fails ("link closed")."""
        self._started = False
        self._next_heartbeat = self._next_keepalive = self._next_watchdog = math.inf
        for v in self._vehicles.values():
            v.setpoints.stop()
            v.commands.cancel_all("link closed")
            v.params.cancel_all("link closed")
        self._handshake_close()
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
        for v in list(self._timed.values()):
            if v.commands.busy():
                v.commands.tick(now)
            if v.params.busy():
                v.params.tick(now)
        self._handshake_tick(now)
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
        heard_bytes = self.bytes_by_sysid
        plans = self._plans
        for msgid, sysid, compid, _seq, payload, raw in frames:
            c.messages_in += 1
            if tlog is not None and not signing:
                tlog.write(raw)
            v = by_sysid.get(sysid)
            if v is None:
                c.dropped_unknown_source += 1
                if len(self.unknown_sysids) < MAX_UNKNOWN_SYSIDS:
                    self.unknown_sysids.add(sysid)
                continue
            heard_bytes[sysid] = heard_bytes.get(sysid, 0) + len(raw)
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
            plan = plans[v.vehicle_id]
            if msgid in plan.waiting:
                plan.heard(msgid)
            handler = v.dispatch.get(msgid)
            if handler is None:
                if self._trim and msgid not in v.trimmed:
                    self._trim_stream(v, msgid, now)
                continue
            try:
                changed = handler(payload, now)
            except Exception:  # a decoder bug must not stop the reader
                self.count("handler_errors")
                log.exception("%s: handling message %d failed", v.vehicle_id, msgid)
                continue
            if v.telemetry.notices:  # placed, an origin conflict, a STATUSTEXT, identity
                for event, detail in v.telemetry.notices:
                    self._notice(v, event, detail)
                v.telemetry.notices.clear()
            if msgid == STATUSTEXT and self._held:
                self._release_held(v, now)
            if changed:
                v.changed()
                if emit:
                    out.append(v.build(now))
        if self._command_out:
            self._pump(now)

    def _notice(self, v: VehicleState, event: LinkEvent, detail: str) -> None:
        self._out.append(LinkNotice(v.vehicle_id, event, detail))
