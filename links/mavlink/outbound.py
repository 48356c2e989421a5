"""The link core's outbound side: commands and parameter requests through each vehicle's
trackers, velocity set points, and what became of each transmit (a mixin of
:class:`links.mavlink.core.LinkCore`; pure state, times in seconds on the link's clock)."""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from links.mavlink.commands import Attempt, Finished, Params
from links.mavlink.messages import mavlink
from links.mavlink.outputs import NO_ADDRESS, CommandDone, Transmit, TxKind
from links.mavlink.parameters import ParamDone, ParamSend
from links.mavlink.refusals import with_reason
from links.mavlink.state import VehicleState

if TYPE_CHECKING:
    from links.mavlink.core import LinkCore  # (core.py imports this module)

__all__ = ["OutboundMixin"]

log = logging.getLogger(__name__)

COMP_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1


class OutboundMixin:
    """Commands, parameters and set points out, for :class:`~links.mavlink.core.LinkCore`."""

    # ---- commands ----------------------------------------------------------------------------

    def send_command(
        self: LinkCore, vehicle_id: str, command: int, params: Params, now: float
    ) -> int:
        """Start COMMAND_LONG ``command`` to a vehicle; returns the ticket its
        :class:`CommandDone` will carry (possibly already queued, when it cannot be sent)."""
        v = self._vehicles[vehicle_id]
        ticket = next(self._tickets)
        self._arm_timers(v)
        v.commands.submit(ticket, command, params, now)
        self._pump(now)
        return ticket

    def cancel_command(self: LinkCore, vehicle_id: str, ticket: int, now: float) -> None:
        """Give up on ticket ``ticket`` (no :class:`CommandDone` follows; no more resends)."""
        v = self._vehicles[vehicle_id]
        v.commands.cancel(ticket, now)
        v.params.cancel(ticket, now)
        self._pump(now)

    def send_param(
        self: LinkCore, vehicle_id: str, name: str, value: float | None, param_type: int, now: float
    ) -> int:
        """Read parameter ``name`` of a vehicle (``value`` None: PARAM_REQUEST_READ) or set it
        (PARAM_SET, MAV_PARAM_TYPE ``param_type``); returns the ticket whose
        :class:`CommandDone` carries the :class:`~links.mavlink.parameters.ParamValue` the
        vehicle answered with (:mod:`links.mavlink.parameters`)."""
        v = self._vehicles[vehicle_id]
        ticket = next(self._tickets)
        self._arm_timers(v)
        if value is None:
            v.params.read(ticket, name, now)
        else:
            v.params.set(ticket, name, value, param_type, now)
        self._pump(now)
        return ticket

    def _pump(self: LinkCore, now: float) -> None:
        """Turn the command trackers' attempts into transmits and their results into answers."""
        pending = self._command_out
        while pending:
            batch = pending[:]
            pending.clear()
            for item in batch:
                v = self._vehicles[item.vehicle_id]
                if isinstance(item, ParamSend):
                    data = self._param_frame(v, item)
                    if not self._to_vehicle(v, data, TxKind.COMMAND, now, item.ticket):
                        v.params.fail(item.ticket, NO_ADDRESS, now)
                    self.timers_changed = True
                    continue
                if isinstance(item, ParamDone):
                    self._out.append(
                        CommandDone(item.ticket, item.vehicle_id, item.error, item.value)
                    )
                    continue
                if isinstance(item, Attempt):
                    data = self._encoder.command_long(
                        v.system_id,
                        v.owner_comp or 1,
                        item.command,
                        item.confirmation,
                        item.params,
                    )
                    if not self._to_vehicle(v, data, TxKind.COMMAND, now, item.ticket):
                        v.commands.fail(item.ticket, NO_ADDRESS, now)
                    self.timers_changed = True
                    continue
                if not self._handshake_answer(v, item, now):
                    self._out.append(CommandDone(item.ticket, item.vehicle_id, item.error))

    def _param_frame(self: LinkCore, v: VehicleState, item: ParamSend) -> bytes:
        comp = v.owner_comp or COMP_AUTOPILOT
        name = item.name.encode("ascii")
        if item.value is None:
            msg = mavlink.MAVLink_param_request_read_message(v.system_id, comp, name, -1)
        else:
            msg = mavlink.MAVLink_param_set_message(
                v.system_id, comp, name, item.wire, item.param_type
            )
        return self._encoder.pack(msg)

    def _answer(self: LinkCore, done: Finished, now: float) -> None:
        """Hand out a held refusal, with the autopilot's reason if it gave one."""
        error = done.error
        if error is not None:
            reason = self._reason(done, now)
            if reason:
                error = with_reason(error, reason)
                self.count("refusal_reasons")
        self._out.append(CommandDone(done.ticket, done.vehicle_id, error))

    # ---- set points and sending --------------------------------------------------------------

    def set_velocity(self: LinkCore, vehicle_id: str, velocity_enu: object, now: float) -> None:
        """Follow a new velocity set point, (3,) m/s world ENU, sent at once. Anything that is
        not three finite numbers is logged and ignored."""
        v = self._vehicles[vehicle_id]
        try:
            if type(velocity_enu) is np.ndarray and velocity_enu.shape == (3,):
                # The planner's (3,) array: read once as floats, ENU -> NED as
                # LocalFrame.velocity_to_local does (velocities need no origin).
                e, n, u = velocity_enu.tolist()
                vn, ve, vd = float(n), float(e), -float(u)
            else:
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

    def stop_setpoints(self: LinkCore, vehicle_id: str) -> None:
        self._vehicles[vehicle_id].setpoints.stop()

    def begin_zero_stream(self: LinkCore, vehicle_id: str, now: float) -> None:
        """Stream zero velocity (sent now, then at the keep-alive rate, however long) until
        :meth:`end_zero_stream`."""
        v = self._vehicles[vehicle_id]
        v.setpoints.begin_zero()
        self._send_setpoint(v, now)

    def end_zero_stream(self: LinkCore, vehicle_id: str, now: float) -> None:
        """End the forced zero stream; the keep-alive window starts now."""
        self._vehicles[vehicle_id].setpoints.end_zero(now)

    def _send_setpoint(self: LinkCore, v: VehicleState, now: float) -> None:
        sp = v.setpoints.setpoint
        if sp is None:
            return
        ms = int((now - v.created_s) * 1000.0)
        data = self._encoder.velocity_setpoint(
            ms, v.system_id, v.owner_comp or 1, sp[0], sp[1], sp[2]
        )
        self._to_vehicle(v, data, TxKind.SETPOINT, now)

    def _to_vehicle(
        self: LinkCore,
        v: VehicleState,
        data: bytes,
        kind: TxKind,
        now: float,
        ticket: int | None = None,
    ) -> bool:
        if v.owner_addr is None and not self.fixed_peer:
            return False
        data = self.guard.outgoing(data)
        self._out.append(Transmit(data, (v.owner_addr,), kind, v.vehicle_id, ticket, now))
        return True

    def transmitted(self: LinkCore, tx: Transmit, ok: bool) -> None:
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
            v = self._vehicles[tx.vehicle_id]
            v.commands.fail(tx.ticket, NO_ADDRESS, tx.at)  # (tickets are unique: one of the
            v.params.fail(tx.ticket, NO_ADDRESS, tx.at)  # two trackers knows it)
            self._pump(tx.at)
