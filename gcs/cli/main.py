"""The ``gcs`` command line. Each subcommand parses its options here and calls one function.

User mistakes (a broken mission, a missing log, a bad option) end with a one-line message on
stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main"]


class UserError(Exception):
    """A mistake the user can fix; printed as one line."""


def _cmd_formation(args: argparse.Namespace) -> int:
    import math

    from gcs.formation.shapes import formation

    try:
        slots = formation(args.shape, args.n, math.radians(args.alpha), args.spacing)
    except ValueError as exc:  # shape, N or d the parser cannot check
        raise UserError(str(exc)) from None
    if args.plot:
        from gcs.cli.report import plot_formation

        plot_formation(slots, args.plot, f"{args.shape}, N = {args.n}, "
                                         f"alpha = {args.alpha:g} deg, d = {args.spacing:g} m")
        print(f"wrote {args.plot}")
    else:
        for k, (x, y, z) in enumerate(slots):
            print(f"{k:3d} {x:8.3f} {y:8.3f} {z:8.3f}")
    return 0


def _load(path: str):  # -> Mission
    from gcs.mission.model import MissionError, load_mission

    try:
        return load_mission(path)
    except MissionError as exc:
        raise UserError(str(exc)) from None


def _write_summary(path: str | None, summary: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from gcs.app.fastsim import SimOptions, simulate
    from gcs.cli.display import SimProgress

    mission = _load(args.mission)
    with SimProgress(enabled=not args.quiet, goals=len(mission.goals.points)) as progress:
        result = simulate(mission, SimOptions(
            dynamics_hz=args.dynamics_hz,
            log_path=Path(args.log) if args.log else None,
            freeze_allocation=args.freeze_allocation,
            progress=progress.update,
        ))
    s = result.summary
    _write_summary(args.summary, s)
    if not args.quiet:
        from gcs.cli.display import print_summary

        print_summary(s)
    return 0 if s["completed"] else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from gcs.cli.report import make_report
    from gcs.flight.steplog import LogError

    try:
        paths = make_report(args.log, args.out)
    except (LogError, ValueError) as exc:
        raise UserError(str(exc)) from None
    for p in paths:
        print(f"wrote {p}")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs", description="Swarm formation ground control service.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    f = sub.add_parser("formation", help="print or plot a formation shape")
    f.add_argument("--shape", default="arrow")
    f.add_argument("-n", type=int, default=7, help="number of slots")
    f.add_argument("--alpha", type=float, default=90.0, help="heading, degrees from east")
    f.add_argument("--spacing", "-d", type=float, default=0.6, help="closest pair, m")
    f.add_argument("--plot", metavar="PNG", help="write a picture instead of printing")
    f.set_defaults(func=_cmd_formation)

    s = sub.add_parser("simulate", help="fly a mission in fast time (no network)")
    s.add_argument("--mission", required=True)
    s.add_argument("--summary", metavar="FILE.json")
    s.add_argument("--log", metavar="FILE.jsonl")
    s.add_argument("--dynamics-hz", type=float, default=200.0)
    s.add_argument("--freeze-allocation", action="store_true",
                   help="never reallocate slots (the paper's Fig. 1 baseline)")
    s.add_argument("--quiet", "-q", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("report", help="plot the paper's figures from a --log file")
    r.add_argument("log")
    r.add_argument("--out", required=True, metavar="DIR")
    r.set_defaults(func=_cmd_report)

    for name, register in _extensions():
        register(sub, name)
    return p


def _extensions() -> list[tuple[str, Callable]]:
    """Subcommands that live with the service, the simulated vehicles and the bus."""
    from gcs.cli import service_commands as cli_service

    return cli_service.COMMANDS


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UserError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
