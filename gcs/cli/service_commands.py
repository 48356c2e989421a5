"""The live service's subcommands (start, sim, link, router, watch, goal, land, status, web,
replay): their arguments, registered on the ``gcs`` parser by :mod:`gcs.cli.main`.

Standard library only (and :mod:`gcs.cli.common`). The code that runs them
(:mod:`gcs.cli.commands.service`, :mod:`~gcs.cli.commands.simulator`,
:mod:`~gcs.cli.commands.bus_clients`) brings zenoh, the links and their protocol stacks
(pymavlink; cflib when a mission names Crazyflies) with it, so each one is imported only
when its subcommand runs: ``gcs --help`` and the fast-time commands load without the network
stack.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from gcs.cli.common import SubcommandParser

__all__ = ["COMMANDS"]

Subparsers = argparse._SubParsersAction


# gcs.bus.session.LOCAL_ENDPOINT, spelled out here because this module may not import zenoh (a
# test checks that the two agree).
LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"


def _add_bus_arguments(p: argparse.ArgumentParser, listens: bool = False) -> None:
    """The bus options; ``listens``: the command listens (``gcs start``) rather than connects
    when none is given."""
    default = (f"listen on {LOCAL_ENDPOINT} (this host only)" if listens
               else f"connect to {LOCAL_ENDPOINT}")
    g = p.add_argument_group(f"zenoh bus (default: {default})")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 configuration file")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("--prefix", help="bus key prefix (default swarm/<mission name>)")
    if listens:
        g.add_argument("--no-listen", action="store_true",
                       help="no bus endpoint at all: the bus stays inside this process")


def _start(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the links, pymavlink, zenoh.
    from gcs.cli.commands import service

    return service.start(args)


# `gcs start`'s exit statuses (gcs.cli.common.ExitCode, decided by mission_exit), for --help.
START_EPILOG = """\
exit status:
  0    completed: every goal of the mission reached, every vehicle landed and disarmed
  1    aborted after take-off (a goal or the landing timed out, every vehicle lost, a
       command refused in flight), or a vehicle did not end landed and disarmed (lost in
       the air, still armed): the summary says which and how it ended
  2    a mistake to fix (mission file, option, port): one line says what to do
  3    unsafe: a distance of the mission's safety: section was broken (whatever else)
  4    refused: nothing took off (vehicles not heard in time, the preflight check refused
       the start positions, a vehicle refused to arm)
  5    on request: an operator changed the plan (gcs land before the last goal, or live
       goals in place of the mission's), and everyone landed and disarmed
  130  interrupted by Ctrl-C or SIGTERM: everyone was told to land; summary written
"""


def _register_start(sub: Subparsers, name: str) -> None:
    p = sub.add_parser(name, help="fly a mission (simulated vehicles for sim:// links)",
                       description="Fly a mission with a live display (stderr): the swarm's "
                       "figures against the mission's safety margins and one row per vehicle; "
                       "a summary at the end, also after Ctrl-C.",
                       epilog=START_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mission", required=True, metavar="M", help="the mission file (YAML)")
    p.add_argument("--sim", action="store_true",
                   help="fly every vehicle on simulated vehicles, whatever its link says")
    p.add_argument("--summary", metavar="FILE.json",
                   help="write the mission's summary there when it ends (also on Ctrl-C)")
    p.add_argument("--log", metavar="FILE.jsonl", help="per-step flight log (gcs report reads it)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="every MAVLink frame in and out")
    p.add_argument("--planner-only", action="store_true",
                   help="plan over the bus only; the links run in `gcs link` processes")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no live display and no summary table (the exit status tells)")
    p.add_argument("--verbose", "-v", action="store_true", help="log every event")
    _add_bus_arguments(p, listens=True)
    _add_web_arguments(p)
    p.set_defaults(func=_start)


# gcs.web.embed.DEFAULT_HOST/DEFAULT_PORT, spelled out here (this module may not import aiohttp).
WEB_DEFAULT = "127.0.0.1:8765"


def _add_web_arguments(p: argparse.ArgumentParser) -> None:
    """``gcs start``'s web view options."""
    g = p.add_argument_group(f"web view (default: served on http://{WEB_DEFAULT}, this host "
                             "only; docs/web.md)")
    w = g.add_mutually_exclusive_group()
    w.add_argument("--web", metavar="HOST:PORT",
                   help=f"serve the web view on this address (default {WEB_DEFAULT}); "
                        "anything but loopback needs the operator's own authentication in front")
    w.add_argument("--no-web", action="store_true", help="serve no web view")
    g.add_argument("--web-read-only", action="store_true",
                   help="the web view shows the swarm but sends no goal and no land request")


def _lazy_parser(sub: Subparsers, name: str, help: str,
                 arguments: Callable[[argparse.ArgumentParser], None]) -> SubcommandParser:
    """A subcommand whose arguments are added only when it is the one parsed (``arguments``
    imports the module that defines them: see the module docstring)."""
    p = sub.add_parser(name, help=help)
    if not isinstance(p, SubcommandParser):
        raise TypeError("the gcs subcommands' parser class must be SubcommandParser")
    p.add_arguments_later(arguments)
    return p


def _sim(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the simulated vehicles, pymavlink, scipy.
    from gcs.cli.commands import simulator

    return simulator.run(args)


def _sim_arguments(p: argparse.ArgumentParser) -> None:
    # Imported when `gcs sim` is parsed, not when the parser is built: the simulator defines
    # these options, and importing it loads pymavlink and scipy (~0.4 s).
    from sim.mavlink.cli import add_sim_arguments

    add_sim_arguments(p)


def _register_sim(sub: Subparsers, name: str) -> None:
    p = _lazy_parser(sub, name, "simulated PX4-like vehicles (UDP) or ArduCopters (TCP, "
                     "--autopilot ardupilot) as a process of their own", _sim_arguments)
    p.add_argument("--mission", help="take the vehicles' count, start positions, system ids, "
                                     "datum and origins (and, without --autopilot, the kind) "
                                     "from this mission; vehicles on udpin://HOST:PORT links "
                                     "send to their link's port (one socket per port, so "
                                     "--gcs-port does not apply)")
    p.set_defaults(func=_sim)


def _link(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the links, pymavlink, zenoh.
    from gcs.cli.commands import service

    return service.link(args)


def _positive_hz(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.1 <= value <= 200.0:
        raise argparse.ArgumentTypeError(f"expected a rate of 0.1..200 Hz, got {text!r}")
    return value


def _register_link(sub: Subparsers, name: str) -> None:
    p = sub.add_parser(name, help="bridge vehicles to the bus as a process of its own")
    p.add_argument("--mission", help="serve this mission's vehicles (or --vehicles of them)")
    p.add_argument("--vehicles", metavar="SLICE",
                   help="serve only this shard of the mission's vehicles: ids and ranges, "
                        "e.g. uav1..uav250 or uav1..uav10,uav20,lead")
    p.add_argument("--position-hz", type=_positive_hz, metavar="HZ",
                   help="LOCAL_POSITION_NED rate asked of each MAVLink vehicle, Hz (default "
                        "30); lower it for large shards")
    p.add_argument("--uri", help="a link URI, e.g. udpin://0.0.0.0:14540 (without --mission)")
    p.add_argument("--vehicle", action="append", metavar="ID[:SYSID]",
                   help="a vehicle on --uri (repeatable)")
    p.add_argument("--mission-name", default="default", help="bus prefix swarm/<name> "
                                                             "when there is no --mission")
    p.add_argument("--name", help="this link process's name on the bus")
    p.add_argument("--arena", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="the room's corners in m, ENU (without --mission): set points are kept "
                        "inside it and a vehicle beyond it is landed")
    p.add_argument("--v-max", type=float, metavar="M/S",
                   help="set-point speed limit, m/s (without --mission; default 0.5)")
    p.add_argument("--sim", action="store_true", help="serve simulated vehicles instead")
    p.add_argument("--verbose", "-v", action="store_true", help="log every event")
    _add_bus_arguments(p)
    p.set_defaults(func=_link)


def _client_parser(sub: Subparsers, name: str, help_: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_)
    p.add_argument("--mission", help="the mission (for its bus prefix)")
    p.add_argument("--mission-name", metavar="NAME",
                   help="bus prefix swarm/NAME when there is no --mission (default: the one "
                        "planner the bus reaches, else swarm/default)")
    _add_bus_arguments(p)
    return p


def _watch(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring), as in _goal, _land and _status: zenoh.
    from gcs.cli.commands import bus_clients

    return bus_clients.watch(args)


def _goal(args: argparse.Namespace) -> int:
    # Imported on use: zenoh.
    from gcs.cli.commands import bus_clients

    return bus_clients.goal(args)


def _land(args: argparse.Namespace) -> int:
    # Imported on use: zenoh.
    from gcs.cli.commands import bus_clients

    return bus_clients.land(args)


def _status(args: argparse.Namespace) -> int:
    # Imported on use: zenoh.
    from gcs.cli.commands import bus_clients

    return bus_clients.status(args)


def _register_watch(sub: Subparsers, name: str) -> None:
    p = _client_parser(sub, name, "live table of every vehicle and the swarm, from the bus")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--plain", action="store_true", help="print lines instead of a live table")
    p.set_defaults(func=_watch)


def _register_goal(sub: Subparsers, name: str) -> None:
    p = _client_parser(sub, name, "send a new live goal (x y z, m, world ENU); the planner "
                                  "checks it as it checked the mission's goals and answers "
                                  "accepted (exit 0) or refused with the reason (exit 2)")
    for axis, direction in (("x", "east"), ("y", "north"), ("z", "up")):
        p.add_argument(axis, type=float, help=f"goal {axis}, m {direction} (world ENU)")
    p.add_argument("--sender", metavar="NAME",
                   help="who sends the goal, as the planner records it in the summary "
                        "(default: user@host)")
    p.set_defaults(func=_goal)


def _register_land(sub: Subparsers, name: str) -> None:
    p = _client_parser(sub, name, "land every vehicle")
    p.set_defaults(func=_land)


def _web(args: argparse.Namespace) -> int:
    # Imported on use: zenoh, aiohttp.
    from gcs.cli.commands import web

    return web.web(args)


def _replay(args: argparse.Namespace) -> int:
    # Imported on use: aiohttp.
    from gcs.cli.commands import web

    return web.replay(args)


def _register_web(sub: Subparsers, name: str) -> None:
    p = _client_parser(sub, name, "serve the web view (map, side view, vehicles, safety "
                                  "distances, goals by click) of a running swarm, from the bus")
    p.add_argument("--listen-http", metavar="HOST:PORT", default=WEB_DEFAULT,
                   help=f"the page's address (default {WEB_DEFAULT}: this host only; anything "
                        "else needs the operator's own authentication in front)")
    p.add_argument("--read-only", action="store_true",
                   help="show the swarm but send no goal and no land request")
    p.add_argument("--sender", metavar="NAME",
                   help="who sends the page's goals, as the planner records it "
                        "(default: web:user@host)")
    p.set_defaults(func=_web)


def _register_replay(sub: Subparsers, name: str) -> None:
    p = sub.add_parser(name, help="play a step log (--log of gcs start or gcs simulate) into "
                                  "the web view: play, pause, speed, seek")
    p.add_argument("log", metavar="LOG.jsonl", help="the step log to play")
    p.add_argument("--http", metavar="HOST:PORT", default=WEB_DEFAULT,
                   help=f"the page's address (default {WEB_DEFAULT})")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="playback speed, times real time (0.25 to 8; default 1)")
    p.set_defaults(func=_replay)


def _register_status(sub: Subparsers, name: str) -> None:
    p = _client_parser(sub, name, "ask the planner for the mission's current status")
    p.set_defaults(func=_status)


def _impair(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the proxy and its asyncio endpoints.
    from gcs.cli.commands import impair

    return impair.run(args)


def _impair_arguments(p: argparse.ArgumentParser) -> None:
    # Imported when `gcs impair` is parsed (as `gcs sim`'s): the proxy's module defines them.
    from gcs.cli.commands.impair import add_arguments

    add_arguments(p)


def _register_impair(sub: Subparsers, name: str) -> None:
    p = _lazy_parser(sub, name, "a UDP proxy that drops, delays, reorders and duplicates "
                     "datagrams (loss tests on loopback)", _impair_arguments)
    p.set_defaults(func=_impair)


def _keys(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the MAVLink link (pymavlink) for install.
    from gcs.cli.commands import keys

    return keys.run(args)


def _keys_arguments(p: argparse.ArgumentParser) -> None:
    # Imported when `gcs keys` is parsed (as `gcs sim`'s): the keys module defines them.
    from gcs.cli.commands.keys import add_arguments

    add_arguments(p)


def _register_keys(sub: Subparsers, name: str) -> None:
    p = _lazy_parser(sub, name, "MAVLink 2 signing keys: create one, show its fingerprint, "
                     "install it on a vehicle (SETUP_SIGNING)", _keys_arguments)
    p.set_defaults(func=_keys)


def _router(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): zenoh.
    from gcs.cli.commands import router

    return router.run(args)


def _router_arguments(p: argparse.ArgumentParser) -> None:
    # Imported when `gcs router` is parsed (as `gcs sim`'s): the router's module defines them.
    from gcs.cli.commands.router import add_arguments

    add_arguments(p)


def _register_router(sub: Subparsers, name: str) -> None:
    p = _lazy_parser(sub, name, "a zenoh router that the planner, the link processes and the "
                     "tools connect to (--connect ENDPOINT; docs/scaleout.md)", _router_arguments)
    p.set_defaults(func=_router)


# (subcommand name, function that adds it to the ``gcs`` subparsers), in the order of --help.
COMMANDS: list[tuple[str, Callable[[Subparsers, str], None]]] = [
    ("start", _register_start),
    ("sim", _register_sim),
    ("link", _register_link),
    ("router", _register_router),
    ("watch", _register_watch),
    ("goal", _register_goal),
    ("land", _register_land),
    ("status", _register_status),
    ("web", _register_web),
    ("replay", _register_replay),
    ("impair", _register_impair),
    ("keys", _register_keys),
]
