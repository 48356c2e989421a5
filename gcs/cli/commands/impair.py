"""``gcs impair``: a UDP impairment proxy (loss, jitter, reordering, duplication) on loopback,
between MAVLink vehicles and the service's links (:mod:`sim.impair`)."""

from __future__ import annotations

import argparse
import asyncio
import math

from gcs.cli.common import UserError
from gcs.cli.ports import in_use_error, is_in_use, taken
from sim.impair import Impairment, ImpairProxy, parse_address, routes, run_proxy

__all__ = ["add_arguments", "run"]


def _address(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability 0..1, got {text!r}")
    return value


def _milliseconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a duration >= 0 ms, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"expected 1..1000, got {text!r}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``gcs impair`` options."""
    p.add_argument(
        "--listen",
        action="append",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the vehicles (or any client) send, e.g. 127.0.0.1:24540 "
        "(repeatable, paired in order with --forward)",
    )
    p.add_argument(
        "--forward",
        action="append",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where their datagrams go on to, e.g. the service's udpin port "
        "127.0.0.1:14540 (repeatable)",
    )
    p.add_argument(
        "--count",
        "-n",
        type=_count,
        default=1,
        help="each pair covers this many consecutive ports on both sides "
        "(vehicle i: listen port + i -> forward port + i; default 1)",
    )
    p.add_argument(
        "--loss",
        type=_probability,
        default=0.0,
        help="probability a datagram is dropped, both directions (default 0)",
    )
    p.add_argument(
        "--loss-fwd",
        type=_probability,
        metavar="P",
        help="loss of client -> forward datagrams only (overrides --loss)",
    )
    p.add_argument(
        "--loss-rev",
        type=_probability,
        metavar="P",
        help="loss of the answers, forward -> client (overrides --loss)",
    )
    p.add_argument(
        "--jitter-ms",
        type=_milliseconds,
        default=0.0,
        help="extra delay uniform in 0..J ms; a direction keeps its order",
    )
    p.add_argument("--delay-ms", type=_milliseconds, default=0.0, help="fixed delay, ms")
    p.add_argument(
        "--reorder",
        type=_probability,
        default=0.0,
        help="probability a datagram is held back --reorder-ms so later ones overtake it",
    )
    p.add_argument(
        "--reorder-ms",
        type=_milliseconds,
        default=50.0,
        help="how long a reordered datagram is held back (default 50 ms)",
    )
    p.add_argument(
        "--duplicate", type=_probability, default=0.0, help="probability a datagram is sent twice"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    """Run the proxy until Ctrl-C (or ``--duration``); print its counts when it stops."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    try:
        table = routes(args.listen, args.forward, args.count)
        common = dict(
            delay_ms=args.delay_ms,
            jitter_ms=args.jitter_ms,
            reorder=args.reorder,
            reorder_ms=args.reorder_ms,
            duplicate=args.duplicate,
        )
        loss_fwd = args.loss if args.loss_fwd is None else args.loss_fwd
        loss_rev = args.loss if args.loss_rev is None else args.loss_rev
        proxy = ImpairProxy(
            table,
            Impairment(loss=loss_fwd, **common),
            Impairment(loss=loss_rev, **common),
            seed=args.seed,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        return asyncio.run(run_proxy(proxy, duration_s=args.duration))
    except OSError as exc:
        if is_in_use(exc):
            for host, port in args.listen:  # the listen ports are the ones asked for
                ports = range(port, port + args.count)
                if taken("udp", host, ports):
                    error = in_use_error(exc, "udp", host, ports, "gcs impair --listen",
                                         "--listen HOST:PORT")
                    raise error or UserError(str(exc)) from None
        raise UserError(f"cannot open the proxy's UDP ports: {exc.strerror or exc}; check "
                        "the --listen and --forward addresses") from None
