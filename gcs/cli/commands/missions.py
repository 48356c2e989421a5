"""The mission file a subcommand names, read with a one-line error."""

from __future__ import annotations

from pathlib import Path

from gcs.cli.common import UserError
from gcs.mission import Mission, MissionError, load_mission

__all__ = ["load_mission_file"]


def load_mission_file(path: str | Path) -> Mission:
    """Read and validate the mission at ``path``; raises :class:`UserError` (one line) if it is
    missing, unreadable or invalid."""
    try:
        return load_mission(path)
    except MissionError as exc:
        raise UserError(str(exc)) from None
