"""What every ``gcs`` subcommand shares: how it ends, and how its parser is built.

A mistake the user can fix (a broken mission, a missing log, a bad option) raises
:class:`UserError`; :func:`gcs.cli.main.main` prints it as the one line ``gcs: <message>`` on
stderr and exits with :attr:`ExitCode.USER_ERROR`, never with a traceback.

Standard library only (not even :mod:`typing`): the parser and ``gcs --help`` import this module,
and their start-up time is the point.
"""

from __future__ import annotations

import argparse
import enum
from collections.abc import Callable, Sequence

__all__ = ["ExitCode", "SubcommandParser", "UserError", "mission_exit"]


class UserError(Exception):
    """A mistake the user can fix; printed as one line."""


class ExitCode(enum.IntEnum):
    """The exit status of every ``gcs`` subcommand (for a mission, :func:`mission_exit`)."""

    OK = 0  # done; for a mission: every goal reached, every vehicle landed and disarmed, safely
    ABORTED = 1  # a mission aborted after take-off, or a vehicle not landed and disarmed
    INCOMPLETE = 1  # (the former name of ABORTED)
    USER_ERROR = 2  # a UserError (also what argparse exits with on a bad option)
    UNSAFE = 3  # a mission broke a safety distance (whatever else happened)
    REFUSED = 4  # a mission refused before anything took off (connect, preflight, arming)
    ON_REQUEST = 5  # an operator changed the plan: gcs land before the last goal, or live goals
    INTERRUPTED = 130  # stopped by Ctrl-C or SIGTERM before it was done (128 + SIGINT)


# MissionSummary.outcome -> exit status (gcs.mission.status.OUTCOMES lists the outcomes).
_OUTCOME_EXIT = {
    "completed": ExitCode.OK,
    "live goals": ExitCode.ON_REQUEST,
    "landed before the last goal": ExitCode.ON_REQUEST,
    "refused": ExitCode.REFUSED,
    "failed": ExitCode.ABORTED,
    "not all landed": ExitCode.ABORTED,
    "vehicles left": ExitCode.ABORTED,
    "interrupted": ExitCode.INTERRUPTED,
}


def mission_exit(completed: bool, safe: bool, outcome: str | None = None) -> ExitCode:
    """A mission's exit status: unsafe before anything else but Ctrl-C, since it matters more;
    then by its ``outcome`` (without one, as for a batch of missions: OK if ``completed``,
    else ABORTED)."""
    if outcome == "interrupted":
        return ExitCode.INTERRUPTED
    if not safe:
        return ExitCode.UNSAFE
    if outcome is None:
        return ExitCode.OK if completed else ExitCode.ABORTED
    return _OUTCOME_EXIT.get(outcome, ExitCode.ABORTED)


ArgumentAdder = Callable[[argparse.ArgumentParser], object]


class SubcommandParser(argparse.ArgumentParser):
    """A subcommand's parser that can add some of its arguments only when it is used.

    A subcommand whose options are defined by a heavy module (``gcs sim``'s, by the simulated
    vehicles) hands them over with :meth:`add_arguments_later`; ``gcs --help`` and the other
    subcommands then never import that module.
    """

    _late_arguments: ArgumentAdder | None = None

    def add_arguments_later(self, adder: ArgumentAdder) -> None:
        """Run ``adder(self)`` once, before this parser first parses or prints its usage."""
        self._late_arguments = adder

    def _complete(self) -> None:
        adder, self._late_arguments = self._late_arguments, None
        if adder is not None:
            adder(self)

    def parse_known_args(
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        self._complete()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._complete()
        return super().format_usage()

    def format_help(self) -> str:
        self._complete()
        return super().format_help()
