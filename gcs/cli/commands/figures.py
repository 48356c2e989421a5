"""``gcs report``: the paper's figures from a flight log."""

from __future__ import annotations

import argparse
import sys

from gcs.cli.common import ExitCode, UserError
from gcs.cli.figures import ReportError, make_report
from gcs.flight.steplog import LogError, read_log

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Write the PNG figures of ``args.log`` into ``args.out`` and print their paths.

    A log whose last line was cut short (a run stopped mid-write) is drawn from the lines
    before it, with a note on stderr saying how many lines were skipped.
    """
    try:
        log = read_log(args.log)
        if log.skipped_lines:
            n = len(log.skipped_lines)
            where = ", ".join(map(str, log.skipped_lines[:5])) + (" ..." if n > 5 else "")
            print(f"gcs: {args.log}: skipped {n} unreadable line{'s' if n > 1 else ''} "
                  f"(line {where}: cut short?); drawing the {len(log.steps)} steps read",
                  file=sys.stderr)
        paths = make_report(args.log, args.out, log=log)
    except (LogError, ReportError) as exc:
        raise UserError(str(exc)) from None
    for p in paths:
        print(f"wrote {p}")
    return ExitCode.OK
