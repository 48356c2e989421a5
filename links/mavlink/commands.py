"""COMMAND_LONG with acknowledgement, retry and timeout, for one vehicle.

MAVLink identifies an acknowledgement only by the command id, so one command id is in flight
per vehicle at a time (a lock per id); different ids, and different vehicles, proceed in
parallel (an emergency stop never waits behind a slow mode change).

Protocol: send with ``confirmation = 0``; with no answer after ``timeout_s``, send again with
``confirmation`` incremented, up to ``retries`` times, then raise :class:`CommandTimeout`. An
``IN_PROGRESS`` ack stops the resending (a resend would restart the action) and extends the wait
by ``in_progress_timeout_s`` from each progress report. Any final result other than ACCEPTED
raises :class:`CommandError` with the MAV_RESULT name.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass

from links.base import CommandError, CommandTimeout
from links.mavlink.messages import command_name, mavlink, result_name

__all__ = ["CommandChannel", "Params"]

log = logging.getLogger(__name__)

Params = tuple[float, float, float, float, float, float, float]
# send(command, confirmation, params) -> False when the vehicle has no address yet.
SendCommand = Callable[[int, int, Params], bool]


@dataclass
class _Pending:
    future: asyncio.Future
    deadline: float
    in_progress: bool = False
    progress: int = 0


class CommandChannel:
    """Commands to one vehicle and the acknowledgements that answer them.

    Args:
        vehicle_id: the mission's id (named in errors).
        send: packs and sends one COMMAND_LONG.
        timeout_s: wait for an ack before resending, s.
        retries: resends after the first attempt.
        in_progress_timeout_s: wait after each IN_PROGRESS ack, s.
    """

    def __init__(
        self,
        vehicle_id: str,
        send: SendCommand,
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 30.0,
    ) -> None:
        self.vehicle_id = vehicle_id
        self._send = send
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self._pending: dict[int, _Pending] = {}
        self._locks: dict[int, asyncio.Lock] = {}
        self.sent = 0
        self.resent = 0

    async def run(self, command: int, params: Params) -> None:
        """Send ``command`` until the vehicle answers; return on MAV_RESULT_ACCEPTED.

        Raises:
            CommandError: the vehicle answered something else (``result`` is the MAV_RESULT
                name), or it cannot be reached (no address yet, link closed).
            CommandTimeout: no final answer after every retry.
        """
        name = command_name(command)
        lock = self._locks.setdefault(command, asyncio.Lock())
        async with lock:
            loop = asyncio.get_running_loop()
            pending = _Pending(loop.create_future(), 0.0)
            self._pending[command] = pending
            try:
                result = await self._attempts(loop, command, params, pending, name)
            finally:
                self._pending.pop(command, None)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandError(self.vehicle_id, name, result_name(result))

    async def _attempts(
        self,
        loop: asyncio.AbstractEventLoop,
        command: int,
        params: Params,
        pending: _Pending,
        name: str,
    ) -> int:
        fut = pending.future
        for attempt in range(self.retries + 1):
            if not self._send(command, attempt, params):
                raise CommandError(self.vehicle_id, name, "vehicle not connected (no address)")
            self.sent += 1
            if attempt:
                self.resent += 1
            if not pending.in_progress:
                pending.deadline = loop.time() + self.timeout_s
            while not fut.done():
                remaining = pending.deadline - loop.time()
                if remaining <= 0:
                    break
                await asyncio.wait((fut,), timeout=remaining)
            if fut.done():
                return fut.result()
            if pending.in_progress:
                break  # the vehicle is working on it: do not restart it
        if pending.in_progress:
            raise CommandTimeout(
                self.vehicle_id, name, f"no final answer after IN_PROGRESS {pending.progress}%"
            )
        raise CommandTimeout(self.vehicle_id, name, f"no answer after {self.retries + 1} attempts")

    def on_ack(self, command: int, result: int, progress: int) -> None:
        """Route one COMMAND_ACK (already checked to come from this vehicle, for us)."""
        pending = self._pending.get(command)
        if pending is None or pending.future.done():
            log.debug("%s: unsolicited ack %s %s", self.vehicle_id, command, result)
            return
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            pending.in_progress = True
            pending.progress = progress
            pending.deadline = asyncio.get_running_loop().time() + self.in_progress_timeout_s
            return
        pending.future.set_result(result)

    def cancel_all(self, reason: str) -> None:
        """Fail every command in flight (the link is closing)."""
        for command, pending in list(self._pending.items()):
            if not pending.future.done():
                pending.future.set_exception(
                    CommandError(self.vehicle_id, command_name(command), reason)
                )
