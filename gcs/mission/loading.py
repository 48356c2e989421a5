"""Mission files read at the edge: YAML parsed once into a :class:`~gcs.mission.model.Mission`.

A broken file is answered by :class:`MissionError` whose message is one line naming the file, the
field and what was expected (``missions/x.yaml: goals.points.1: expected 3 numbers [x, y, z] in
metres, got [1, 2]``). Nothing past :func:`load_mission` sees a raw dict.

A file is bounded before it is parsed: at most :data:`MAX_MISSION_BYTES` are read (a larger file
is refused by its size, before it is read whole), and the parsed document may hold at most
:data:`MAX_MISSION_VALUES` values counted through its aliases, so that a YAML "billion laughs"
(a few hundred bytes of nested aliases that stand for 10^9 values) is refused instead of
expanding in what reads it next. A document nested more than :data:`MAX_MISSION_DEPTH` deep is
refused before it is built (building it recurses once per level).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from gcs.mission.model import Mission

__all__ = ["MAX_MISSION_BYTES", "MAX_MISSION_DEPTH", "MAX_MISSION_VALUES", "MissionError",
           "load_mission", "parse_mission"]

# A mission of 5000 vehicles listed one by one is about 0.4 MB; a grid is a few lines.
MAX_MISSION_BYTES = 1_000_000
# Values (mappings, lists, keys, scalars) of the parsed document, each alias counted again for
# what it stands for: a 1 MB file without aliases holds fewer than 500,000.
MAX_MISSION_VALUES = 1_000_000
# Mappings and lists inside each other; a mission needs 4 (obstacles.0.center.0).
MAX_MISSION_DEPTH = 64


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


def _mb(n: int) -> str:
    return f"{n / 1e6:.3g} MB"


def _read_bounded(p: Path) -> str:
    """The file's text, refused by size first: at most :data:`MAX_MISSION_BYTES` are read,
    whatever the file claims (a pipe or a device has no size)."""
    try:
        with p.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_MISSION_BYTES:
                raise MissionError(f"{p}: the mission file is {_mb(size)}, over the "
                                   f"{_mb(MAX_MISSION_BYTES)} limit for mission files")
            raw = f.read(MAX_MISSION_BYTES + 1)
    except FileNotFoundError:
        raise MissionError(f"{p}: no such mission file") from None
    except OSError as exc:
        raise MissionError(f"{p}: cannot read the mission file ({exc})") from None
    if len(raw) > MAX_MISSION_BYTES:
        raise MissionError(f"{p}: the mission file is over the {_mb(MAX_MISSION_BYTES)} limit "
                           "for mission files")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(f"{p}: cannot read the mission file ({exc})") from None


def _deeper_than(text: str, limit: int) -> bool:
    """Whether the YAML nests mappings and lists more than ``limit`` deep. From the parser's
    events, which come without recursion: building the document recurses once per level, and
    a few thousand levels would end in a RecursionError. A syntax error is not judged here."""
    depth = 0
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > limit:
                    return True
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
    except yaml.YAMLError:
        return False  # yaml.safe_load says what is wrong, with its line and column
    return False


def _expands_beyond(data: object, limit: int) -> bool:
    """Whether ``data`` holds more than ``limit`` values, each alias counted again (so a cycle
    never ends the count early). Iterative: the document may be deep."""
    budget = limit
    stack = [data]
    while stack:
        x = stack.pop()
        budget -= 1
        if budget < 0:
            return True
        if isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, list):
            stack.extend(x)
    return False


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises :class:`MissionError` (one line) on any fault,
    including a file over :data:`MAX_MISSION_BYTES` or a document of more than
    :data:`MAX_MISSION_VALUES` values."""
    p = Path(path)
    text = _read_bounded(p)
    if _deeper_than(text, MAX_MISSION_DEPTH):
        raise MissionError(f"{p}: YAML nested more than {MAX_MISSION_DEPTH} deep: not a "
                           "mission")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise MissionError(f"{p}: {where}YAML syntax error: {problem}") from None
    except RecursionError:  # not expected after _deeper_than; kept so it is never a traceback
        raise MissionError(f"{p}: YAML nested too deeply to be a mission") from None
    except (ValueError, OverflowError) as exc:  # a constructor's: a 5000-digit int, 2001-13-45
        raise MissionError(f"{p}: a YAML value cannot be read: {str(exc)[:200]}") from None
    if _expands_beyond(data, MAX_MISSION_VALUES):
        raise MissionError(f"{p}: the mission expands to more than {MAX_MISSION_VALUES:,} "
                           "values (YAML aliases that repeat each other, or a cycle); write "
                           "the values out")
    return parse_mission(data, str(p))
