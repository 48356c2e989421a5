"""``gcs sim``: simulated PX4-like vehicles or ArduCopters as a process of their own."""

from __future__ import annotations

import argparse
import asyncio
from dataclasses import replace
from urllib.parse import urlsplit

from gcs.app.simhost import signing_path, sim_kind
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.common import UserError
from gcs.cli.ports import in_use_error
from gcs.mission import Mission
from gcs.mission.slices import select
from sim.mavlink.cli import SimOptions, run_sim
from sim.mavlink.portgroups import port_groups, retarget

__all__ = ["run"]


def _ardupilot_mission(mission: Mission) -> bool:
    """Whether every vehicle of ``mission`` is simulated as an ArduCopter (``sim://ardupilot``,
    ``sim: ardupilot``, or a ``tcp://`` link, SITL's: :func:`gcs.app.simhost.sim_kind`), so that
    ``gcs sim --mission`` simulates ArduCopters."""
    vehicles = mission.vehicle_list()
    try:
        return bool(vehicles) and all(sim_kind(v) == "ardupilot" for v in vehicles)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _mission_tcp_ports(mission: Mission) -> tuple[int, ...] | None:
    """Each vehicle's TCP port when every link is ``tcp://`` on this machine (the simulated
    ArduCopters then listen where the mission's links connect), else None."""
    ports = []
    for v in mission.vehicle_list():
        parts = urlsplit(v.link)
        if parts.scheme.lower() != "tcp" or parts.hostname not in ("127.0.0.1", "localhost"):
            return None
        if parts.port is None:
            return None
        ports.append(parts.port)
    return tuple(ports)


def _port_error(exc: OSError, opts: SimOptions) -> UserError:
    """The one line for a port the simulated vehicles could not open: which one, held by
    whom, and the option that moves it."""
    if opts.autopilot == "ardupilot":
        kind, hint = "tcp", ("other tcp:// ports in the mission" if opts.tcp_ports
                             else "--tcp-port (vehicle i: +10 i)")
        ports = list(opts.tcp_ports or (opts.tcp_port + 10 * i for i in range(opts.vehicles)))
    else:
        kind, hint = "udp", "--local-port (vehicle i: +i)"
        ports = [opts.local_port] if opts.shared_port else [
            opts.local_port + i for i in range(opts.vehicles)]
    error = in_use_error(exc, kind, opts.local_host, ports, "the simulated vehicles'", hint)
    return error or UserError(f"cannot open the simulated vehicles' ports on "
                              f"{opts.local_host}: {exc.strerror or exc}; check --bind")


def _shard(mission: Mission, text: str, path: str) -> Mission:
    """``mission`` with only the vehicles ``text`` names (their start positions kept)."""
    vehicles = mission.vehicle_list()
    try:
        wanted = set(select(text, [v.id for v in vehicles]))
    except ValueError as exc:
        raise UserError(f"{exc} ({path}); name that file's vehicle ids") from None
    starts = mission.start_positions()
    kept = [v.model_copy(update={"start": tuple(float(x) for x in starts[k])})
            for k, v in enumerate(vehicles) if v.id in wanted]
    return mission.model_copy(update={"vehicles": kept})


def run(args: argparse.Namespace) -> int:
    """Run the vehicles until Ctrl-C; with ``--mission``, its vehicle count, first system id
    and start positions (m, world ENU) replace the options', its ``arena.datum`` becomes the
    simulated world's geodetic origin, vehicles with an ``origin`` get their EKF origin there,
    without ``--autopilot`` a mission of ArduPilot vehicles (``sim://ardupilot``, ``tcp://``) is
    simulated as ArduCopters, and without ``--signing-key`` each vehicle gets the key its link
    URI names (``?signing=KEYFILE``), if any."""
    shard = args.vehicles if isinstance(getattr(args, "vehicles", None), str) else None
    if shard is not None and not args.mission:
        raise UserError(f"--vehicles {shard}: a slice of ids needs --mission (without it, "
                        "--vehicles is a count 1..250)")
    if shard is not None:
        args = argparse.Namespace(**{**vars(args), "vehicles": 1})
    opts = SimOptions.from_namespace(args)
    if args.mission:
        mission = load_mission_file(args.mission)
        if shard is not None:  # one shard of the mission (gcs.mission.slices)
            mission = _shard(mission, shard, args.mission)
        vehicles = mission.vehicle_list()
        starts = mission.start_positions()
        sysids = [v.system_id for v in vehicles]
        first = min(s for s in sysids if s is not None) if any(sysids) else 1
        opts = replace(opts, vehicles=len(sysids), first_system_id=first,
                       positions=tuple(tuple(map(float, p)) for p in starts))
        groups = port_groups([v.link for v in vehicles], default_host=opts.gcs_host)
        if groups is not None and args.gcs_port is not None:  # something in between
            groups = retarget(groups, opts.gcs_host, args.gcs_port)
        if groups is not None:  # udpin:// links: each vehicle sends where its link listens
            opts = replace(opts, port_groups=tuple(groups), system_ids=tuple(
                s if s is not None else first + k for k, s in enumerate(sysids)))
        keys = tuple(signing_path(v.link) for v in vehicles)
        if not opts.signing_keys and any(keys):
            opts = replace(opts, signing_keys=keys)
        datum = mission.arena.datum
        if datum is not None and opts.datum is None:
            opts = replace(opts, datum=(datum.lat, datum.lon, datum.alt))
        if any(v.origin is not None for v in vehicles):
            opts = replace(opts, origins=tuple(
                tuple(map(float, v.origin if v.origin is not None else starts[k]))
                for k, v in enumerate(vehicles)))
        if getattr(args, "autopilot", None) is None and _ardupilot_mission(mission):
            opts = replace(opts, autopilot="ardupilot", port_groups=None, system_ids=None)
        if opts.autopilot == "ardupilot":
            opts = replace(opts, tcp_ports=_mission_tcp_ports(mission), port_groups=None,
                           system_ids=None)
    try:
        return asyncio.run(run_sim(opts))
    except OSError as exc:
        raise _port_error(exc, opts) from None
    except (KeyError, ValueError) as exc:  # the simulator's constructor: its options
        raise UserError(str(exc).strip("'\"")) from None
