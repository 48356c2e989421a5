"""The MAVLink parameter protocol for one vehicle: read or set one parameter by name, with
bounded retries, driven by explicit times (sans-IO, like :mod:`links.mavlink.commands`).

No I/O and no clock: :class:`ParamTracker` is told when a request is made, when a PARAM_VALUE
arrives and what time it is (:meth:`~ParamTracker.tick`); it appends what to send
(:class:`ParamSend`) and which requests are over (:class:`ParamDone`) to the ``out`` list it was
given (the link core's, shared with the command trackers).

The protocol (MAVLink's parameter microservice): PARAM_REQUEST_READ (by name, param_index -1)
is answered with PARAM_VALUE; so is PARAM_SET, whose PARAM_VALUE carries the value now in
force: the new one, or the old one when the autopilot kept it. PARAM_VALUE names no request
and no target, so answers are matched by name: one request per name is in flight at a time
(another one for the same name waits, first come first served); different names proceed in
parallel. An autopilot that does not have the parameter, or refuses its wire type (PX4:
"[pm] param types mismatch"), sends nothing: the request times out.

Retries (:class:`~links.mavlink.commands.RetryPolicy`, the vehicle's command policy): with no
answer the request is sent again after growing waits until the policy's deadline (and at least
``min_attempts`` attempts), then it fails with :class:`~links.base.CommandTimeout`. A set whose
PARAM_VALUE shows another value is sent again at once (that PARAM_VALUE may have been on its
way before the set arrived); when the answer to that resend still shows another value, the set
fails with :class:`~links.base.CommandError` naming the value in force.

Stale answers. Every request sent for a name (each resend too) is owed one PARAM_VALUE; the
tracker keeps the send times of the answers still owed per name (forgotten after the policy's
deadline: a lost answer never comes) and lets each PARAM_VALUE of that name pay the oldest.
A PARAM_VALUE showing another value while more answers are still owed may answer an earlier
request (a read resent under load whose answers arrive after the set went out): it neither
fails the set nor triggers a resend. So a set succeeds once the vehicle reports the value set,
within its retries and deadline, whatever stale answers arrive first; a set the vehicle keeps
refusing fails at its deadline at the latest, naming the value it reported.

Values. REAL32 travels as itself. Integer types travel as the autopilot encodes them: PX4
bytewise (the integer's bytes in the float field, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
ArduPilot and others as the float of the integer (``bytewise`` says which, per vehicle).
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from links.base import CommandError, CommandTimeout
from links.mavlink.commands import DUE_EPS_S, RetryPolicy
from links.mavlink.messages import mavlink

__all__ = [
    "MAX_NAME_LEN",
    "ParamDone",
    "ParamSend",
    "ParamTracker",
    "ParamValue",
    "check_name",
    "check_value",
    "decode_value",
    "encode_value",
]

log = logging.getLogger(__name__)

MAX_NAME_LEN = 16  # PARAM_*.param_id is char[16]
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
# MAV_PARAM_TYPE -> struct format of an integer type packed into the 4 bytes of the float.
_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
SUPPORTED_TYPES = frozenset({REAL32, *_INT_FORMATS})
FLOAT32_MAX = 3.4028234663852886e38


def check_name(name: object) -> str | None:
    """Why ``name`` cannot be a parameter name (one short phrase), or None when it can: 1..16
    printable ASCII characters."""
    if not isinstance(name, str) or not name:
        return f"parameter name must be a non-empty string, got {name!r}"
    if len(name) > MAX_NAME_LEN or not (name.isascii() and name.isprintable()):
        return f"parameter name must be 1..{MAX_NAME_LEN} printable ASCII characters: {name!r}"
    return None


def check_value(value: float, param_type: int) -> str | None:
    """Why ``value`` cannot be sent as ``param_type`` (one short phrase), or None."""
    if param_type not in SUPPORTED_TYPES:
        return f"unsupported MAV_PARAM_TYPE {param_type!r}"
    if not math.isfinite(value) or abs(value) > FLOAT32_MAX:
        return f"not a finite float32: {value!r}"
    fmt = _INT_FORMATS.get(param_type)
    if fmt is not None:
        bits = 8 * struct.calcsize(fmt)
        lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if fmt.islower() else (0, 2**bits - 1)
        if value != int(value) or not lo <= value <= hi:
            return f"not an integer {lo}..{hi}: {value!r}"
    return None


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that carries ``value`` of ``param_type`` in PARAM_SET / PARAM_VALUE."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not bytewise:
        return float(int(value))
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]


def decode_value(wire: float, param_type: int, bytewise: bool) -> float:
    """The parameter value a PARAM_VALUE's float carries (see :func:`encode_value`)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None or not bytewise:
        return float(wire)
    raw = struct.pack("<f", wire)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


def _same(a: float, b: float, param_type: int) -> bool:
    """Whether two values are one parameter value (REAL32: equal as float32)."""
    if param_type in _INT_FORMATS:
        return a == b
    fa = struct.unpack("<f", struct.pack("<f", a))[0] if math.isfinite(a) else a
    fb = struct.unpack("<f", struct.pack("<f", b))[0] if math.isfinite(b) else b
    return fa == fb


@dataclass(frozen=True)
class ParamValue:
    """One parameter as the vehicle reported it (``value`` decoded, in the parameter's unit)."""

    name: str
    value: float
    param_type: int


@dataclass(frozen=True)
class ParamSend:
    """Send PARAM_REQUEST_READ for ``name`` (``value`` None) or PARAM_SET ``name`` = ``wire``
    (the encoded float) typed ``param_type``."""

    vehicle_id: str
    ticket: int
    name: str
    value: float | None
    param_type: int
    wire: float = 0.0


@dataclass(frozen=True)
class ParamDone:
    """Request ``ticket`` is over: ``value`` is what the vehicle reported (None on error)."""

    vehicle_id: str
    ticket: int
    error: CommandError | None
    value: ParamValue | None = None


@dataclass
class _Request:
    ticket: int
    name: str
    value: float | None  # None: a read
    param_type: int
    sends: int = 0
    first_sent: float = math.inf
    deadline: float = math.inf
    mismatch: ParamValue | None = None  # a set's answer showed another value
    resent_on_mismatch: bool = False  # sent again at once for a mismatching answer

    @property
    def what(self) -> str:
        return f"{'PARAM_SET' if self.value is not None else 'PARAM_REQUEST_READ'} {self.name}"


class ParamTracker:
    """Parameter reads and sets of one vehicle and the PARAM_VALUEs that answer them.

    Args:
        vehicle_id: the mission's id (named in errors).
        out: where :class:`ParamSend` and :class:`ParamDone` records are appended.
        policy: resends and deadline.
        bytewise: called when a value is encoded or decoded: whether the autopilot sends
            integer parameters bytewise (PX4) rather than as the float of the integer.
    """

    def __init__(
        self,
        vehicle_id: str,
        out: list,
        policy: RetryPolicy | None = None,
        bytewise: Callable[[], bool] = lambda: False,
    ) -> None:
        self.vehicle_id = vehicle_id
        self._out = out
        self.policy = policy or RetryPolicy()
        self._bytewise = bytewise
        self._in_flight: dict[str, _Request] = {}
        self._waiting: dict[str, deque[_Request]] = {}
        self._owed: dict[str, deque[float]] = {}  # name -> send times of unanswered requests
        self.stale_answers = 0  # mismatching PARAM_VALUEs taken as answers to earlier requests
        self.sent = 0
        self.resent = 0

    def read(self, ticket: int, name: str, now: float) -> None:
        """Ask for parameter ``name`` (its PARAM_VALUE answers)."""
        self._submit(_Request(ticket, name, None, REAL32), now)

    def set(self, ticket: int, name: str, value: float, param_type: int, now: float) -> None:
        """Set parameter ``name`` to ``value`` (of MAV_PARAM_TYPE ``param_type``)."""
        self._submit(_Request(ticket, name, float(value), param_type), now)

    def owes_answers(self) -> bool:
        """Whether an answer to some request is still owed (see the module's note)."""
        return bool(self._owed)

    def wants(self, name: str) -> bool:
        """Whether a PARAM_VALUE of ``name`` matters: a request is in flight, or an answer to
        one is still owed."""
        return name in self._in_flight or name in self._owed

    def _pay(self, name: str, now: float) -> int:
        """A PARAM_VALUE of ``name`` arrived: it pays the oldest owed answer; returns how many
        answers are still owed (those older than the policy's deadline are forgotten)."""
        owed = self._owed.get(name)
        if owed is None:
            return 0
        horizon = now - self.policy.deadline_s - self.policy.max_wait_s
        while owed and owed[0] < horizon:
            owed.popleft()
        if owed:
            owed.popleft()
        if not owed:
            del self._owed[name]
            return 0
        return len(owed)

    def on_value(self, name: str, wire: float, param_type: int, now: float) -> None:
        """One PARAM_VALUE of the vehicle's autopilot."""
        still_owed = self._pay(name, now)
        req = self._in_flight.get(name)
        if req is None or not req.sends:
            return
        got = ParamValue(name, decode_value(wire, param_type, self._bytewise()), param_type)
        if req.value is None or _same(got.value, req.value, param_type):
            self._finish(req, None, got, now)
            return
        if still_owed:
            # More answers are owed: this one may answer an earlier request (a read resent
            # under load); wait for ours, within the retries and the deadline.
            self.stale_answers += 1
            req.mismatch = got
            return
        if not req.resent_on_mismatch:
            # Perhaps sent before our set arrived (a parameter list, someone else's read): ask
            # again at once; the answer to that says what is in force.
            req.mismatch = got
            req.resent_on_mismatch = True
            self._send(req, now)
            return
        error = CommandError(
            self.vehicle_id,
            req.what,
            f"refused: the vehicle keeps {name} = {got.value:g} (asked {req.value:g})",
        )
        self._finish(req, error, got, now)

    def tick(self, now: float) -> None:
        """Resend or time out every request whose deadline has passed."""
        due = now + DUE_EPS_S
        policy = self.policy
        for req in [r for r in self._in_flight.values() if due >= r.deadline]:
            if due >= req.first_sent + policy.deadline_s and req.sends >= policy.min_attempts:
                elapsed = now - req.first_sent
                error: CommandError = CommandTimeout(
                    self.vehicle_id,
                    req.what,
                    f"no PARAM_VALUE after {req.sends} attempts in {elapsed:.1f} s "
                    "(unknown parameter, or a type the autopilot refuses?)",
                )
                if req.mismatch is not None:
                    m = req.mismatch
                    error = CommandError(
                        self.vehicle_id,
                        req.what,
                        f"refused: the vehicle reported {m.name} = {m.value:g} "
                        f"(asked {req.value:g}), then nothing",
                    )
                self._finish(req, error, None, now)
            else:
                self._send(req, now)

    def next_deadline(self) -> float:
        """The earliest resend or timeout, s (inf when nothing is in flight)."""
        return min((r.deadline for r in self._in_flight.values()), default=math.inf)

    def busy(self) -> bool:
        return bool(self._in_flight)

    def fail(self, ticket: int, reason: str, now: float) -> None:
        """Finish request ``ticket`` with a CommandError (it could not be sent)."""
        for req in self._in_flight.values():
            if req.ticket == ticket:
                self._finish(req, CommandError(self.vehicle_id, req.what, reason), None, now)
                return

    def cancel(self, ticket: int, now: float) -> None:
        """Forget request ``ticket`` without an answer (its caller gave up waiting)."""
        for name, queue in self._waiting.items():
            for req in queue:
                if req.ticket == ticket:
                    queue.remove(req)
                    if not queue:
                        del self._waiting[name]
                    return
        for req in self._in_flight.values():
            if req.ticket == ticket:
                self._release(req, now)
                return

    def cancel_all(self, reason: str) -> None:
        """Finish every request, sent or waiting, with a CommandError (the link is closing)."""
        pending = list(self._in_flight.values())
        for queue in self._waiting.values():
            pending.extend(queue)
        self._in_flight.clear()
        self._waiting.clear()
        for req in pending:
            error = CommandError(self.vehicle_id, req.what, reason)
            self._out.append(ParamDone(self.vehicle_id, req.ticket, error))

    def _submit(self, req: _Request, now: float) -> None:
        if req.name in self._in_flight:
            self._waiting.setdefault(req.name, deque()).append(req)
        else:
            self._in_flight[req.name] = req
            self._send(req, now)

    def _send(self, req: _Request, now: float) -> None:
        if req.sends:
            self.resent += 1
            log.debug("%s: %s resent (attempt %d)", self.vehicle_id, req.what, req.sends + 1)
        else:
            req.first_sent = now
        policy = self.policy
        nxt = now + policy.wait_after(req.sends)
        req.sends += 1
        self.sent += 1
        end = req.first_sent + policy.deadline_s
        if req.sends >= policy.min_attempts and end > now:
            nxt = min(nxt, end)
        req.deadline = nxt
        self._owed.setdefault(req.name, deque()).append(now)
        wire = 0.0
        if req.value is not None:
            wire = encode_value(req.value, req.param_type, self._bytewise())
        self._out.append(
            ParamSend(self.vehicle_id, req.ticket, req.name, req.value, req.param_type, wire)
        )

    def _finish(
        self, req: _Request, error: CommandError | None, value: ParamValue | None, now: float
    ) -> None:
        self._out.append(ParamDone(self.vehicle_id, req.ticket, error, value))
        self._release(req, now)

    def _release(self, req: _Request, now: float) -> None:
        del self._in_flight[req.name]
        queue = self._waiting.get(req.name)
        if queue:
            nxt = queue.popleft()
            if not queue:
                del self._waiting[req.name]
            self._in_flight[nxt.name] = nxt
            self._send(nxt, now)
