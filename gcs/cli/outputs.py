"""The files and folders a command will write, checked before it starts.

A run that flies for minutes must not end in a traceback because its ``--summary`` cannot be
written. :func:`prepare_outputs` looks at the output options of the command being run, creates
their missing parent folders (as ``mkdir -p`` would: asking for ``--log runs/today/log.jsonl``
means wanting ``runs/today``) and refuses, with one line naming the path, an output that is a
folder where a file is wanted, that sits under a file, or whose folder cannot be written.

Standard library only (the parser's module imports this one).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from gcs.cli.common import UserError

__all__ = ["OUTPUTS", "check_file", "check_folder", "prepare_outputs"]

# subcommand -> (namespace attribute, option, "file" or "folder") of what it writes. gcs report
# checks its own --out (gcs.cli.commands.figures); gcs formation its --plot.
OUTPUTS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "simulate": (("summary", "--summary", "file"), ("log", "--log", "file"),
                 ("out", "--out", "folder")),
    "start": (("summary", "--summary", "file"), ("log", "--log", "file"),
              ("tlog", "--tlog", "file")),
    "sim": (("trace", "--trace", "file"),),
}


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_folder(path: Path, option: str, given: Path | None = None) -> None:
    """Create ``path`` (and its parents) unless it exists; UserError naming it (or ``given``,
    the file in it that the option names) if it cannot be a writable folder."""
    named = f"{option} {given or path}"
    its = "its folder " if given is not None else ""
    if path.exists() and not path.is_dir():
        raise UserError(f"{named}: {its}{path} is a file, not a folder; choose another path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{named}: cannot create {its or 'the folder '}{path} ({_why(exc)}); "
                        "choose another path") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{named}: {its or 'the folder '}{path} is not writable; choose "
                        "another path")


def check_file(path: Path, option: str) -> None:
    """Create the folder of ``path`` unless it exists; UserError naming the path if the file
    cannot be written there (nothing is written to the file itself)."""
    if path.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file name, e.g. "
                        f"{path / ('out' + _suffix(option))}")
    check_folder(path.parent, option, given=path)
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{option} {path}: the file is not writable; choose another path")


def _suffix(option: str) -> str:
    return {"--summary": ".json", "--log": ".jsonl", "--tlog": ".tlog",
            "--trace": ".csv"}.get(option, "")


def prepare_outputs(args: argparse.Namespace) -> None:
    """Check (and create the folders of) every output of the command ``args`` runs."""
    command = getattr(args, "command", "")
    for dest, option, kind in OUTPUTS.get(command, ()):
        value = getattr(args, dest, None)
        if not value:
            continue
        batch = bool(getattr(args, "batch", None))
        if command == "simulate" and ((dest == "out" and not batch) or (dest == "log" and batch)):
            continue  # --out is --batch's, --log --mission's: the command says so itself
        if kind == "folder":
            check_folder(Path(value), option)
        else:
            check_file(Path(value), option)
