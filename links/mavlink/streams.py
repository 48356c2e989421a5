"""What the link asks each vehicle to send, and asking again until it comes (pure state, times
in seconds on the link's clock).

Real autopilots differ in what they stream unasked: PX4 streams LOCAL_POSITION_NED, HOME_POSITION
and GPS_GLOBAL_ORIGIN by default; ArduPilot streams nothing but its HEARTBEAT until each message
is requested (MAV_CMD_SET_MESSAGE_INTERVAL), and answers GPS_GLOBAL_ORIGIN only once its EKF has
an origin. So on every vehicle it first hears (and again when one comes back: it may have
rebooted), the link requests an interval for each message of :func:`requested_rates` and asks
once (MAV_CMD_REQUEST_MESSAGE) for each of :data:`REQUESTED_ONCE`.

A :class:`StreamPlan` per vehicle keeps each stream's state: requested, *started* (one message of
that id heard from the vehicle since the requests began), refused, or given up. A stream that
has not started within its wait after the request was answered is requested again, the wait
doubling from ``timeout_s`` (and never shorter than 2.5 periods of the stream) up to
``8 * timeout_s``, at most ``retries`` more times; then it is given up (logged and counted by
the core). A refusal (UNSUPPORTED, DENIED, ...) ends a stream's requests: that autopilot will not
stream it on request, and the vehicle is not failed for it.

With the ``trim_streams`` option the core also asks each vehicle to stop every stream it drops
unread (MAV_CMD_SET_MESSAGE_INTERVAL -1 on the first such message, once per handshake) and
requests GLOBAL_POSITION_INT at 1 Hz (:mod:`links.mavlink.handshake`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from links.mavlink.messages import mavlink

__all__ = ["HANDSHAKE_RATES_HZ", "REQUESTED_ONCE", "StreamPlan", "requested_rates"]

MSG = mavlink
LOCAL_POSITION_NED = MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED
# Besides LOCAL_POSITION_NED (at the link's position rate), Hz. The landed state is used to
# confirm take-off and landing, so it comes fastest; SYS_STATUS carries the pre-arm bit that
# arming waits for; home and origin change only on a reboot (0.5 Hz keeps them known without
# costing bandwidth on a 57600-baud radio).
HANDSHAKE_RATES_HZ: dict[int, float] = {
    MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4.0,
    MSG.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    MSG.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    MSG.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.5,
}
# Asked for once with MAV_CMD_REQUEST_MESSAGE as well: the frame of the vehicle is needed before
# anything is planned, and the interval's first message may be up to a period away.
REQUESTED_ONCE = (MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, MSG.MAVLINK_MSG_ID_HOME_POSITION)
MAX_WAIT_FACTOR = 8.0  # the longest wait before a re-request, in units of timeout_s
MIN_PERIODS = 2.5  # a re-request waits at least this many periods of the stream


def requested_rates(position_rate_hz: float, extra: Mapping[int, float]) -> dict[int, float]:
    """Message id -> Hz the link requests: LOCAL_POSITION_NED first (what the connect phase
    waits for), the handshake's messages, and ``extra`` (the ``message_rates_hz`` option, which
    may also change a handshake rate)."""
    rates = {LOCAL_POSITION_NED: position_rate_hz}
    rates.update(HANDSHAKE_RATES_HZ)
    rates.update(extra)
    return rates


@dataclass
class _Stream:
    msgid: int
    hz: float
    requests: int = 0  # interval requests sent since begin()
    started: bool = False  # a message of this id arrived since begin()
    refused: str = ""  # the vehicle's answer to a refused request
    gave_up: bool = False
    in_flight: bool = False
    due: float = math.inf  # when to request (again), s


class StreamPlan:
    """The requested streams of one vehicle.

    Args:
        rates: message id -> Hz (see :func:`requested_rates`).
        once: message ids asked for once with MAV_CMD_REQUEST_MESSAGE per :meth:`begin`.
        timeout_s: the first wait for a stream to start after its request was answered, s.
        retries: re-requests of a stream that does not start, at most.
    """

    def __init__(
        self, rates: Mapping[int, float], once: Iterable[int], timeout_s: float, retries: int
    ) -> None:
        self._streams = {m: _Stream(m, hz) for m, hz in rates.items()}
        self._once = tuple(once)
        self.timeout_s = timeout_s
        self.retries = retries
        self.waiting: set[int] = set()  # not started yet (the core checks arrivals against it)
        self._once_due = False
        self.rerequests = 0

    def begin(self, now: float) -> None:
        """The vehicle was first heard, or came back: request everything from ``now`` on."""
        for s in self._streams.values():
            s.requests, s.started, s.refused, s.gave_up = 0, False, "", False
            s.due = now
        self.waiting = set(self._streams)
        self._once_due = True

    def heard(self, msgid: int) -> None:
        """A message ``msgid`` arrived from the vehicle (call it only for ids in ``waiting``)."""
        self.waiting.discard(msgid)
        s = self._streams.get(msgid)
        if s is not None:
            s.started = True
            s.due = math.inf

    def due(self, now: float) -> list[tuple[int, float]]:
        """(msgid, Hz) of every interval to request now; each is marked as in flight."""
        out = []
        for s in self._streams.values():
            if not s.in_flight and not s.started and not s.refused and now >= s.due:
                if s.requests > self.retries:
                    continue
                if s.requests:
                    self.rerequests += 1
                s.requests += 1
                s.in_flight = True
                s.due = math.inf
                out.append((s.msgid, s.hz))
        return out

    def take_once(self) -> tuple[int, ...]:
        """The message ids to ask for once, the first time after each :meth:`begin`."""
        if not self._once_due:
            return ()
        self._once_due = False
        return self._once

    def answered(self, msgid: int, now: float, refusal: str | None) -> bool:
        """The interval request of ``msgid`` finished: ``refusal`` is the vehicle's answer when
        it refused (None: accepted or unanswered). Returns True when the stream is given up
        now (no more requests: report it once)."""
        s = self._streams.get(msgid)
        if s is None:
            return False
        s.in_flight = False
        if refusal is not None:
            s.refused = refusal
            return False
        if s.started:
            return False
        if s.requests > self.retries:
            s.gave_up = True
            return True
        wait = self.timeout_s * 2.0 ** (s.requests - 1)
        wait = min(wait, MAX_WAIT_FACTOR * self.timeout_s)
        s.due = now + max(wait, MIN_PERIODS / s.hz)
        return False

    def next_deadline(self) -> float:
        """When :meth:`due` has something next, s (inf: nothing pending)."""
        return min(
            (s.due for s in self._streams.values() if not s.started and not s.in_flight),
            default=math.inf,
        )

    def describe(self, msgid: int) -> str:
        """What happened to the requests of ``msgid`` (for diagnoses)."""
        s = self._streams.get(msgid)
        if s is None:
            return "not requested"
        if s.started:
            return "streaming"
        if s.refused:
            return f"interval refused ({s.refused})"
        if s.gave_up:
            return f"requested {s.requests} times at {s.hz:g} Hz, never arrived (given up)"
        if s.requests == 0:
            return "not requested yet (the link was not started)"
        return f"requested {s.requests} time(s) at {s.hz:g} Hz, none arrived yet"
