"""``gcs start``: the ground control service, end to end.

1. Simulated vehicles the mission names (``sim://``, or every vehicle with ``--sim``) are started
   in this process (:mod:`gcs.app.simhost`) and reached through the real links over loopback UDP,
   exactly like hardware: no shortcut around the link.
2. One link per distinct URI (several vehicles may share a port), from the link registry.
3. The links are put on the zenoh bus (:class:`gcs.bus.link_bridge.LinkBridge`) and the
   supervisor flies bus handles (:class:`gcs.bus.remote.BusFleet`): in one process on an
   in-process zenoh session by default, across processes and hosts with ``--connect`` /
   ``--zenoh-config``. With ``--planner-only`` the links live in other processes (``gcs link``).
4. The supervisor flies the mission; the live display, the ``--log`` step log, the ``.tlog`` and
   the ``--summary`` JSON are written as it goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time
from collections import defaultdict
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from gcs.app.guarding import link_guard
from gcs.app.placement import with_world, world_frame
from gcs.app.simhost import SimHost
from gcs.app.simhost import link_options as options_for
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.mission_info import MissionInfo
from gcs.bus.planner_side import MessageSubscriber, PlannerBus
from gcs.bus.schema import BusEvent, EventKind, Goal
from gcs.bus.session import EndpointInUse, SessionOptions, open_session_async
from gcs.bus.tuning import settle_heap
from gcs.flight.requests import OperatorRequests
from gcs.flight.steplog import StepLogWriter, mission_header
from gcs.flight.supervisor import FlightRules, Supervisor
from gcs.mission import Mission, VehicleSpec
from gcs.mission.status import (
    LARGE_SWARM_STATUS_N,
    LARGE_SWARM_STATUS_PERIOD_S,
    MissionEvent,
    MissionStatus,
    MissionSummary,
)
from gcs.web.embed import WebOptions, serve_live
from links.base import Link, VehicleHandle
from links.clock import LoopClock
from links.mavlink.tlog import TlogWriter
from links.mavlink.worldframe import WorldFrame
from links.registry import LinkTarget, default_registry

__all__ = ["LinkConfigError", "ServiceOptions", "SummaryError", "open_bus", "open_links",
           "run_service"]

log = logging.getLogger(__name__)


class LinkConfigError(ValueError):
    """A vehicle's link cannot be opened as configured (bad URI, option or scheme)."""


@dataclass(frozen=True)
class ServiceOptions:
    sim: bool = False  # fly every vehicle on simulated vehicles, whatever its link says
    summary_path: Path | None = None
    log_path: Path | None = None
    tlog_path: Path | None = None
    bus: SessionOptions | None = None  # None: the embedded default
    prefix: str | None = None  # bus key prefix (default swarm/<mission name>)
    planner_only: bool = False  # links run elsewhere (gcs link); plan over the bus only
    link_options: dict[str, Any] = field(default_factory=dict)
    on_status: Callable[[MissionStatus], None] | None = None
    on_event: Callable[[MissionEvent, str | None, str], None] | None = None
    # The supervisor, once built: the live display reads its vehicle handles; tests reach it.
    on_supervisor: Callable[[Supervisor], None] | None = None
    on_simhost: Callable[[SimHost], None] | None = None  # tests: reach the simulated vehicles
    # The run's summary, also when Ctrl-C interrupted it (run_service then raises
    # CancelledError, after everyone was told to land and the summary was written).
    on_summary: Callable[[MissionSummary], None] | None = None
    # The bus's listen endpoints are a default nobody asked for (`gcs start` with no bus option):
    # if one is taken, fly with the bus inside the process and say so through on_notice.
    listen_optional: bool = False
    on_notice: Callable[[str], None] | None = None  # one line for the operator
    web: WebOptions | None = None  # serve the web view (gcs.web) while flying; None: no page


# Link events the live display shows as they happen (the supervisor reports the rest itself).
SHOWN_LINK_EVENTS = frozenset({EventKind.STATUSTEXT, EventKind.AUTOPILOT_CHANGED,
                               EventKind.ORIGIN_CONFLICT, EventKind.VEHICLE_PLACED})


def is_simulated(spec: VehicleSpec, force_sim: bool) -> bool:
    return force_sim or spec.link.startswith("sim://")


@contextlib.asynccontextmanager
async def open_links(
    mission: Mission,
    *,
    force_sim: bool = False,
    tlog: TlogWriter | None = None,
    link_options: dict[str, Any] | None = None,
    on_simhost: Callable[[SimHost], None] | None = None,
    world: WorldFrame | None = None,
) -> AsyncIterator[tuple[dict[str, VehicleHandle], list[Link]]]:
    """Start the mission's simulated vehicles (if any), open and start one link per URI, and
    yield ``(handles by vehicle id, links)``; everything is closed on exit.

    ``link_options``: per protocol overrides, ``{"mavlink": {...}, "crazyflie": {...}}``.
    ``world``: the world frame every MAVLink link shares (:mod:`gcs.app.placement`); default:
    one built from ``mission`` (``gcs link`` builds it from the whole mission, not its slice).
    """
    vehicles = mission.vehicle_list()
    registry = default_registry()
    if world is None:
        try:
            world = world_frame(mission)
        except ValueError as exc:
            raise LinkConfigError(str(exc)) from None
    link_options = with_world(link_options, world)
    async with contextlib.AsyncExitStack() as stack:
        links: list[Link] = []
        sim = [v for v in vehicles if is_simulated(v, force_sim)]
        if sim:
            try:
                host = await stack.enter_async_context(SimHost(mission, sim, tlog=tlog,
                                                               link_options=link_options))
            except ValueError as exc:  # e.g. a signing key file that cannot be used
                raise LinkConfigError(f"simulated vehicles: {exc}") from None
            links.extend(host.links)
            if on_simhost:
                on_simhost(host)
        by_uri: dict[str, list[LinkTarget]] = defaultdict(list)
        for v in vehicles:
            if not is_simulated(v, force_sim):
                by_uri[v.link].append(LinkTarget(v.id, v.system_id))
        for uri, targets in by_uri.items():
            try:
                link = registry.open(uri, targets,
                                     **options_for(uri, mission, link_options, tlog))
            except ValueError as exc:  # a bad URI or option: the user's to fix
                raise LinkConfigError(f"link {uri}: {exc}") from None
            await link.start()
            stack.push_async_callback(link.close)
            links.append(link)
        handles: dict[str, VehicleHandle] = {}
        for link in links:
            handles.update(link.vehicles())
        missing = [v.id for v in vehicles if v.id not in handles]
        if missing:
            raise RuntimeError(f"no link serves {', '.join(missing)}")
        yield {v.id: handles[v.id] for v in vehicles}, links


def status_period(mission: Mission) -> float:
    """How often the live status is published, s (0: every control step). A status is about
    60 bytes per vehicle of JSON, built and sent by the control loop; from
    ``LARGE_SWARM_STATUS_N`` vehicles it goes out at 5 Hz, which ``gcs watch`` and the web view
    (10 Hz pages) still follow, instead of costing the loop 5 % at 1000 vehicles."""
    return LARGE_SWARM_STATUS_PERIOD_S if len(mission.vehicle_list()) >= LARGE_SWARM_STATUS_N \
        else 0.0

async def open_bus(options: ServiceOptions) -> zenoh.Session:
    """The service's bus session. A taken default endpoint (``listen_optional``) is not worth
    failing the mission for: the bus then stays in the process, and ``on_notice`` says so.

    Raises:
        EndpointInUse: an endpoint that was asked for is taken.
        BusConfigError: the session cannot be opened otherwise.
    """
    bus = options.bus or SessionOptions()
    try:
        return await open_session_async(bus)
    except EndpointInUse as exc:
        if not options.listen_optional:
            raise
        line = (f"{exc}: flying with the bus inside this process, so gcs watch/status/goal/land "
                "cannot reach this mission (another port: --listen tcp/127.0.0.1:PORT)")
        if options.on_notice is not None:
            options.on_notice(line)
        else:
            log.warning("%s", line)
        return await open_session_async(dataclasses.replace(bus, listen=()))


async def run_service(mission: Mission, options: ServiceOptions) -> MissionSummary:
    """Fly ``mission`` and return its summary (also written to ``options.summary_path`` and
    given to ``options.on_summary``). Cancelled (Ctrl-C), it raises CancelledError once everyone
    was told to land, after writing the summary (``interrupted: true``) all the same.

    Raises :class:`SummaryError` if the summary cannot be written (after the flight)."""
    tlog = None
    if options.tlog_path is not None:
        options.tlog_path.parent.mkdir(parents=True, exist_ok=True)
        tlog = TlogWriter(options.tlog_path)
    writer = StepLogWriter(options.log_path, mission_header(mission)) if options.log_path else None
    keys = KeySpace(options.prefix) if options.prefix else KeySpace.for_mission(mission.name)
    ids = [v.id for v in mission.vehicle_list()]
    summary: MissionSummary | None = None
    requests = OperatorRequests(mission)

    def on_goal(goal: Goal) -> None:
        # Raises GoalRefused (a ValueError) with the reason: the bus replies it to the sender.
        requests.request_goal(goal.position, goal.source)

    try:
        async with contextlib.AsyncExitStack() as stack:
            session = await open_bus(options)
            stack.callback(session.close)
            if not options.planner_only:
                _, links = await stack.enter_async_context(
                    open_links(mission, force_sim=options.sim, tlog=tlog,
                               link_options=options.link_options,
                               on_simhost=options.on_simhost))
                bridge = LinkBridge(session, links, keys, name="embedded",
                                    guard=link_guard(mission))
                await bridge.start()
                stack.push_async_callback(bridge.close)
            info = MissionInfo.from_mission(mission, time.time())
            bus = PlannerBus(session, keys, ids, on_goal=on_goal,
                             on_land=lambda _req: requests.request_land(),
                             loss_timeout_s=mission.timeouts.vehicle_lost_s,
                             mission_info=info,
                             # a shard is behind by the link side's own stale rule (the guard's
                             # set-point age limit): 3 control periods + 0.25 s
                             shard_behind_s=3.0 / mission.control.rate_hz + 0.25)
            await bus.start()
            stack.push_async_callback(bus.close)
            if options.web is not None:  # the page: gcs.web; a taken default port is a notice
                await stack.enter_async_context(serve_live(
                    options.web, session, keys, mission_info=info,
                    loss_timeout_s=mission.timeouts.vehicle_lost_s, on_notice=options.on_notice))
            if options.on_event is not None:
                # The autopilots' own words (warnings, a changed identity, where each vehicle was
                # placed) go to the operator as they come, from whichever link process.
                forward = options.on_event
                link_events = MessageSubscriber(
                    session, keys.events, BusEvent,
                    lambda ev: forward(ev.event.value, ev.vehicle_id, ev.detail)  # type: ignore[arg-type]
                    if ev.event in SHOWN_LINK_EVENTS else None)
                await link_events.start()
                stack.push_async_callback(link_events.close)

            def on_status(st: MissionStatus) -> None:
                bus.publish_status(st)
                if options.on_status:
                    options.on_status(st)

            def on_event(event: MissionEvent, vehicle_id: str | None, detail: str) -> None:
                bus.publish_event(event, vehicle_id, detail)
                if options.on_event:
                    options.on_event(event, vehicle_id, detail)

            sup = Supervisor(mission, bus.fleet.vehicles(), LoopClock(), log_writer=writer,
                             on_status=on_status, on_event=on_event, requests=requests,
                             rules=FlightRules(judge_final_states=True,
                                               status_period_s=status_period(mission)),
                             on_connected=settle_heap)
            if options.on_supervisor:
                options.on_supervisor(sup)
            try:
                summary = await sup.run()
            except asyncio.CancelledError:
                # Ctrl-C: the supervisor told everyone to land before this; say so on file.
                summary = sup.summary()
                raise
    finally:
        if writer:
            writer.close()
        if tlog is not None:
            tlog.close()
        if summary is not None:
            try:
                _finish(options, summary)
            except SummaryError as exc:
                if not summary.interrupted:
                    raise
                log.error("%s", exc)  # the interruption is what the caller must hear of
    assert summary is not None  # sup.run() returned
    return summary


class SummaryError(OSError):
    """The ``--summary`` file cannot be written; the message names it and says why."""


def _finish(options: ServiceOptions, summary: MissionSummary) -> None:
    """Hand the summary over and write it to ``options.summary_path``; raises
    :class:`SummaryError`."""
    if options.on_summary:
        options.on_summary(summary)
    path = options.summary_path
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary.as_dict(), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise SummaryError(f"cannot write the summary {path}: {exc.strerror or exc}") from None
