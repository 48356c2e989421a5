"""``gcs sim``: simulated PX4-like vehicles as a process of their own."""

from __future__ import annotations

import argparse
import asyncio
from dataclasses import replace

from gcs.app.simhost import signing_path
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.common import UserError
from sim.mavlink.cli import SimOptions, run_sim

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Run the vehicles until Ctrl-C; with ``--mission``, its vehicle count, first system id
    and start positions (m, world ENU) replace the options', and without ``--signing-key`` each
    vehicle gets the key its link URI names (``?signing=KEYFILE``), if any."""
    opts = SimOptions.from_namespace(args)
    if args.mission:
        mission = load_mission_file(args.mission)
        sysids = [v.system_id for v in mission.vehicle_list()]
        first = min(s for s in sysids if s is not None) if any(sysids) else 1
        opts = replace(opts, vehicles=len(sysids), first_system_id=first,
                       positions=tuple(tuple(map(float, p)) for p in mission.start_positions()))
        keys = tuple(signing_path(v.link) for v in mission.vehicle_list())
        if not opts.signing_keys and any(keys):
            opts = replace(opts, signing_keys=keys)
    try:
        return asyncio.run(run_sim(opts))
    except OSError as exc:
        raise UserError(f"cannot open the simulated vehicles' UDP ports: {exc}") from None
    except ValueError as exc:  # raised by the simulator's constructor: its options
        raise UserError(str(exc)) from None
