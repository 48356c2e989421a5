"""The mission file a subcommand names, read with a one-line error."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl, quote, urlencode, urlsplit, urlunsplit

from gcs.cli.common import UserError
from gcs.mission import Mission, MissionError, VehicleGrid, load_mission

__all__ = ["keys_beside", "load_mission_file"]


def load_mission_file(path: str | Path) -> Mission:
    """Read and validate the mission at ``path``; raises :class:`UserError` (one line) if it is
    missing, unreadable or invalid. Relative key files of its link URIs are taken relative to
    the mission file (:func:`keys_beside`)."""
    try:
        mission = load_mission(path)
    except MissionError as exc:
        raise UserError(str(exc)) from None
    return keys_beside(mission, Path(path).parent)


def _uri_beside(uri: str, folder: Path) -> str:
    parts = urlsplit(uri)
    if "signing=" not in parts.query:
        return uri
    pairs = []
    for name, value in parse_qsl(parts.query, keep_blank_values=True):
        if name == "signing" and value:
            key = Path(value).expanduser()
            value = str(key if key.is_absolute() else (folder / key).absolute())
        pairs.append((name, value))
    return urlunsplit(parts._replace(query=urlencode(pairs, quote_via=quote, safe="/~")))


def keys_beside(mission: Mission, folder: Path) -> Mission:
    """``mission`` with every link URI's relative ``?signing=KEYFILE`` made relative to
    ``folder`` (the mission file's), as absolute paths: a mission and its key travel together,
    whatever folder the command runs in. ``~`` is expanded; nothing is read here."""
    v = mission.vehicles
    if isinstance(v, VehicleGrid):
        link = _uri_beside(v.link, folder)
        return mission if link == v.link else mission.model_copy(
            update={"vehicles": v.model_copy(update={"link": link})})
    specs = [s.model_copy(update={"link": _uri_beside(s.link, folder)}) for s in v]
    if all(a.link == b.link for a, b in zip(specs, v, strict=True)):
        return mission
    return mission.model_copy(update={"vehicles": specs})
