"""The link core's handshake with each vehicle: the streams it requests (and requests again),
and the refusals it answers with the autopilot's reason (a mixin of
:class:`links.mavlink.core.LinkCore`; pure state, times in seconds on the link's clock).

- Streams (:mod:`links.mavlink.streams`): on a vehicle's first frame, or its return, its
  :class:`~links.mavlink.streams.StreamPlan` begins; every interval request that is due is sent
  as MAV_CMD_SET_MESSAGE_INTERVAL and the one-off ones as MAV_CMD_REQUEST_MESSAGE, through the
  vehicle's command tracker (retries, timeouts) as tickets nobody awaits. Before the core is
  started the requests wait: :meth:`LinkCore.start` sends them (a TCP peer may speak while the
  link is still opening). Counters: ``stream_requests`` (interval requests sent, re-requests
  included), ``interval_refused``, ``stream_gave_up``, ``request_refused``.
- Refusals (:mod:`links.mavlink.refusals`): a refused command's answer carries the autopilot's
  STATUSTEXT reason; when no text has come yet, the answer waits up to ``statustext_grace_s``
  for one (released at once when a STATUSTEXT of that vehicle arrives). Counter:
  ``refusal_reasons`` (refusals answered with a reason).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

from links.base import CommandError, CommandTimeout
from links.mavlink.commands import DUE_EPS_S, Finished, Params
from links.mavlink.messages import mavlink
from links.mavlink.options import MavlinkOptions
from links.mavlink.refusals import NO_GRACE, reason_for
from links.mavlink.streams import REQUESTED_ONCE, StreamPlan, requested_rates

if TYPE_CHECKING:
    from links.mavlink.core import LinkCore  # (core.py imports this module)
    from links.mavlink.state import VehicleState

__all__ = ["HandshakeMixin"]

log = logging.getLogger(__name__)

LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
TRIMMED_GLOBAL_POSITION_HZ = 1.0  # with trim_streams: only its home altitude is read
SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE


class HandshakeMixin:
    """Stream requests and refusal reasons, for :class:`~links.mavlink.core.LinkCore`."""

    def _init_handshake(self: LinkCore, options: MavlinkOptions) -> None:
        self._rate_requests: dict[int, tuple[int, float]] = {}  # ticket -> (msgid, Hz)
        self._once_requests: dict[int, int] = {}  # ticket -> msgid (REQUEST_MESSAGE)
        rates = requested_rates(options.position_rate_hz, options.message_rates_hz)
        if options.trim_streams and GLOBAL_POSITION_INT not in options.message_rates_hz:
            rates[GLOBAL_POSITION_INT] = TRIMMED_GLOBAL_POSITION_HZ
        # trim_streams: the ids never asked to stop (requested, or decoded), and the requests
        # to stop a stream in flight (ticket -> msgid).
        self._trim = options.trim_streams
        self._keep_streams = frozenset(rates)
        self._trim_requests: dict[int, int] = {}
        self._plans = {
            vid: StreamPlan(rates, REQUESTED_ONCE, options.stream_timeout_s, options.stream_retries)
            for vid in self._vehicles
        }
        # Refusals waiting (statustext_grace_s) for the autopilot to say why: (until, answer).
        self._held: list[tuple[float, Finished]] = []

    def plan(self: LinkCore, vehicle_id: str) -> StreamPlan:
        """The requested streams of a vehicle (for diagnoses and tests)."""
        return self._plans[vehicle_id]

    def _handshake_deadline(self: LinkCore) -> float:
        # (The plans' own deadlines are in LinkCore.next_deadline's scan of the timed
        # vehicles: a plan has one only after _request_rates or _rate_answered armed them.)
        if not self._held:
            return math.inf
        return min(until for until, _ in self._held)

    def _handshake_tick(self: LinkCore, now: float) -> None:
        due = now + DUE_EPS_S
        for v in list(self._timed.values()):
            # (Not while lost: its return restarts the handshake anyway.)
            if due >= self._plans[v.vehicle_id].next_deadline() and not v.lost:
                self._request_streams(v, now)
        if self._held:
            self._release_held(None, now)

    def _handshake_close(self: LinkCore) -> None:
        held, self._held = self._held, []
        for _, done in held:
            self._answer(done, math.inf)

    # ---- streams -----------------------------------------------------------------------------

    def _request_rates(self: LinkCore, v: VehicleState, now: float) -> None:
        """The vehicle was first heard, or is back: (re)start its handshake. Before
        :meth:`start` the requests wait for it (they are never dropped)."""
        self._plans[v.vehicle_id].begin(now)
        v.trimmed.clear()  # (it may have rebooted onto its default streams)
        self._arm_timers(v)
        if self._started:
            self._request_streams(v, now)

    def _request_streams(self: LinkCore, v: VehicleState, now: float) -> None:
        """Send every interval request that is due, and the one-off message requests."""
        plan = self._plans[v.vehicle_id]
        self._arm_timers(v)
        for msgid, hz in plan.due(now):
            ticket = next(self._tickets)
            self._rate_requests[ticket] = (msgid, hz)
            self.count("stream_requests")
            params: Params = (float(msgid), 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0)
            v.commands.submit(ticket, SET_MESSAGE_INTERVAL, params, now)
        for msgid in plan.take_once():
            ticket = next(self._tickets)
            self._once_requests[ticket] = msgid
            params = (float(msgid), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            v.commands.submit(ticket, REQUEST_MESSAGE, params, now)
        self.timers_changed = True

    def _trim_stream(self: LinkCore, v: VehicleState, msgid: int, now: float) -> None:
        """A message the link has no use for arrived (``trim_streams``): ask the vehicle, once
        per handshake, to stop streaming it (MAV_CMD_SET_MESSAGE_INTERVAL, -1)."""
        if not self._started:
            return  # (asked once started, at its next message)
        v.trimmed.add(msgid)
        if msgid in self._keep_streams:
            return
        ticket = next(self._tickets)
        self._trim_requests[ticket] = msgid
        self.count("streams_trimmed")
        self._arm_timers(v)
        params: Params = (float(msgid), -1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        v.commands.submit(ticket, SET_MESSAGE_INTERVAL, params, now)
        self.timers_changed = True

    def _handshake_answer(self: LinkCore, v: VehicleState, item: Finished, now: float) -> bool:
        """Take a finished command that is the handshake's (a request of its own, or a refusal
        to hold for its reason); False: an ordinary answer for the core to hand out."""
        trimmed = self._trim_requests.pop(item.ticket, None)
        if trimmed is not None:
            if item.error is not None:
                self.count("trim_refused")
                log.debug("%s: message %d not stopped: %s", v.vehicle_id, trimmed,
                          item.error.result)
            return True
        rate = self._rate_requests.pop(item.ticket, None)
        if rate is not None:
            self._rate_answered(v, rate[0], rate[1], item.error, now)
            return True
        once = self._once_requests.pop(item.ticket, None)
        if once is not None:
            if item.error is not None:
                self.count("request_refused")
                log.info(
                    "%s: message %d not sent on request: %s", v.vehicle_id, once, item.error.result
                )
            return True
        if item.error is not None and item.refused and item.command not in NO_GRACE:
            self._refused(v, item, now)
            return True
        return False

    def _rate_answered(
        self: LinkCore,
        v: VehicleState,
        msgid: int,
        hz: float,
        error: CommandError | None,
        now: float,
    ) -> None:
        plan = self._plans[v.vehicle_id]
        self._arm_timers(v)
        refusal = None if error is None or isinstance(error, CommandTimeout) else error.result
        if not self._started:
            plan.answered(msgid, now, None)  # the link closed with it in flight: ask at start
            return
        if plan.answered(msgid, now, refusal):
            self.count("stream_gave_up")
            log.warning(
                "%s: message %d never arrived: %s", v.vehicle_id, msgid, plan.describe(msgid)
            )
        if refusal is not None:
            # Logged once per handshake; the vehicle is not failed for it (it may stream the
            # message by default, or not have it at all).
            self.count("interval_refused")
            log.warning("%s: message %d at %.1f Hz not set: %s", v.vehicle_id, msgid, hz, refusal)
            if msgid == LOCAL_POSITION_NED:
                v.expected_position_hz = 0.0  # judge link quality by the observed peak rate
        elif error is None and msgid == LOCAL_POSITION_NED:
            v.expected_position_hz = hz
        self.timers_changed = True

    # ---- refusals and their reasons ----------------------------------------------------------

    def _refused(self: LinkCore, v: VehicleState, done: Finished, now: float) -> None:
        """A refusal: answered now when the autopilot already said why, else held back for
        ``statustext_grace_s`` for a STATUSTEXT that follows the ack."""
        if self._reason(done, now):
            self._answer(done, now)
            return
        self._held.append((now + self.options.statustext_grace_s, done))
        self.timers_changed = True

    def _release_held(self: LinkCore, v: VehicleState | None, now: float) -> None:
        """Answer the held refusals of ``v`` (a STATUSTEXT arrived) or those due (``v`` None)."""
        keep: list[tuple[float, Finished]] = []
        for until, done in self._held:
            mine = v is not None and done.vehicle_id == v.vehicle_id
            if (mine and self._reason(done, now)) or now + DUE_EPS_S >= until:
                self._answer(done, now)
            else:
                keep.append((until, done))
        self._held = keep

    def _reason(self: LinkCore, done: Finished, now: float) -> str:
        texts = self._vehicles[done.vehicle_id].telemetry.texts
        return reason_for(texts, done.command, done.since, now)
