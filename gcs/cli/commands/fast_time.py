"""``gcs simulate``: fly a mission in fast time, with a progress bar and the summary table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs.app.fastsim import SimOptions, simulate
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.common import ExitCode
from gcs.cli.display import SimProgress, print_summary
from gcs.mission import MissionSummary

__all__ = ["run", "write_summary"]


def write_summary(path: str | None, summary: MissionSummary) -> None:
    """Write ``summary`` as indented JSON to ``path`` (its folder created), if a path is given."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(summary.as_dict(), indent=2) + "\n", encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    """Exit :attr:`ExitCode.OK` if the mission completed, :attr:`ExitCode.INCOMPLETE` if not."""
    mission = load_mission_file(args.mission)
    with SimProgress(enabled=not args.quiet, goals=len(mission.goals.points)) as progress:
        result = simulate(mission, SimOptions(
            dynamics_hz=args.dynamics_hz,
            log_path=Path(args.log) if args.log else None,
            freeze_allocation=args.freeze_allocation,
            progress=progress.update,
        ))
    s = result.summary
    write_summary(args.summary, s)
    if not args.quiet:
        print_summary(s)
    return ExitCode.OK if s.completed else ExitCode.INCOMPLETE
