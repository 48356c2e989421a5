"""``gcs formation``: print a formation's slots, or plot them."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from gcs.cli.common import ExitCode, UserError
from gcs.formation.shapes import formation

__all__ = ["HEADER", "run"]

# The printed table's first line: '#' so that numpy.loadtxt and gnuplot skip it.
HEADER = "# slot      x_m      y_m      z_m   (world ENU axes, origin at the formation's centre)"


def _check(args: argparse.Namespace) -> None:
    """The options the parser cannot check (its types only): N >= 1, d > 0, alpha finite."""
    if args.n < 1:
        raise UserError(f"-n {args.n}: a formation needs at least 1 slot; give -n 1 or more")
    if not (math.isfinite(args.spacing) and args.spacing > 0):
        raise UserError(f"--spacing {args.spacing:g}: the closest pair's distance must be a "
                        "positive number of metres, e.g. --spacing 0.6")
    if not math.isfinite(args.alpha):
        raise UserError(f"--alpha {args.alpha:g}: the heading must be a finite number of "
                        "degrees from east, e.g. --alpha 90")


def _plot(slots: object, args: argparse.Namespace) -> None:
    """Write ``--plot``, creating its folder if it is missing."""
    path = Path(args.plot)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--plot {path}: cannot create the folder {path.parent} "
                        f"({exc.strerror or exc}); choose another path") from None
    # Imported for --plot only: printing the slots must not pay for matplotlib (~0.5 s).
    from gcs.cli.report import plot_formation

    try:
        plot_formation(slots, path, f"{args.shape}, N = {args.n}, "  # type: ignore[arg-type]
                                    f"alpha = {args.alpha:g} deg, d = {args.spacing:g} m",
                       heading_rad=math.radians(args.alpha))
    except (OSError, ValueError) as exc:  # unwritable, or an extension matplotlib cannot write
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise UserError(f"--plot {path}: cannot write it ({detail}); choose another path, "
                        "e.g. --plot arrow.png") from None
    print(f"wrote {path}")


def run(args: argparse.Namespace) -> int:
    """Print a header, then slot index and x, y, z (m, world ENU axes, centred on the
    formation's centre) per line, or write the ``--plot`` PNG."""
    _check(args)
    try:
        slots = formation(args.shape, args.n, math.radians(args.alpha), args.spacing)
    except ValueError as exc:  # shape, N or d the parser cannot check
        raise UserError(str(exc)) from None
    if args.plot:
        _plot(slots, args)
        return ExitCode.OK
    lines = [HEADER]
    for k, (x, y, z) in enumerate(slots):
        # + 0.0 turns a -0.0 (after rounding) into 0.0: no "-0.000" in the table.
        x, y, z = (round(float(c), 3) + 0.0 for c in (x, y, z))
        lines.append(f"{k:6d} {x:8.3f} {y:8.3f} {z:8.3f}")
    print("\n".join(lines))
    return ExitCode.OK
