"""Mission files read at the edge: YAML parsed once into a :class:`~gcs.mission.model.Mission`.

A broken file is answered by :class:`MissionError` whose message is one line naming the file, the
field and what was expected (``missions/x.yaml: goals.points.1: expected 3 numbers [x, y, z] in
metres, got [1, 2]``). Nothing past :func:`load_mission` sees a raw dict.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from gcs.mission.model import Mission

__all__ = ["MissionError", "load_mission", "parse_mission"]


class MissionError(Exception):
    """A mission file that cannot be flown; ``str()`` is the one-line message for the user."""


def _describe(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# What each pydantic error type expected, in the mission's words.
_EXPECT = {
    "float_parsing": "expected a number",
    "float_type": "expected a number",
    "finite_number": "expected a finite number",
    "int_parsing": "expected an integer",
    "int_type": "expected an integer",
    "int_from_float": "expected an integer",
    "bool_parsing": "expected true or false",
    "bool_type": "expected true or false",
    "missing": "required field is missing",
    "extra_forbidden": "unknown field (check the spelling)",
    "unexpected_keyword_argument": "unknown field (check the spelling)",
    "tuple_type": "expected a list",
    "list_type": "expected a list",
    "string_type": "expected a string",
    "too_short": "expected more items",
    "too_long": "expected fewer items",
    "model_type": "expected a mapping of fields",
    "model_attributes_type": "expected a mapping of fields",
    "dataclass_type": "expected a mapping of fields",
    "union_tag_invalid": "expected type: sphere, box or cylinder",
    "union_tag_not_found": "expected a 'type' field: sphere, box or cylinder",
}


def _location(e: ErrorDetails) -> str:
    """The field's dotted path in the file (``goals.points.0.1``), without pydantic's own steps."""
    parts = [str(p) for p in e["loc"]]
    # Validator steps, and union branch names ("list[VehicleSpec]", "VehicleGrid").
    parts = [p for p in parts
             if not p.startswith(("function-", "tagged")) and "[" not in p and p != "VehicleGrid"]
    # An obstacle's type is its own field, not a step of the path.
    if parts[:1] == ["obstacles"] and parts[2:3] and parts[2] in ("sphere", "box", "cylinder"):
        del parts[2]
    # The file's telemetry_faults section is flat; TelemetryLink nests the fault fields.
    if parts[:2] == ["telemetry_faults", "faults"]:
        del parts[1]
    return ".".join(parts)


def _first_error(err: ValidationError, data: Mapping[str, object]) -> ErrorDetails:
    """The error to report: the first, except that ``vehicles`` given as a mapping is a grid, so
    the list branch's complaint ("expected a list") is passed over for the grid's."""
    errors = err.errors()
    if isinstance(data.get("vehicles"), Mapping):
        grid = [e for e in errors if tuple(e["loc"][:2]) == ("vehicles", "VehicleGrid")]
        if grid and tuple(errors[0]["loc"][:1]) == ("vehicles",):
            return grid[0]
    return errors[0]


def _format_error(path: str, err: ValidationError, data: Mapping[str, object]) -> str:
    """One line: the file, the field's path and what was expected (and, mostly, what was got)."""
    e = _first_error(err, data)
    loc = _location(e)
    kind = e["type"]
    if kind == "value_error":
        msg = str(e.get("ctx", {}).get("error", e["msg"]))
        if not loc:  # a check across sections: its message names the fields itself
            return f"{path}: {msg}"
        if isinstance(e.get("input"), Mapping):
            # A check across one section's fields: its message says what it found.
            return f"{path}: {loc}: {msg}"
        return f"{path}: {loc}: {msg}, got {_describe(e.get('input'))}"
    expected = _EXPECT.get(kind, e["msg"][0].lower() + e["msg"][1:])
    if kind in ("too_short", "too_long", "tuple_type") and "Vec" not in expected:
        expected = e["msg"][0].lower() + e["msg"][1:]
    if kind == "missing":
        return f"{path}: {loc}: {expected}"
    return f"{path}: {loc or 'mission'}: {expected}, got {_describe(e.get('input'))}"


def parse_mission(data: object, path: str = "<mission>") -> Mission:
    """Validate a mission given as a mapping (the parsed YAML); ``path`` names it in errors.

    Raises :class:`MissionError` (one line) on any fault.
    """
    if data is None:
        raise MissionError(f"{path}: the mission file is empty; expected at least the "
                           "sections vehicles and goals")
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a YAML mapping of mission sections, got "
                           f"{type(data).__name__}")
    try:
        return Mission.model_validate(data)
    except ValidationError as err:
        raise MissionError(_format_error(path, err, data)) from None


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises :class:`MissionError` (one line) on any fault."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{p}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{p}: cannot read the mission file ({exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise MissionError(f"{p}: {where}YAML syntax error: {problem}") from None
    return parse_mission(data, str(p))
