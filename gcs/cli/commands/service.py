"""``gcs start`` (fly a mission) and ``gcs link`` (bridge vehicles to the bus)."""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from pathlib import Path
from typing import Any

from gcs.app.guarding import link_guard
from gcs.app.placement import world_frame
from gcs.app.service import (
    LinkConfigError,
    ServiceOptions,
    SummaryError,
    open_links,
    run_service,
)
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.session import BusConfigError, EndpointInUse, open_session_async
from gcs.bus.tuning import settle_heap
from gcs.cli.commands.live import (
    default_endpoint,
    key_space,
    quiet_logging,
    session_options,
    until_signal,
)
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.commands.web import start_web_options
from gcs.cli.common import ExitCode, UserError, mission_exit
from gcs.cli.display import LiveStatus, Margins, print_summary
from gcs.mission import Mission, MissionError, MissionSummary, VehicleSpec, parse_mission
from gcs.mission.slices import select
from gcs.web.server import WebServerError

__all__ = ["link", "start"]


def start(args: argparse.Namespace) -> int:
    """Fly the mission with the live display; the exit status says how it ended
    (:func:`~gcs.cli.common.mission_exit`: completed, refused, aborted, on request, unsafe)."""
    quiet_logging(args.verbose)
    mission = load_mission_file(args.mission)
    web = start_web_options(args)  # --web / --no-web (gcs.cli.commands.web): checked first
    finished: list[MissionSummary] = []  # the summary, also of a run Ctrl-C interrupted
    ids = [v.id for v in mission.vehicle_list()]
    with LiveStatus(not args.quiet, mission.name, len(ids), margins=Margins.of(mission),
                    ids=ids) as live:
        opts = ServiceOptions(
            on_summary=finished.append,
            on_supervisor=live.attach,  # the per-vehicle rows read its vehicle handles
            sim=args.sim,
            summary_path=Path(args.summary) if args.summary else None,
            log_path=Path(args.log) if args.log else None,
            tlog_path=Path(args.tlog) if args.tlog else None,
            bus=session_options(args, default="listen"), prefix=args.prefix,
            planner_only=args.planner_only, on_status=live.status, on_event=live.event,
            # A taken default port does not stop a mission that flies its own links; a planner
            # alone is useless without its endpoint (its links would find another one there).
            listen_optional=default_endpoint(args) and not args.planner_only,
            on_notice=lambda line: print(f"gcs start: {line}", file=sys.stderr, flush=True),
            web=web,
        )
        interrupted = False
        try:
            summary = asyncio.run(until_signal(lambda: run_service(mission, opts)))
        except asyncio.CancelledError:
            interrupted = True
        except SummaryError as exc:
            raise UserError(str(exc)) from None
        except WebServerError as exc:  # an address asked for with --web
            raise UserError(f"{exc}: choose another with --web HOST:PORT, or --no-web") from None
        except EndpointInUse as exc:
            raise UserError(f"{exc}: choose another port with --listen tcp/127.0.0.1:PORT"
                            + ("" if args.planner_only else ", or --no-listen")) from None
        except (OSError, LinkConfigError, BusConfigError) as exc:
            raise UserError(f"cannot open a link or the bus: {exc}") from None
    if interrupted:
        # Everyone was told to land first; the summary (interrupted: true) was written.
        if finished and not args.quiet:
            print_summary(finished[-1])
        saved = f"; summary in {args.summary}" if finished and args.summary else ""
        print(f"gcs: interrupted; every vehicle was told to land{saved}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if not args.quiet:
        print_summary(summary)
    return mission_exit(summary.completed, summary.safe, summary.outcome)


def _targets(args: argparse.Namespace) -> tuple[Mission, list[VehicleSpec]]:
    """The mission (or a minimal one built from ``--uri``/``--vehicle``) and the vehicles this
    link process owns."""
    if args.mission:
        mission = load_mission_file(args.mission)
        specs = mission.vehicle_list()
        if args.vehicles:  # a shard: ids, ranges (uav1..uav250) and mixes (gcs.mission.slices)
            try:
                wanted = set(select(args.vehicles, [v.id for v in specs]))
            except ValueError as exc:
                raise UserError(f"{exc} ({args.mission}); name that file's vehicle ids") from None
            specs = [v for v in specs if v.id in wanted]
        return mission, specs
    if not (args.uri and args.vehicle):
        raise UserError("gcs link needs --mission, or --uri with one --vehicle ID[:SYSID] per "
                        "vehicle")
    vehicles = []
    for item in args.vehicle:
        vid, _, sysid = item.partition(":")
        entry: dict[str, Any] = {"id": vid, "link": args.uri}
        if sysid:
            if not sysid.isdigit():
                raise UserError(f"--vehicle {item}: system id must be an integer")
            entry["system_id"] = int(sysid)
        vehicles.append(entry)
    doc: dict[str, Any] = {"name": args.mission_name, "vehicles": vehicles}
    if args.v_max is not None:
        doc["gains"] = {"v_max": args.v_max}
    if args.arena:
        lo, hi = _corners(args.arena)
        doc["arena"] = {"origin": lo, "size": [b - a for a, b in zip(lo, hi, strict=True)]}
        doc["goals"] = {"points": [[(a + b) / 2 for a, b in zip(lo, hi, strict=True)]]}
    else:
        doc["goals"] = {"points": [[1.0, 1.0, 1.0]]}
    try:
        mission = parse_mission(doc, "--uri/--vehicle/--arena/--v-max")
    except MissionError as exc:
        raise UserError(str(exc)) from None
    return mission, mission.vehicle_list()


def _corners(text: str) -> tuple[list[float], list[float]]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or not all(math.isfinite(x) for x in v) or not all(
            v[i] < v[i + 3] for i in range(3)):
        raise UserError(f"--arena {text}: expected X0,Y0,Z0,X1,Y1,Z1 in m with X0<X1, Y0<Y1, "
                        "Z0<Z1")
    return v[:3], v[3:]


TRIM_STREAMS_FROM = 50  # vehicles in one gcs link from which unread streams are stopped


def link(args: argparse.Namespace) -> int:
    """Serve the vehicles' links on the bus until Ctrl-C (then :attr:`ExitCode.OK`)."""
    quiet_logging(args.verbose)
    mission, specs = _targets(args)
    keys = key_space(args, mission.name)
    try:  # the anchor is the whole mission's, so that every gcs link process agrees on it
        world = world_frame(mission, served=[v.id for v in specs])
    except ValueError as exc:
        raise UserError(f"gcs link: {exc}") from None

    async def serve() -> None:
        bus = session_options(args)
        if bus.connect:  # zenoh waits for the endpoint: say what this process is waiting for
            print(f"gcs link: connecting to the bus at {', '.join(bus.connect)} ...", flush=True)
        session = await open_session_async(bus)
        try:
            sub = mission.model_copy(update={"vehicles": specs})
            mav: dict[str, object] = {}
            if getattr(args, "position_hz", None):
                mav["position_rate_hz"] = args.position_hz
            if len(specs) >= TRIM_STREAMS_FROM:
                # A large shard shares its radios: the streams nobody reads (ATTITUDE,
                # GPS_RAW_INT; GLOBAL_POSITION_INT but for 1 Hz) are half of its traffic.
                mav["trim_streams"] = True
            async with open_links(sub, force_sim=args.sim, world=world,
                                  link_options={"mavlink": mav} if mav else None
                                  ) as (handles, links):
                guard = link_guard(mission, room=bool(args.mission or args.arena))
                bridge = LinkBridge(session, links, keys, name=args.name, guard=guard)
                await bridge.start()
                env = guard.envelope.describe() if guard.envelope else "none"
                print(f"gcs link: serving {', '.join(handles)} on {keys.prefix} (envelope: "
                      f"{env}); Ctrl-C stops", flush=True)
                settle_heap()
                try:
                    await asyncio.Event().wait()
                finally:
                    await bridge.close()
        finally:
            session.close()

    try:
        asyncio.run(until_signal(serve))
    except asyncio.CancelledError:
        return ExitCode.OK
    except (OSError, LinkConfigError, BusConfigError) as exc:
        raise UserError(f"cannot open a link or the bus: {exc}") from None
    return ExitCode.OK
