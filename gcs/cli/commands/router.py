"""``gcs router``: a zenoh router that the planner, the link processes and the tools connect to.

One process in router mode, multicast scouting off (as every session here), listening where
``--listen`` or the ``--zenoh-config`` file says, until Ctrl-C or SIGTERM. Link processes, the
planner (``gcs start --planner-only``) and the tools (``gcs watch``, ``gcs goal`` ...) connect
to it with ``--connect ENDPOINT``: given only ``--connect``, each one is a zenoh *client*
(:func:`gcs.cli.commands.live.session_options`), which the router routes for; a session with
``--listen`` as well, or a configuration file, is a peer, which a router routes for as well.
docs/scaleout.md gives the layouts and the upstream ``zenohd`` equivalent.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

import zenoh

from gcs.bus.session import (
    BusConfigError,
    EndpointInUse,
    SessionOptions,
    build_config,
    endpoints_arg,
    open_session_async,
)
from gcs.cli.commands.live import quiet_logging, until_signal
from gcs.cli.common import ExitCode, UserError

__all__ = ["add_arguments", "router_options", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``gcs router``'s options."""
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (this host only), "
                        "tls/0.0.0.0:7447 (every interface, TLS: needs --zenoh-config with the "
                        "certificates); repeatable; default tcp/127.0.0.1:7447 without a file")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="a zenoh JSON5 configuration file (TLS certificates, users, access "
                        "control); its mode is replaced by router, --listen endpoints are added")
    p.add_argument("--verbose", "-v", action="store_true",
                   help="log every session that connects or leaves")


def router_options(args: argparse.Namespace) -> SessionOptions:
    """The router's session options: router mode, the endpoints asked for (loopback 7447 when
    neither ``--listen`` nor a file is given)."""
    listen = endpoints_arg(args.listen)
    if not listen and not args.zenoh_config:
        listen = ("tcp/127.0.0.1:7447",)
    return SessionOptions(config_file=Path(args.zenoh_config) if args.zenoh_config else None,
                          listen=listen, mode="router")


def _listening(options: SessionOptions) -> list[str]:
    """The endpoints the router's configuration listens on (the file's and ``--listen``)."""
    raw = json.loads(build_config(options).get_json("listen/endpoints"))
    if isinstance(raw, dict):  # per mode: {"router": [...], "peer": [...]}
        raw = raw.get("router", [])
    return [str(x) for x in raw] if isinstance(raw, list) else []


def _on_transport(event: zenoh.TransportEvent) -> None:
    t = event.transport
    what = "connected" if event.kind == zenoh.SampleKind.PUT else "left"
    print(f"gcs router: {str(t.whatami).lower()} {t.zid} {what}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Route until Ctrl-C or SIGTERM (then :attr:`ExitCode.OK`)."""
    quiet_logging(args.verbose)
    options = router_options(args)
    try:
        endpoints = _listening(options)
    except BusConfigError as exc:
        raise UserError(f"{exc}") from None
    if not endpoints:
        raise UserError("gcs router listens nowhere: give --listen tcp/127.0.0.1:7447 (or "
                        "listen/endpoints in the --zenoh-config file)")

    async def serve() -> None:
        session = await open_session_async(options)
        try:
            listener = None
            if args.verbose:
                listener = session.info.declare_transport_events_listener(_on_transport)
            print(f"gcs router {session.info.zid()}: listening on {', '.join(endpoints)}; "
                  "connect with --connect ENDPOINT; Ctrl-C stops", flush=True)
            try:
                await asyncio.Event().wait()
            finally:
                if listener is not None:
                    listener.undeclare()
        finally:
            session.close()

    try:
        asyncio.run(until_signal(serve))
    except asyncio.CancelledError:
        print("gcs router: stopped", flush=True)
        return ExitCode.OK
    except EndpointInUse as exc:
        raise UserError(f"{exc.endpoint} is already in use (another gcs router, gcs start or "
                        "zenohd?): choose another port with --listen") from None
    except BusConfigError as exc:
        if "not supported" in str(exc).lower():  # zenoh: "Unicast not supported for foo ..."
            raise UserError(f"bad --listen endpoint ({exc}); write tcp/HOST:PORT or "
                            "tls/HOST:PORT, e.g. tcp/127.0.0.1:7447") from None
        raise UserError(f"{exc}") from None
    return ExitCode.OK
