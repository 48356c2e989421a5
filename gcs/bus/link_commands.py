"""The link bridge's command server: ``P/vehicle/<id>/cmd`` queries run the handle's command
coroutine and are answered with a :class:`~gcs.bus.schema.CommandResult` (ok, error with the
vehicle's answer, timeout, rejected). A mixin of :class:`gcs.bus.link_bridge.LinkBridge`, which
holds the state it uses."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Any

import zenoh

from gcs.bus.queries import invoke, reply, result, within
from gcs.bus.schema import Command, CommandName, CommandStatus, EventKind, PayloadError, decode
from links.base import CommandError, CommandTimeout

if TYPE_CHECKING:
    from gcs.bus.handoff import BusCounters, Inbox, LoopHandoff
    from gcs.bus.keys import KeySpace
    from links.clock import Clock

__all__ = ["CommandServer"]


class CommandServer:
    """Serves the vehicles' command queryables (mixed into the bridge)."""

    keys: KeySpace
    counters: BusCounters
    commands_served: int
    _inbox: Inbox[Any]
    _handoff: LoopHandoff | None
    _vehicles: dict[str, Any]
    _closed: bool
    _clock: Clock
    _command_timeout_s: float


    def _on_query(self, vid: str, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            raw = payload.to_bytes() if payload is not None else b""
        except Exception:
            raw = b""
        if self._handoff is None or not self._handoff.call(self._start_command, vid, query, raw):
            reply(
                query,
                self.keys.cmd(vid),
                result(vid, CommandStatus.ERROR, detail="link bridge is shutting down"),
            )

    def _start_command(self, vid: str, query: zenoh.Query, raw: bytes) -> None:
        key = self.keys.cmd(vid)
        self.counters.count_received()
        try:
            cmd = decode(raw, Command)
        except PayloadError as e:
            self._inbox.reject(key, e.kind.value, str(e))
            reply(query, key, result(vid, CommandStatus.REJECTED, detail=str(e)))
            return
        v = self._vehicles.get(vid)
        if v is None or self._closed:
            reply(
                query,
                key,
                result(
                    vid,
                    CommandStatus.ERROR,
                    command=cmd.command.value,
                    request_id=cmd.request_id,
                    detail="link bridge is shutting down",
                ),
            )
            return
        if cmd.command is not CommandName.DIAGNOSE:  # a question gives no control back
            v.guard.command()
            v.reported.discard(EventKind.PLANNER_SILENT.value)
            # The planner decides again: the watchdog's hold still being sent (a MAVLink
            # link resends it until acknowledged) must not reach the vehicle after this
            # command and undo it (a land undone by a late hold leaves it hovering).
            superseded = list(v.watchdog_commands)
            for task in superseded:
                task.cancel()
        else:
            superseded = []
        task = asyncio.get_running_loop().create_task(
            self._run_command(v, cmd, query, superseded))
        v.commands.add(task)
        task.add_done_callback(v.commands.discard)

    async def _run_command(self, v: Any, cmd: Command, query: zenoh.Query,
                           superseded: list[asyncio.Task[None]]) -> None:
        status, detail = CommandStatus.OK, ""
        try:
            if superseded:  # cancelled: their last resend is out before this command's first
                await asyncio.gather(*superseded, return_exceptions=True)
            if cmd.command is CommandName.DIAGNOSE:
                detail = v.handle.diagnosis()
            else:
                await within(self._clock, self._command_timeout_s, invoke(v.handle, cmd))
        except CommandTimeout as e:
            status, detail = CommandStatus.TIMEOUT, e.result
        except CommandError as e:
            status, detail = CommandStatus.ERROR, e.result
        except TimeoutError:
            status = CommandStatus.TIMEOUT
            detail = f"no answer from the vehicle within {self._command_timeout_s:g} s"
        except asyncio.CancelledError:
            status, detail = CommandStatus.ERROR, "link bridge closed before the vehicle answered"
            raise
        except Exception as e:  # a link bug becomes an error reply, not a dead bridge
            status, detail = CommandStatus.ERROR, f"link failure: {type(e).__name__}: {e}"
        finally:
            self.commands_served += 1
            reply(
                query,
                self.keys.cmd(v.vehicle_id),
                result(
                    v.vehicle_id,
                    status,
                    command=cmd.command.value,
                    request_id=cmd.request_id,
                    detail=detail,
                ),
            )
