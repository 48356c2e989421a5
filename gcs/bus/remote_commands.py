"""Commands from the planner to a vehicle behind the bus: one zenoh query to
``P/vehicle/<id>/cmd`` answered by the vehicle's link bridge (mixed into
:class:`gcs.bus.remote.BusFleet`)."""

from __future__ import annotations

import asyncio
import contextlib
import uuid
from collections.abc import Callable

import zenoh

from gcs.bus.handoff import BusCounters
from gcs.bus.keys import KeySpace
from gcs.bus.schema import (
    Command,
    CommandName,
    CommandResult,
    CommandStatus,
    PayloadError,
    decode,
    encode,
)
from gcs.bus.session import QOS_COMMAND, on_zenoh_thread
from links.base import CommandError, CommandTimeout

__all__ = ["CommandClient"]


class CommandClient:
    """The fleet's commands; uses the fleet's session, keys, clocks and counters."""

    _session: zenoh.Session
    keys: KeySpace
    command_timeout_s: float
    monotonic: Callable[[], float]
    wall: Callable[[], float]
    counters: BusCounters

    async def command(
        self, vehicle_id: str, command: CommandName, *, altitude_m: float | None = None
    ) -> CommandResult:
        """Send one command and wait for the bridge's answer.

        Raises:
            CommandError: the vehicle refused (``result`` is its answer), the request was
                rejected, or no bridge serves the vehicle.
            CommandTimeout: no answer within ``command_timeout_s``, or the vehicle did not
                answer the bridge in time.
        """
        name = command.value
        try:
            cmd = Command(
                command=command,
                altitude_m=altitude_m,
                request_id=uuid.uuid4().hex[:16],
                sent_s=self.wall(),
            )
        except Exception as e:
            raise CommandError(vehicle_id, name, f"invalid request: {e}") from None
        loop = asyncio.get_running_loop()
        done: asyncio.Future[CommandResult | str] = loop.create_future()
        key = self.keys.cmd(vehicle_id)
        started = self.monotonic()

        def settle(value: CommandResult | str) -> None:
            if not done.done():
                done.set_result(value)

        def on_reply(reply: zenoh.Reply) -> None:
            try:
                if reply.ok is not None:
                    value: CommandResult | str = decode(reply.ok.payload.to_bytes(), CommandResult)
                else:
                    value = "error:" + reply.err.payload.to_string()[:200]  # type: ignore[union-attr]
            except PayloadError as e:
                self.counters.count_drop(e.kind.value, key)
                value = f"error:unreadable reply: {e}"
            except Exception as e:
                value = f"error:{e!r}"
            # RuntimeError: the loop closed while the reply was in flight.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle, value)

        def on_done() -> None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle, "done")

        try:
            self._session.get(
                key,
                on_zenoh_thread(on_reply, on_done),
                payload=encode(cmd),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                timeout=self.command_timeout_s,
                congestion_control=QOS_COMMAND.congestion_control,
                priority=QOS_COMMAND.priority,
            )
            outcome = await asyncio.wait_for(done, self.command_timeout_s + 1.0)
        except TimeoutError:
            raise CommandTimeout(
                vehicle_id, name, f"no reply within {self.command_timeout_s:g} s"
            ) from None
        except zenoh.ZError as e:
            raise CommandError(vehicle_id, name, f"bus error: {e}") from None
        if isinstance(outcome, CommandResult):
            return _raise_for(vehicle_id, name, outcome)
        elapsed = self.monotonic() - started
        if outcome == "done" or outcome == "error:Timeout":
            if elapsed >= 0.95 * self.command_timeout_s:
                raise CommandTimeout(
                    vehicle_id, name, f"no reply within {self.command_timeout_s:g} s"
                )
            raise CommandError(
                vehicle_id,
                name,
                "no reply: no link bridge serves this vehicle (or access control denied the query)",
            )
        raise CommandError(vehicle_id, name, outcome.removeprefix("error:"))


def _raise_for(vehicle_id: str, name: str, r: CommandResult) -> CommandResult:
    if r.status is CommandStatus.OK:
        return r
    if r.status is CommandStatus.TIMEOUT:
        raise CommandTimeout(vehicle_id, name, r.detail or "timeout")
    if r.status is CommandStatus.REJECTED:
        raise CommandError(vehicle_id, name, f"rejected: {r.detail}")
    raise CommandError(vehicle_id, name, r.detail or "error")
