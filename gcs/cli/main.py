"""The ``gcs`` command line. Each subcommand parses its options here (the live service's in
:mod:`gcs.cli.service_commands`) and calls one function of :mod:`gcs.cli.commands`.

User mistakes (a broken mission, a missing log, a bad option) end with a one-line message on
stderr and exit status 2, never a traceback; Ctrl-C ends with status 130
(:class:`gcs.cli.common.ExitCode`). A reader that goes away early (``gcs formation -n 500 |
head -1``) ends any command quietly with status 141, what a shell reports for a program that
SIGPIPE stopped (128 + 13), so ``set -o pipefail`` scripts see it as they see ``yes | head``.

Standard library only at import: each subcommand imports the module that runs it when it runs,
so ``gcs --help`` and ``gcs formation`` do not pay for the fast-time simulator, matplotlib or
the network stack.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from gcs.cli import service_commands
from gcs.cli.blas import single_threaded_blas
from gcs.cli.common import ExitCode, SubcommandParser, UserError
from gcs.cli.outputs import prepare_outputs
from gcs.cli.switching import prompt_thread_switches

__all__ = ["BROKEN_PIPE", "SHAPE_NAMES", "main", "version"]

# gcs.formation.shapes.SHAPES' names, spelled out so that the parser does not import numpy (a
# test checks that the two agree).
SHAPE_NAMES = ("arrow", "filled_arrow", "wedge", "line", "column", "grid", "circle")

# The exit status when stdout's reader went away (see the module docstring): 128 + SIGPIPE.
BROKEN_PIPE = 141


def version() -> str:
    """The installed package's version (``swarm-gcs``), or "unknown (not installed)" when run
    from a tree that was never installed."""
    # Imported on use: only --version needs it (~20 ms at start-up otherwise).
    from importlib import metadata

    try:
        return metadata.version("swarm-gcs")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


class _Version(argparse.Action):
    """``--version``: looks the version up only when asked (importlib.metadata costs ~20 ms)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(f"gcs (swarm-gcs) {version()}")
        parser.exit()


def _formation(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): numpy.
    from gcs.cli.commands import formation

    return formation.run(args)


def _simulate(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): the simulator, numpy, scipy, pydantic, rich.
    from gcs.cli.commands import fast_time

    return fast_time.run(args)


def _report(args: argparse.Namespace) -> int:
    # Imported on use (see the module docstring): matplotlib.
    from gcs.cli.commands import figures

    return figures.run(args)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs", description="Swarm formation ground control service.")
    p.add_argument("--version", action=_Version, help="print the installed version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           parser_class=SubcommandParser)

    f = sub.add_parser("formation", help="print or plot a formation shape")
    f.add_argument("--shape", default="arrow",
                   help=f"the shape: {', '.join(SHAPE_NAMES)} (default arrow)")
    f.add_argument("-n", type=int, default=7, help="number of slots, 1 or more (default 7)")
    f.add_argument("--alpha", type=float, default=90.0,
                   help="heading, degrees counter-clockwise from east (default 90: north)")
    f.add_argument("--spacing", "-d", type=float, default=0.6,
                   help="distance of the closest pair of slots, m (default 0.6)")
    f.add_argument("--plot", metavar="PNG",
                   help="write a picture instead of printing (its folder is created)")
    f.set_defaults(func=_formation)

    s = sub.add_parser(
        "simulate", help="fly a mission, or a batch of missions, in fast time (no network)",
        description="Fly one mission (--mission) or a batch (--batch) in fast time. A batch "
                    "prints a table of completed and safe rates and the low percentiles of the "
                    "safety distances, by shape, vehicle count and gains, and writes its worst "
                    "cases as mission files to replay with --mission. Exit status: 0 all "
                    "completed safely, 1 one did not complete (or raised), 3 one was unsafe.")
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument("--mission", metavar="M", help="one mission file")
    what.add_argument("--batch", metavar="N|DIR",
                      help="N random feasible missions (see --seed), or every *.yaml mission "
                           "file in the folder DIR (a name of digits only is a count: write ./50 "
                           "for a folder named 50)")
    s.add_argument("--summary", metavar="FILE.json",
                   help="the mission's summary; with --batch, the whole batch (every mission)")
    s.add_argument("--log", metavar="FILE.jsonl", help="per-step flight log (--mission only)")
    s.add_argument("--dynamics-hz", type=float, default=200.0, metavar="HZ",
                   help="rate of the vehicle model's integration steps, Hz (default 200)")
    s.add_argument("--freeze-allocation", action="store_true",
                   help="never reallocate slots (the paper's Fig. 1 baseline)")
    s.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar and no summary table (the exit status tells)")
    b = s.add_argument_group("batch (--batch)")
    b.add_argument("--jobs", "-j", type=int, metavar="J",
                   help="worker processes (default: one per CPU; 1 flies in this process)")
    b.add_argument("--out", metavar="DIR",
                   help="folder for the worst cases, worst-01.yaml ... (default: batch-worst "
                        "in the current folder; its earlier worst-*.yaml files are replaced)")
    b.add_argument("--worst", type=int, default=10, metavar="K",
                   help="write at most K worst cases (default 10; 0: none)")
    b.add_argument("--seed", type=int, metavar="S",
                   help="random missions: seed (default 0); mission i is drawn from (S, i), so "
                        "a seed gives the same missions whatever N")
    b.add_argument("--vehicles", metavar="A-B",
                   help="random missions: vehicle count range, or one count (default 3-50)")
    b.add_argument("--vehicles-min", type=int, metavar="A", help="random missions: fewest vehicles")
    b.add_argument("--vehicles-max", type=int, metavar="B", help="random missions: most vehicles")
    b.add_argument("--template", metavar="M",
                   help="random missions: reuse this mission's gains, safety, control, timeouts, "
                        "estimator and telemetry_faults sections (default: half Table 1's gains, "
                        "half missions/arrow.yaml's)")
    s.set_defaults(func=_simulate)

    r = sub.add_parser("report", help="plot the paper's figures from a --log file")
    r.add_argument("log", metavar="LOG", help="a --log FILE.jsonl of gcs simulate or gcs start")
    r.add_argument("--out", required=True, metavar="DIR", help="folder for the figures")
    r.set_defaults(func=_report)

    # Standard library only at import; `gcs mission schema|check` import the mission when run.
    from gcs.cli.commands import mission_schema

    mission_schema.register(sub, "mission")
    for name, register in service_commands.COMMANDS:
        register(sub, name)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default: the process's arguments), run the subcommand, return its exit
    status."""
    single_threaded_blas()  # before any subcommand imports numpy
    prompt_thread_switches()  # the loop beside zenoh's threads (switching.py says why)
    try:
        parser = _parser()
        args = parser.parse_args(argv)
        try:
            prepare_outputs(args)  # before the run: a long run must not fail at its end
            status = int(args.func(args))
        except UserError as exc:
            print(f"gcs: {exc}", file=sys.stderr)
            status = int(ExitCode.USER_ERROR)
        except KeyboardInterrupt:
            print("gcs: interrupted", file=sys.stderr)
            status = int(ExitCode.INTERRUPTED)
        sys.stdout.flush()  # here, not at exit: a closed pipe must end in the handler below
        return status
    except BrokenPipeError:
        _discard_stdout()
        return BROKEN_PIPE


def _discard_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush of what is still
    buffered for a reader that went away raises no second BrokenPipeError at exit (the recipe
    of the Python documentation, "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is no file descriptor (e.g. captured by a test)
        pass


if __name__ == "__main__":
    sys.exit(main())
