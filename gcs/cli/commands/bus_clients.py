"""``gcs watch``, ``goal``, ``land`` and ``status``: one-shot and watching clients of a
mission's bus."""

from __future__ import annotations

import argparse
import asyncio
import getpass
import socket
import sys
from collections.abc import Awaitable, Callable
from typing import TypeVar

import pydantic

from gcs.bus.clients import (
    GoalUnanswered,
    NoListener,
    StatusUnavailable,
    discover_prefixes,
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

__all__ = ["client_keys", "default_sender", "goal", "land", "status", "watch"]

T = TypeVar("T")

# A one-shot client waits this long (s) for the process it connects to.
_CLIENT_WAIT_S = 5.0


# How long (s) a tool given no --mission, --mission-name or --prefix looks for planners.
_DISCOVER_S = 2.0


def client_keys(args: argparse.Namespace, *, watching: bool = False) -> KeySpace:
    """The key space a tool talks to: ``--prefix``, ``--mission``'s or ``--mission-name``'s;
    with none of them, the one planner the bus reaches (:func:`discover_prefixes`), so that
    ``gcs watch`` next to a plain ``gcs start`` of any mission just works; ``swarm/default``
    if none answers (the tool's own wait then says nobody answered). Several planners: a
    UserError listing them. ``watching``: a tool that goes on listening says on stderr when it
    found no planner."""
    if args.mission:
        return key_space(args, load_mission_file(args.mission).name)
    if args.prefix or args.mission_name:
        return key_space(args)
    options = session_options(args, _DISCOVER_S)
    found = _run_client(lambda: discover_prefixes(options, timeout_s=_DISCOVER_S), options)
    if not found:
        keys = KeySpace.for_mission("default")
        if watching:
            print(f"gcs: no planner answered on {_where(options)} within {_DISCOVER_S:g} s; "
                  f"watching {keys.prefix} (another mission: --mission M or --prefix P; "
                  "elsewhere: --connect tcp/HOST:7447)", file=sys.stderr, flush=True)
        return keys
    if len(found) > 1:
        raise UserError(f"{len(found)} missions on {_where(options)}: {', '.join(found)}; "
                        "choose one with --mission M, --mission-name NAME or --prefix P")
    return KeySpace(found[0])


def _run_client(coro_fn: Callable[[], Awaitable[T]],
                options: SessionOptions | None = None) -> T | None:
    """Run one client until done; ``None`` if Ctrl-C or SIGTERM stopped it first. Nobody
    answering is a UserError naming ``options``' endpoint and what to pass."""
    try:
        return asyncio.run(until_signal(coro_fn))
    except asyncio.CancelledError:
        return None
    except (NoListener, StatusUnavailable) as exc:
        if options is None:
            raise UserError(str(exc)) from None
        hint = "" if "is gcs start running" in str(exc) else (
            "; is gcs start running? Elsewhere: --connect tcp/HOST:7447; another mission: "
            "--mission M")
        raise UserError(f"{exc} (tried {_where(options)}{hint})") from None
    except (GoalUnanswered, BusConfigError) as exc:
        raise UserError(str(exc)) from None


def watch(args: argparse.Namespace) -> int:
    """Show every vehicle and the swarm from the bus until ``--duration`` s or Ctrl-C."""
    keys = client_keys(args, watching=True)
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
    keys = client_keys(args)
    sender = (args.sender if args.sender is not None else default_sender()).strip()
    if not sender or len(sender) > 64:
        raise UserError("--sender: expected 1-64 characters")
    options = session_options(args, _CLIENT_WAIT_S)
    point = f"[{args.x:g}, {args.y:g}, {args.z:g}]"
    try:
        answer = _run_client(lambda: submit_goal(options, keys, args.x, args.y, args.z,
                                                 sender=sender, timeout_s=_CLIENT_WAIT_S),
                             options)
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
    keys = client_keys(args)
    options = session_options(args, _CLIENT_WAIT_S)
    if _run_client(lambda: request_land(options, keys), options) is None:
        return ExitCode.INTERRUPTED
    print(f"land request sent on {keys.land}")
    return ExitCode.OK


def status(args: argparse.Namespace) -> int:
    """Print the planner's current status as indented JSON."""
    keys = client_keys(args)
    options = session_options(args, _CLIENT_WAIT_S)
    answer = _run_client(lambda: query_status(options, keys), options)
    if answer is None:
        return ExitCode.INTERRUPTED
    print(answer.model_dump_json(indent=2))
    return ExitCode.OK
