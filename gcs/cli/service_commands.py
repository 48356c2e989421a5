"""Subcommands of the live service (start, sim, link, watch, goal, land), registered on the
``gcs`` parser. Kept apart from :mod:`gcs.cli.main` so the fast-time commands load without the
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


def _bus_options(args: argparse.Namespace, wait_s: float = 30.0) -> Any:
    """Session options from the CLI. A process that only connects (no listen endpoint, no
    config file) is a zenoh *client* of the one it connects to: a peer without a listening
    endpoint cannot be reached by other peers, and peers do not forward between peers, while a
    peer or router does route for its clients."""
    from gcs.bus.session import SessionOptions, endpoints_arg

    connect, listen = endpoints_arg(args.connect), endpoints_arg(args.listen)
    client = bool(connect and not listen and not args.zenoh_config)
    # A client waits for the process it connects to (components may start in any order; the
    # one-shot tools wait less).
    return SessionOptions(config_file=Path(args.zenoh_config) if args.zenoh_config else None,
                          connect=connect, listen=listen, mode="client" if client else None,
                          overrides=(("connect/timeout_ms", str(int(wait_s * 1000))),)
                          if client else ())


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
    from gcs.app.service import LinkConfigError, ServiceOptions, run_service
    from gcs.bus.session import BusConfigError
    from gcs.cli.display import LiveStatus, print_summary
    from gcs.cli.main import UserError, _load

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
        except (OSError, LinkConfigError, BusConfigError) as exc:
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
    from gcs.cli.main import UserError, _load
    from sim.mavlink.cli import SimOptions, run_sim

    opts = SimOptions.from_namespace(args)
    if args.mission:
        from dataclasses import replace

        mission = _load(args.mission)
        sysids = [v.system_id for v in mission.vehicle_list()]
        first = min(s for s in sysids if s is not None) if any(sysids) else 1
        opts = replace(opts, vehicles=len(sysids), first_system_id=first,
                       positions=tuple(tuple(map(float, p)) for p in mission.start_positions()))
    try:
        return asyncio.run(run_sim(opts))
    except OSError as exc:
        raise UserError(f"cannot open the simulated vehicles' UDP ports: {exc}") from None
    except ValueError as exc:  # raised by the simulator's constructor: its options
        raise UserError(str(exc)) from None


def _register_sim(sub: argparse._SubParsersAction, name: str) -> None:
    from sim.mavlink.cli import add_sim_arguments

    p = sub.add_parser(name, help="simulated PX4-like vehicles as a process of their own")
    p.add_argument("--mission", help="take the vehicles' count, start positions and system ids "
                                     "from this mission")
    add_sim_arguments(p)
    p.set_defaults(func=_cmd_sim)


def _keys(args: argparse.Namespace, mission_name: str | None = None) -> Any:
    from gcs.bus.keys import KeySpace

    if args.prefix:
        return KeySpace(args.prefix)
    return KeySpace.for_mission(mission_name or args.mission_name)


def _targets(args: argparse.Namespace) -> tuple[Any, list[Any]]:
    """The mission (or a minimal one) and the vehicles this link process owns."""
    from gcs.cli.main import UserError, _load

    if args.mission:
        mission = _load(args.mission)
        specs = mission.vehicle_list()
        if args.vehicles:
            wanted = [v.strip() for v in args.vehicles.split(",") if v.strip()]
            unknown = sorted(set(wanted) - {v.id for v in specs})
            if unknown:
                raise UserError(f"--vehicles: {', '.join(unknown)} not in {args.mission}")
            specs = [v for v in specs if v.id in wanted]
        return mission, specs
    if not (args.uri and args.vehicle):
        raise UserError("gcs link needs --mission, or --uri with one --vehicle ID[:SYSID] per "
                        "vehicle")
    from gcs.mission.model import MissionError, parse_mission

    vehicles = []
    for item in args.vehicle:
        vid, _, sysid = item.partition(":")
        entry: dict[str, Any] = {"id": vid, "link": args.uri}
        if sysid:
            if not sysid.isdigit():
                raise UserError(f"--vehicle {item}: system id must be an integer")
            entry["system_id"] = int(sysid)
        vehicles.append(entry)
    try:
        mission = parse_mission({"name": args.mission_name, "vehicles": vehicles,
                                 "goals": {"points": [[1.0, 1.0, 1.0]]}}, "--uri/--vehicle")
    except MissionError as exc:
        raise UserError(str(exc)) from None
    return mission, mission.vehicle_list()


def _cmd_link(args: argparse.Namespace) -> int:
    from gcs.cli.main import UserError

    _quiet_logging(args.verbose)
    mission, specs = _targets(args)
    keys = _keys(args, mission.name)

    async def serve() -> None:
        from gcs.app.service import open_links
        from gcs.bus.link_bridge import LinkBridge
        from gcs.bus.session import open_session_async

        session = await open_session_async(_bus_options(args))
        try:
            sub = mission.model_copy(update={"vehicles": specs})
            async with open_links(sub, force_sim=args.sim) as (handles, links):
                bridge = LinkBridge(session, links, keys, name=args.name)
                await bridge.start()
                print(f"gcs link: serving {', '.join(handles)} on {keys.prefix}; Ctrl-C stops",
                      flush=True)
                try:
                    await asyncio.Event().wait()
                finally:
                    await bridge.close()
        finally:
            session.close()

    from gcs.app.service import LinkConfigError
    from gcs.bus.session import BusConfigError

    try:
        asyncio.run(_until_signal(serve))
    except asyncio.CancelledError:
        return 0
    except (OSError, LinkConfigError, BusConfigError) as exc:
        raise UserError(f"cannot open a link or the bus: {exc}") from None
    return 0


def _register_link(sub: argparse._SubParsersAction, name: str) -> None:
    p = sub.add_parser(name, help="bridge vehicles to the bus as a process of its own")
    p.add_argument("--mission", help="serve this mission's vehicles (or --vehicles of them)")
    p.add_argument("--vehicles", metavar="ID,ID", help="only these vehicles of the mission")
    p.add_argument("--uri", help="a link URI, e.g. udpin://0.0.0.0:14540 (without --mission)")
    p.add_argument("--vehicle", action="append", metavar="ID[:SYSID]",
                   help="a vehicle on --uri (repeatable)")
    p.add_argument("--mission-name", default="default", help="bus prefix swarm/<name> "
                                                             "when there is no --mission")
    p.add_argument("--name", help="this link process's name on the bus")
    p.add_argument("--sim", action="store_true", help="serve simulated vehicles instead")
    p.add_argument("--verbose", "-v", action="store_true")
    _add_bus_arguments(p)
    p.set_defaults(func=_cmd_link)


def _client_keys(args: argparse.Namespace) -> Any:
    from gcs.cli.main import _load

    if args.mission:
        return _keys(args, _load(args.mission).name)
    return _keys(args)


def _run_client(coro_fn: Callable[[], Any]) -> Any:
    from gcs.bus.clients import NoListener, StatusUnavailable
    from gcs.bus.session import BusConfigError
    from gcs.cli.main import UserError

    try:
        return asyncio.run(_until_signal(coro_fn))
    except asyncio.CancelledError:
        return None
    except (NoListener, StatusUnavailable, BusConfigError) as exc:
        raise UserError(str(exc)) from None


def _cmd_watch(args: argparse.Namespace) -> int:
    from gcs.bus.watch import watch

    keys = _client_keys(args)
    _run_client(lambda: watch(_bus_options(args, 5.0), keys, duration_s=args.duration,
                              plain=True if args.plain else None))
    return 0


def _cmd_goal(args: argparse.Namespace) -> int:
    import pydantic

    from gcs.bus.clients import send_goal
    from gcs.cli.main import UserError

    keys = _client_keys(args)
    try:
        goal = _run_client(lambda: send_goal(_bus_options(args, 5.0), keys, args.x, args.y,
                                             args.z))
    except pydantic.ValidationError:
        raise UserError(f"goal ({args.x}, {args.y}, {args.z}) is not a valid position") from None
    if goal is None:
        return 130
    print(f"goal {list(goal.position)} sent on {keys.goal}")
    return 0


def _cmd_land(args: argparse.Namespace) -> int:
    from gcs.bus.clients import request_land

    keys = _client_keys(args)
    if _run_client(lambda: request_land(_bus_options(args, 5.0), keys)) is None:
        return 130
    print(f"land request sent on {keys.land}")
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from gcs.bus.clients import query_status

    keys = _client_keys(args)
    status = _run_client(lambda: query_status(_bus_options(args, 5.0), keys))
    if status is None:
        return 130
    print(status.model_dump_json(indent=2))
    return 0


def _client_parser(sub: argparse._SubParsersAction, name: str, help_: str
                   ) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_)
    p.add_argument("--mission", help="the mission (for its bus prefix)")
    p.add_argument("--mission-name", default="default",
                   help="bus prefix swarm/<name> when there is no --mission")
    _add_bus_arguments(p)
    return p


def _register_watch(sub: argparse._SubParsersAction, name: str) -> None:
    p = _client_parser(sub, name, "live table of every vehicle and the swarm, from the bus")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--plain", action="store_true", help="print lines instead of a live table")
    p.set_defaults(func=_cmd_watch)


def _register_goal(sub: argparse._SubParsersAction, name: str) -> None:
    p = _client_parser(sub, name, "send a new live goal (x y z, m, world ENU)")
    for axis in ("x", "y", "z"):
        p.add_argument(axis, type=float)
    p.set_defaults(func=_cmd_goal)


def _register_land(sub: argparse._SubParsersAction, name: str) -> None:
    p = _client_parser(sub, name, "land every vehicle")
    p.set_defaults(func=_cmd_land)


def _register_status(sub: argparse._SubParsersAction, name: str) -> None:
    p = _client_parser(sub, name, "ask the planner for the mission's current status")
    p.set_defaults(func=_cmd_status)


COMMANDS: list[tuple[str, Callable[[argparse._SubParsersAction, str], None]]] = [
    ("start", _register_start),
    ("sim", _register_sim),
    ("link", _register_link),
    ("watch", _register_watch),
    ("goal", _register_goal),
    ("land", _register_land),
    ("status", _register_status),
]
