"""``gcs report``: the paper's figures from a flight log."""

from __future__ import annotations

import argparse

from gcs.cli.common import ExitCode, UserError
from gcs.cli.report import make_report
from gcs.flight.steplog import LogError

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Write the PNG figures of ``args.log`` into ``args.out`` and print their paths."""
    try:
        paths = make_report(args.log, args.out)
    except (LogError, ValueError) as exc:
        raise UserError(str(exc)) from None
    for p in paths:
        print(f"wrote {p}")
    return ExitCode.OK
