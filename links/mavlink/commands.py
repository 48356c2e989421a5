"""COMMAND_LONG with acknowledgement, retry and timeout, for one vehicle, driven by explicit times.

No I/O and no clock: :class:`CommandTracker` is told when a command is submitted, when an ack
arrives and what time it is (:meth:`~CommandTracker.tick`); it answers with what to send
(:class:`Attempt`) and which commands are finished (:class:`Finished`), appended in order to the
``out`` list it was given (shared by every vehicle of a link, drained by the link core).

MAVLink identifies an acknowledgement only by the command id, so one command id is in flight per
vehicle at a time; a second command with the same id waits, first come first served, until the
first is finished. Different ids, and different vehicles, proceed in parallel (an emergency stop
never waits behind a slow mode change).

Protocol: send with ``confirmation = 0``; with no answer ``timeout_s`` after a send, send again
with ``confirmation`` incremented, up to ``retries`` times, then finish with
:class:`~links.base.CommandTimeout`. An ``IN_PROGRESS`` ack stops the resending (a resend would
restart the action) and extends the wait to ``in_progress_timeout_s`` after each progress report.
Any final result other than ACCEPTED finishes with :class:`~links.base.CommandError` naming the
MAV_RESULT.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from links.base import CommandError, CommandTimeout
from links.mavlink.messages import command_name, mavlink, result_name

__all__ = ["DUE_EPS_S", "Attempt", "CommandTracker", "Finished", "Params"]

log = logging.getLogger(__name__)

Params = tuple[float, float, float, float, float, float, float]
# A deadline is due this close to it: a timer asked to wake at t may be woken a clock resolution
# early, and t0 + period need not equal the caller's own sum to the last bit.
DUE_EPS_S = 1e-6


@dataclass(frozen=True)
class Attempt:
    """Send COMMAND_LONG ``command`` with ``confirmation`` (0 first, +1 per resend)."""

    vehicle_id: str
    ticket: int
    command: int
    confirmation: int
    params: Params


@dataclass(frozen=True)
class Finished:
    """Command ``ticket`` is over: accepted (``error`` None) or failed (``error`` says why)."""

    vehicle_id: str
    ticket: int
    command: int
    error: CommandError | None


@dataclass
class _Command:
    ticket: int
    command: int
    params: Params
    sends: int = 0
    deadline: float = math.inf
    in_progress: bool = False
    progress: int = 0


class CommandTracker:
    """Commands to one vehicle and the acknowledgements that answer them.

    Args:
        vehicle_id: the mission's id (named in errors).
        out: where :class:`Attempt` and :class:`Finished` records are appended.
        timeout_s: wait for an ack before resending, s.
        retries: resends after the first attempt.
        in_progress_timeout_s: wait after each IN_PROGRESS ack, s.
    """

    def __init__(
        self,
        vehicle_id: str,
        out: list[Attempt | Finished],
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 30.0,
    ) -> None:
        self.vehicle_id = vehicle_id
        self._out = out
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self._in_flight: dict[int, _Command] = {}
        self._waiting: dict[int, deque[_Command]] = {}
        self.sent = 0
        self.resent = 0

    def submit(self, ticket: int, command: int, params: Params, now: float) -> None:
        """Queue ``command``; it is sent at once unless the same command id is in flight."""
        cmd = _Command(ticket, command, params)
        if command in self._in_flight:
            self._waiting.setdefault(command, deque()).append(cmd)
        else:
            self._start(cmd, now)

    def on_ack(self, command: int, result: int, progress: int, now: float) -> None:
        """Route one COMMAND_ACK (already checked to come from this vehicle, for us)."""
        cmd = self._in_flight.get(command)
        if cmd is None:
            log.debug("%s: unsolicited ack %s %s", self.vehicle_id, command, result)
            return
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            cmd.in_progress = True
            cmd.progress = progress
            cmd.deadline = now + self.in_progress_timeout_s
            return
        error = None
        if result != mavlink.MAV_RESULT_ACCEPTED:
            error = CommandError(self.vehicle_id, command_name(command), result_name(result))
        self._finish(cmd, error, now)

    def tick(self, now: float) -> None:
        """Resend or time out every command whose deadline has passed."""
        due = now + DUE_EPS_S
        for cmd in [c for c in self._in_flight.values() if due >= c.deadline]:
            name = command_name(cmd.command)
            if cmd.in_progress:
                self._finish(cmd, CommandTimeout(
                    self.vehicle_id, name, f"no final answer after IN_PROGRESS {cmd.progress}%"
                ), now)
            elif cmd.sends <= self.retries:
                self._send(cmd, now)
            else:
                self._finish(cmd, CommandTimeout(
                    self.vehicle_id, name, f"no answer after {self.retries + 1} attempts"
                ), now)

    def next_deadline(self) -> float:
        """The earliest resend or timeout, s (inf when nothing is in flight)."""
        return min((c.deadline for c in self._in_flight.values()), default=math.inf)

    def fail(self, ticket: int, reason: str, now: float) -> None:
        """Finish command ``ticket`` with a CommandError (it could not be sent)."""
        for cmd in self._in_flight.values():
            if cmd.ticket == ticket:
                self._finish(cmd, CommandError(self.vehicle_id, command_name(cmd.command), reason),
                             now)
                return

    def cancel(self, ticket: int, now: float) -> None:
        """Forget command ``ticket`` without an answer (its caller gave up waiting)."""
        for command, queue in self._waiting.items():
            for cmd in queue:
                if cmd.ticket == ticket:
                    queue.remove(cmd)
                    if not queue:
                        del self._waiting[command]
                    return
        for cmd in self._in_flight.values():
            if cmd.ticket == ticket:
                self._release(cmd, now)
                return

    def cancel_all(self, reason: str) -> None:
        """Finish every command, sent or waiting, with a CommandError (the link is closing)."""
        pending = list(self._in_flight.values())
        for queue in self._waiting.values():
            pending.extend(queue)
        self._in_flight.clear()
        self._waiting.clear()
        for cmd in pending:
            error = CommandError(self.vehicle_id, command_name(cmd.command), reason)
            self._out.append(Finished(self.vehicle_id, cmd.ticket, cmd.command, error))

    def busy(self) -> bool:
        return bool(self._in_flight)

    def _start(self, cmd: _Command, now: float) -> None:
        self._in_flight[cmd.command] = cmd
        self._send(cmd, now)

    def _send(self, cmd: _Command, now: float) -> None:
        confirmation = cmd.sends
        cmd.sends += 1
        self.sent += 1
        if confirmation:
            self.resent += 1
        cmd.deadline = now + self.timeout_s
        self._out.append(Attempt(self.vehicle_id, cmd.ticket, cmd.command, confirmation,
                                 cmd.params))

    def _finish(self, cmd: _Command, error: CommandError | None, now: float) -> None:
        self._out.append(Finished(self.vehicle_id, cmd.ticket, cmd.command, error))
        self._release(cmd, now)

    def _release(self, cmd: _Command, now: float) -> None:
        """``cmd`` leaves the flight: the next command with its id, if any, goes out now."""
        del self._in_flight[cmd.command]
        queue = self._waiting.get(cmd.command)
        if queue:
            nxt = queue.popleft()
            if not queue:
                del self._waiting[cmd.command]
            self._start(nxt, now)
