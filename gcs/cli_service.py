"""Subcommands of the live service (start, sim, link, watch, goal, land), registered on the
``gcs`` parser. Kept apart from :mod:`gcs.cli` so the fast-time commands load without the
network stack."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["COMMANDS"]


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh bus (default: one process, in-process session)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 configuration file")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("--prefix", help="bus key prefix (default swarm/<mission name>)")


def _bus_options(args: argparse.Namespace) -> Any:
    from gcs.bus.session import SessionOptions, endpoints_arg

    return SessionOptions(config_file=Path(args.zenoh_config) if args.zenoh_config else None,
                          connect=endpoints_arg(args.connect), listen=endpoints_arg(args.listen))


def _quiet_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


async def _until_signal(main: Callable[[], Any]) -> Any:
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


def _cmd_start(args: argparse.Namespace) -> int:
    from gcs.cli import UserError, _load
    from gcs.service import ServiceOptions, run_service
    from gcs.ui import LiveStatus, print_summary

    _quiet_logging(args.verbose)
    mission = _load(args.mission)
    with LiveStatus(not args.quiet, mission.name, len(mission.vehicle_list())) as live:
        opts = ServiceOptions(
            sim=args.sim,
            summary_path=Path(args.summary) if args.summary else None,
            log_path=Path(args.log) if args.log else None,
            tlog_path=Path(args.tlog) if args.tlog else None,
            bus=_bus_options(args), prefix=args.prefix, planner_only=args.planner_only,
            on_status=live.status, on_event=live.event,
        )
        try:
            summary = asyncio.run(_until_signal(lambda: run_service(mission, opts)))
        except asyncio.CancelledError:
            print("gcs: interrupted; every vehicle was told to land", file=sys.stderr)
            return 130
        except OSError as exc:
            raise UserError(f"cannot open a link or the bus: {exc}") from None
    if not args.quiet:
        print_summary(summary)
    return 0 if summary.get("completed") else 1


def _register_start(sub: argparse._SubParsersAction, name: str) -> None:
    p = sub.add_parser(name, help="fly a mission (simulated vehicles for sim:// links)")
    p.add_argument("--mission", required=True)
    p.add_argument("--sim", action="store_true",
                   help="fly every vehicle on simulated vehicles, whatever its link says")
    p.add_argument("--summary", metavar="FILE.json")
    p.add_argument("--log", metavar="FILE.jsonl", help="per-step flight log (gcs report reads it)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="every MAVLink frame in and out")
    p.add_argument("--planner-only", action="store_true",
                   help="plan over the bus only; the links run in `gcs link` processes")
    p.add_argument("--quiet", "-q", action="store_true")
    p.add_argument("--verbose", "-v", action="store_true", help="log every event")
    _add_bus_arguments(p)
    p.set_defaults(func=_cmd_start)


def _cmd_sim(args: argparse.Namespace) -> int:
    from gcs.cli import UserError, _load
    from sim.mavlink.cli import SimOptions, run_sim

    opts = SimOptions.from_namespace(args)
    if args.mission:
        from dataclasses import replace

        from gcs.fastsim import start_positions

        mission = _load(args.mission)
        sysids = [v.system_id for v in mission.vehicle_list()]
        first = min(s for s in sysids if s is not None) if any(sysids) else 1
        opts = replace(opts, vehicles=len(sysids), first_system_id=first,
                       positions=tuple(tuple(map(float, p)) for p in start_positions(mission)))
    try:
        return asyncio.run(run_sim(opts))
    except OSError as exc:
        raise UserError(f"cannot open the simulated vehicles' UDP ports: {exc}") from None


def _register_sim(sub: argparse._SubParsersAction, name: str) -> None:
    from sim.mavlink.cli import add_sim_arguments

    p = sub.add_parser(name, help="simulated PX4-like vehicles as a process of their own")
    p.add_argument("--mission", help="take the vehicles' count, start positions and system ids "
                                     "from this mission")
    add_sim_arguments(p)
    p.set_defaults(func=_cmd_sim)


COMMANDS: list[tuple[str, Callable[[argparse._SubParsersAction, str], None]]] = [
    ("start", _register_start),
    ("sim", _register_sim),
]
