"""``gcs simulate``: fly a mission in fast time, with a progress bar and the summary table; or a
batch of missions (``--batch N`` random feasible ones, ``--batch DIR`` a folder's), with a
progress bar, the batch table and the worst cases written back as mission files."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

from gcs.app.batch import (
    BatchJob,
    BatchRow,
    GenerationError,
    GeneratorOptions,
    batch_record,
    folder_jobs,
    generate_batch,
    pick_worst,
    run_batch,
    write_worst,
)
from gcs.app.batch.folder import FolderError
from gcs.app.batch.generator import Template, load_template
from gcs.app.batch.progress import BatchProgress
from gcs.app.batch.table import print_report
from gcs.app.fastsim import SimOptions, SimulationInterrupted, simulate
from gcs.cli.commands.missions import load_mission_file
from gcs.cli.common import ExitCode, UserError, mission_exit
from gcs.cli.display import SimProgress, print_summary
from gcs.mission import MissionError, MissionSummary

__all__ = ["run", "write_summary"]

DEFAULT_WORST_DIR = "batch-worst"
# Options that only a batch reads, and those that only a random batch reads (attribute, flag).
_BATCH_ONLY = (("jobs", "--jobs"), ("out", "--out"))
_RANDOM_ONLY = (("seed", "--seed"), ("vehicles", "--vehicles"),
                ("vehicles_min", "--vehicles-min"), ("vehicles_max", "--vehicles-max"),
                ("template", "--template"))


def write_summary(path: str | None, summary: MissionSummary) -> None:
    """Write ``summary`` as indented JSON to ``path`` (its folder created), if a path is given."""
    if path:
        _write_json(path, summary.as_dict())


def _write_json(path: str, record: dict[str, Any]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    """Exit :attr:`ExitCode.OK` if the mission (every mission of a batch) completed safely,
    :attr:`ExitCode.UNSAFE` if one broke a safety distance, :attr:`ExitCode.INCOMPLETE` if one
    did not complete (or, in a batch, raised)."""
    if getattr(args, "batch", None) is not None:
        return _run_batch(args)
    given = [flag for attr, flag in _BATCH_ONLY + _RANDOM_ONLY
             if getattr(args, attr, None) is not None]
    if given:
        raise UserError(f"{given[0]} is an option of --batch, not of --mission")
    mission = load_mission_file(args.mission)
    interrupted = False
    with SimProgress(enabled=not args.quiet, goals=len(mission.goals.points)) as progress:
        try:
            result = simulate(mission, SimOptions(
                dynamics_hz=args.dynamics_hz,
                log_path=Path(args.log) if args.log else None,
                freeze_allocation=args.freeze_allocation,
                progress=progress.update,
            ))
        except SimulationInterrupted as stop:  # Ctrl-C: the swarm was landed first
            result, interrupted = stop.result, True
    s = result.summary
    write_summary(args.summary, s)
    if not args.quiet:
        print_summary(s)
    if interrupted:
        print("gcs: interrupted; every vehicle was landed"
              + (f"; summary in {args.summary}" if args.summary else ""), file=sys.stderr)
        return ExitCode.INTERRUPTED
    return mission_exit(s.completed, s.safe, s.outcome)


def _vehicle_range(args: argparse.Namespace) -> tuple[int, int]:
    """``--vehicles A-B`` (or ``N``), or ``--vehicles-min``/``--vehicles-max``; default 3-50."""
    defaults = GeneratorOptions()
    if args.vehicles is not None:
        if args.vehicles_min is not None or args.vehicles_max is not None:
            raise UserError("give --vehicles A-B or --vehicles-min/--vehicles-max, not both")
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", args.vehicles)
        if m is None:
            raise UserError(f"--vehicles: expected a count or a range such as 3-50, got "
                            f"{args.vehicles!r}")
        lo = int(m.group(1))
        return lo, int(m.group(2)) if m.group(2) else lo
    lo = defaults.vehicles_min if args.vehicles_min is None else args.vehicles_min
    hi = defaults.vehicles_max if args.vehicles_max is None else args.vehicles_max
    return lo, hi


def _random_jobs(args: argparse.Namespace, count: int) -> tuple[list[BatchJob], dict[str, Any]]:
    seed = 0 if args.seed is None else args.seed
    lo, hi = _vehicle_range(args)
    template: Template | None = None
    if args.template is not None:
        try:
            template = load_template(args.template)
        except MissionError as exc:
            raise UserError(f"--template: {exc}") from None
    try:
        options = GeneratorOptions(vehicles_min=lo, vehicles_max=hi, template=template)
        jobs, refused = generate_batch(count, seed, options)
    except GenerationError as exc:
        raise UserError(str(exc)) from None
    if not args.quiet:
        again = f" ({refused} refused by the mission checks and drawn again)" if refused else ""
        print(f"gcs: {count} random missions, seed {seed}, {lo}-{hi} vehicles{again}",
              file=sys.stderr)
    meta = {"kind": "random", "count": count, "seed": seed, "vehicles": [lo, hi],
            "template": args.template, "refused_draws": refused}
    return jobs, meta


def _folder_jobs(args: argparse.Namespace) -> tuple[list[BatchJob], list[BatchRow],
                                                    dict[str, Any]]:
    given = [flag for attr, flag in _RANDOM_ONLY if getattr(args, attr) is not None]
    if given:
        raise UserError(f"{given[0]} is an option of a random batch (--batch N), not of a "
                        "folder of missions")
    try:
        jobs, broken = folder_jobs(args.batch)
    except FolderError as exc:
        raise UserError(str(exc)) from None
    meta = {"kind": "folder", "folder": args.batch, "count": len(jobs) + len(broken),
            "not_loaded": len(broken)}
    return jobs, broken, meta


def _run_batch(args: argparse.Namespace) -> int:
    if args.log is not None:
        raise UserError("--log is an option of --mission, not of --batch (replay one of the "
                        "worst cases with --mission to log it)")
    jobs_n = (os.cpu_count() or 1) if args.jobs is None else args.jobs
    if jobs_n < 1:
        raise UserError(f"--jobs: expected at least 1 worker process, got {jobs_n}")
    if args.worst < 0:
        raise UserError(f"--worst: expected 0 or more, got {args.worst}")
    broken: list[BatchRow] = []
    if re.fullmatch(r"\d+", args.batch):
        jobs, meta = _random_jobs(args, int(args.batch))
    else:
        jobs, broken, meta = _folder_jobs(args)
    options = SimOptions(dynamics_hz=args.dynamics_hz, freeze_allocation=args.freeze_allocation)
    wall0 = time.perf_counter()
    with BatchProgress(enabled=not args.quiet, total=len(jobs) + len(broken)) as progress:
        for row in broken:
            progress.row(row)
        flown = run_batch(jobs, jobs_n, options, on_row=progress.row)
    wall = time.perf_counter() - wall0
    rows = sorted(flown + broken, key=lambda r: r.job.index)
    out_dir = Path(args.out if args.out is not None else DEFAULT_WORST_DIR)
    written = write_worst(pick_worst(rows, args.worst), out_dir) if args.worst else []
    meta.update({"jobs": jobs_n, "dynamics_hz": args.dynamics_hz,
                 "freeze_allocation": args.freeze_allocation, "wall_clock_s": round(wall, 2),
                 "worst_files": [str(p) for p in written]})
    if args.summary:
        _write_json(args.summary, batch_record(rows, meta))
    if not args.quiet:
        print_report(rows, title=f"gcs simulate --batch {args.batch}: {len(rows)} missions "
                                 f"in {wall:.1f} s on {jobs_n} worker(s)")
        for p in written:
            print(f"wrote {p}")
    return mission_exit(all(r.completed for r in rows), all(r.safe for r in rows))
