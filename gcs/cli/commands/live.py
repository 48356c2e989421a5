"""What the subcommands on the bus share: session options and key space from the command line,
logging, and running until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TypeVar

from gcs.bus.keys import KeySpace
from gcs.bus.session import LOCAL_ENDPOINT, SessionOptions, endpoints_arg
from gcs.cli.common import UserError

__all__ = ["default_endpoint", "key_space", "quiet_logging", "session_options", "until_signal"]

T = TypeVar("T")


def default_endpoint(args: argparse.Namespace) -> bool:
    """True if no bus option was given (``--zenoh-config``, ``--connect``, ``--listen``,
    ``--no-listen``): the command then uses :data:`~gcs.bus.session.LOCAL_ENDPOINT`."""
    return not (args.zenoh_config or args.connect or args.listen
                or getattr(args, "no_listen", False))


def session_options(args: argparse.Namespace, wait_s: float = 30.0, *,
                    default: str = "connect") -> SessionOptions:
    """Session options from the bus arguments (``--zenoh-config``, ``--connect``, ``--listen``).

    With none of them, ``default`` says what the command does on
    :data:`~gcs.bus.session.LOCAL_ENDPOINT` (loopback): ``"listen"`` (``gcs start``) or
    ``"connect"`` (every other command), so that local tools reach a local mission with no
    flags. ``--no-listen`` (``gcs start`` only) keeps the bus inside the process.

    A process that only connects (no listen endpoint, no config file) is a zenoh *client* of the
    one it connects to, waiting up to ``wait_s`` (s) for it: a peer without a listening endpoint
    cannot be reached by other peers, and peers do not forward between peers, while a peer or
    router does route for its clients.
    """
    if getattr(args, "no_listen", False) and (args.listen or args.connect or args.zenoh_config):
        raise UserError("--no-listen keeps the bus inside this process: it cannot go with "
                        "--listen, --connect or --zenoh-config")
    connect, listen = endpoints_arg(args.connect), endpoints_arg(args.listen)
    if default_endpoint(args):
        if default == "listen":
            listen = (LOCAL_ENDPOINT,)
        else:
            connect = (LOCAL_ENDPOINT,)
    client = bool(connect and not listen and not args.zenoh_config)
    # A client waits for the process it connects to (components may start in any order; the
    # one-shot tools wait less).
    return SessionOptions(config_file=Path(args.zenoh_config) if args.zenoh_config else None,
                          connect=connect, listen=listen, mode="client" if client else None,
                          overrides=(("connect/timeout_ms", str(int(wait_s * 1000))),)
                          if client else ())


def key_space(args: argparse.Namespace, mission_name: str | None = None) -> KeySpace:
    """``--prefix`` if given, else ``swarm/<mission_name or --mission-name>``."""
    if args.prefix:
        return KeySpace(args.prefix)
    return KeySpace.for_mission(mission_name or args.mission_name)


def quiet_logging(verbose: bool) -> None:
    """Log warnings and worse (every event with ``verbose``) to stderr, one line each."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


async def until_signal(main: Callable[[], Awaitable[T]]) -> T:
    """Run ``main()``; SIGINT/SIGTERM cancel it (so the supervisor lands everyone first)."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(main())
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, task.cancel)
            installed.append(sig)
    try:
        return await task
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
