"""``gcs web`` (the web view of a running swarm, as one more bus client), ``gcs replay`` (a step
log played into the same page), and ``gcs start``'s web options (:func:`start_web_options`)."""

from __future__ import annotations

import argparse
import asyncio
import sys

from gcs.bus.session import BusConfigError
from gcs.bus.tuning import settle_heap
from gcs.cli.commands.bus_clients import client_keys, default_sender
from gcs.cli.commands.live import quiet_logging, session_options, until_signal
from gcs.cli.common import ExitCode, UserError
from gcs.flight.steplog import LogError
from gcs.web.bus_source import BusSource
from gcs.web.embed import DEFAULT_HOST, DEFAULT_PORT, WebOptions, parse_address
from gcs.web.model import ViewModel
from gcs.web.replay import MAX_SPEED, MIN_SPEED, load_replay
from gcs.web.server import WebServer, WebServerError
from gcs.web.source import Source

__all__ = ["replay", "start_web_options", "web"]

# How long `gcs web` waits (s) for the bus it connects to: it is a long-lived client.
_WAIT_S = 30.0


def _address(text: str, option: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ValueError as exc:
        raise UserError(f"{option} {exc}") from None


def start_web_options(args: argparse.Namespace) -> WebOptions | None:
    """``gcs start``'s ``--web`` / ``--no-web`` / ``--web-read-only`` as :class:`WebOptions`
    (None for ``--no-web``). The default address is optional: taken, it is one notice line."""
    if getattr(args, "no_web", False):
        return None
    asked = getattr(args, "web", None)
    host, port = _address(asked, "--web") if asked else (DEFAULT_HOST, DEFAULT_PORT)
    return WebOptions(host=host, port=port, optional=not asked,
                      read_only=bool(getattr(args, "web_read_only", False)),
                      sender=f"web:{default_sender()}"[:64],
                      on_ready=lambda url: print(f"web view: {url}", flush=True))


def _serve(source: Source, host: str, port: int, what: str) -> int:
    async def main() -> None:
        server = WebServer(source, host=host, port=port)
        url = await server.start()
        print(f"{what}: {url} (Ctrl-C stops)", flush=True)
        settle_heap()  # the page shares a host with the planner: keep its collections short
        try:
            await asyncio.Event().wait()
        finally:
            await server.close()

    try:
        asyncio.run(until_signal(main))
    except asyncio.CancelledError:
        return ExitCode.OK
    except WebServerError as exc:
        where = f"{host}:{port}"
        hint = "choose another with --listen-http HOST:PORT" if what == "web view" else \
            "choose another with --http HOST:PORT"
        raise UserError(f"{exc}" + ("" if where in str(exc) else f" ({where})") + f"; {hint}"
                        ) from None
    except BusConfigError as exc:
        raise UserError(f"cannot open the bus: {exc}") from None
    return ExitCode.OK


def web(args: argparse.Namespace) -> int:
    """Serve the web view of the swarm on the bus until Ctrl-C."""
    quiet_logging(False)
    host, port = _address(args.listen_http, "--listen-http")
    sender = args.sender if args.sender is not None else f"web:{default_sender()}"
    if not sender.strip() or len(sender) > 64:
        raise UserError("--sender: expected 1-64 characters")
    keys = client_keys(args, watching=True)  # after the checks: it may look for planners
    model = ViewModel("live", read_only=args.read_only)
    options = session_options(args, _WAIT_S)
    source = BusSource(model, keys, options=options, sender=sender, read_only=args.read_only)
    where = (", ".join(options.connect) or (f"the bus of {options.config_file}"
                                              if options.config_file else "the local bus"))
    print(f"gcs web: {keys.prefix}, connecting to {where} ...", file=sys.stderr, flush=True)
    return _serve(source, host, port, "web view")


def replay(args: argparse.Namespace) -> int:
    """Play a step log into the web view until Ctrl-C."""
    quiet_logging(False)
    host, port = _address(args.http, "--http")
    if not MIN_SPEED <= args.speed <= MAX_SPEED:
        raise UserError(f"--speed {args.speed:g}: expected {MIN_SPEED:g} to {MAX_SPEED:g} "
                        "(times real time)")
    try:
        source = load_replay(args.log, ViewModel("replay", read_only=True), speed=args.speed)
    except LogError as exc:
        raise UserError(f"{exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{args.log}: cannot read it as a step log ({exc}); expected a --log "
                        "file written by gcs start or gcs simulate") from None
    return _serve(source, host, port, "replay")
