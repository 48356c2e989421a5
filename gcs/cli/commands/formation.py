"""``gcs formation``: print a formation's slots, or plot them."""

from __future__ import annotations

import argparse
import math

from gcs.cli.common import ExitCode, UserError
from gcs.formation.shapes import formation

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Print slot index and x, y, z (m, formation frame) per line, or write ``--plot`` PNG."""
    try:
        slots = formation(args.shape, args.n, math.radians(args.alpha), args.spacing)
    except ValueError as exc:  # shape, N or d the parser cannot check
        raise UserError(str(exc)) from None
    if args.plot:
        # Imported for --plot only: printing the slots must not pay for matplotlib (~0.5 s).
        from gcs.cli.report import plot_formation

        plot_formation(slots, args.plot, f"{args.shape}, N = {args.n}, "
                                         f"alpha = {args.alpha:g} deg, d = {args.spacing:g} m")
        print(f"wrote {args.plot}")
    else:
        for k, (x, y, z) in enumerate(slots):
            print(f"{k:3d} {x:8.3f} {y:8.3f} {z:8.3f}")
    return ExitCode.OK
