"""``gcs watch``, ``goal``, ``land`` and ``status``: one-shot and watching clients of a
mission's bus."""

from __future__ import annotations

import argparse
import asyncio
import getpass
import socket
from collections.abc import Awaitable, Callable
from typing import TypeVar

import pydantic

from gcs.bus.clients import (
    GoalUnanswered,
    NoListener,
    StatusUnavailable,
    query_status,
    request_land,
    submit_goal,
)
from gcs.bus.keys import KeySpace
from gcs.bus.session import BusConfigError, SessionOptions
from gcs.bus.watch import watch as watch_bus
from gcs.cli.commands.live import key_space, session_options, until_signal
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.common import ExitCode, UserError

__all__ = ["goal", "land", "status", "watch"]

T = TypeVar("T")

# A one-shot client waits this long (s) for the process it connects to.
_CLIENT_WAIT_S = 5.0


def _client_keys(args: argparse.Namespace) -> KeySpace:
    if args.mission:
        return key_space(args, load_mission_file(args.mission).name)
    return key_space(args)


def _run_client(coro_fn: Callable[[], Awaitable[T]]) -> T | None:
    """Run one client until done; ``None`` if Ctrl-C or SIGTERM stopped it first."""
    try:
        return asyncio.run(until_signal(coro_fn))
    except asyncio.CancelledError:
        return None
    except (NoListener, StatusUnavailable, GoalUnanswered, BusConfigError) as exc:
        raise UserError(str(exc)) from None


def watch(args: argparse.Namespace) -> int:
    """Show every vehicle and the swarm from the bus until ``--duration`` s or Ctrl-C."""
    keys = _client_keys(args)
    _run_client(lambda: watch_bus(session_options(args, _CLIENT_WAIT_S), keys,
                                  duration_s=args.duration,
                                  plain=True if args.plain else None))
    return ExitCode.OK


def default_sender() -> str:
    """``user@host``, as far as the system says (``gcs goal --sender`` overrides it)."""
    try:
        user = getpass.getuser()
    except Exception:  # no login name in the environment or the password database
        user = "unknown"
    return f"{user}@{socket.gethostname() or 'localhost'}"[:64]


def _where(options: SessionOptions) -> str:
    """The endpoint a client reaches, for messages."""
    if options.config_file is not None:
        return f"the bus of {options.config_file}"
    return ", ".join(options.connect) or "the local bus"


def goal(args: argparse.Namespace) -> int:
    """Ask the planner to fly the live goal (x, y, z m, world ENU) and print its answer:
    :attr:`ExitCode.OK` if accepted; refused (with the reason), no planner, or a position the
    schema refuses is a UserError."""
    keys = _client_keys(args)
    sender = (args.sender if args.sender is not None else default_sender()).strip()
    if not sender or len(sender) > 64:
        raise UserError("--sender: expected 1-64 characters")
    options = session_options(args, _CLIENT_WAIT_S)
    point = f"[{args.x:g}, {args.y:g}, {args.z:g}]"
    try:
        answer = _run_client(lambda: submit_goal(options, keys, args.x, args.y, args.z,
                                                 sender=sender, timeout_s=_CLIENT_WAIT_S))
    except pydantic.ValidationError:
        raise UserError(f"goal {point} is not a valid position (three finite numbers, "
                        "m)") from None
    except UserError as exc:
        where = _where(options)
        via = "" if where in str(exc) else f" (via {where})"
        raise UserError(f"goal {point} not sent: {exc}{via}") from None
    if answer is None:
        return ExitCode.INTERRUPTED
    if not answer.accepted:
        raise UserError(f"refused by the planner: {answer.reason}")
    print(f"goal {point} accepted by the planner on {keys.goal} (sender {answer.source})")
    return ExitCode.OK


def land(args: argparse.Namespace) -> int:
    """Ask the planner to land every vehicle."""
    keys = _client_keys(args)
    if _run_client(lambda: request_land(session_options(args, _CLIENT_WAIT_S), keys)) is None:
        return ExitCode.INTERRUPTED
    print(f"land request sent on {keys.land}")
    return ExitCode.OK


def status(args: argparse.Namespace) -> int:
    """Print the planner's current status as indented JSON."""
    keys = _client_keys(args)
    answer = _run_client(lambda: query_status(session_options(args, _CLIENT_WAIT_S), keys))
    if answer is None:
        return ExitCode.INTERRUPTED
    print(answer.model_dump_json(indent=2))
    return ExitCode.OK
