"""The mission file's JSON Schema, and the reference of ``docs/missions.md`` generated from it.

:func:`mission_json_schema` is :meth:`Mission.model_json_schema` made to describe the file as it
is written: ``$schema``, a title and a description, the ``telemetry_faults`` section flat (as the
file has it; :class:`~gcs.mission.telemetry.TelemetryLink` nests the fault fields) and a
description on every field. Fields of the mission's own sections carry their description in
their pydantic ``Field``; the sections that other packages define (``gains``, ``safety``,
``estimator``, ``telemetry_faults``) document their fields in their class docstrings
(``name: text``) or in a comment on (or just above) the field, and those are taken as they are.

:func:`markdown_reference` renders every section and field (type, default, unit, constraints,
description) as Markdown; ``python -m gcs.mission.reference`` writes it into
``docs/missions.md`` between its two ``GENERATED`` markers (``--check``: exit 1 if the file is
out of date instead).
"""

from __future__ import annotations

import argparse
import copy
import inspect
import json
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gcs.estimation import EstimatorSettings
from gcs.formation.controller import Gains
from gcs.formation.safety_settings import SafetySettings, VehicleResponse
from gcs.formation.shapes import SHAPES
from gcs.mission import sections
from gcs.mission.model import Mission
from gcs.mission.telemetry import TelemetryFaults, TelemetryLink
from links.registry import known_schemes

__all__ = ["BEGIN", "END", "SCHEMA_DIALECT", "main", "markdown_reference",
           "mission_json_schema", "update_document"]

# Draft-07, the newest dialect that every YAML language server reads (pydantic writes 2020-12).
SCHEMA_DIALECT = "http://json-schema.org/draft-07/schema#"
BEGIN = "<!-- BEGIN GENERATED REFERENCE (python -m gcs.mission.reference) -->"
END = "<!-- END GENERATED REFERENCE -->"
DOCUMENT = Path(__file__).resolve().parents[2] / "docs" / "missions.md"

# Every model the schema names (its $defs), by name.
_MODELS: dict[str, type] = {c.__name__: c for c in (
    Mission, sections.VehicleSpec, sections.VehicleGrid, sections.FormationSpec, Gains,
    SafetySettings, VehicleResponse, sections.ArenaSpec, sections.DatumSpec,
    sections.SphereSpec, sections.BoxSpec, sections.CylinderSpec, sections.GoalsSpec,
    sections.ControlSpec, sections.TimeoutsSpec, EstimatorSettings, TelemetryLink,
    TelemetryFaults)}

# Units of the fields whose name does not end in one (_m, _s, _hz, ...); "" is dimensionless.
_UNITS: dict[tuple[str, str], str] = {
    ("VehicleSpec", "start"): "m", ("VehicleSpec", "origin"): "m",
    ("VehicleGrid", "origin"): "m", ("VehicleGrid", "spacing"): "m",
    ("FormationSpec", "spacing"): "m", ("FormationSpec", "altitude"): "m",
    ("Gains", "k_a"): "1/s", ("Gains", "d0"): "m", ("Gains", "v_max"): "m/s",
    ("Gains", "k_alt"): "1/s", ("Gains", "min_distance"): "m",
    ("ArenaSpec", "size"): "m", ("ArenaSpec", "origin"): "m",
    ("ArenaSpec", "wall_influence"): "m",
    ("DatumSpec", "lat"): "degrees", ("DatumSpec", "lon"): "degrees",
    ("DatumSpec", "alt"): "m AMSL",
    ("SphereSpec", "center"): "m", ("SphereSpec", "radius"): "m",
    ("SphereSpec", "influence"): "m",
    ("BoxSpec", "min"): "m", ("BoxSpec", "max"): "m", ("BoxSpec", "influence"): "m",
    ("CylinderSpec", "center"): "m", ("CylinderSpec", "radius"): "m",
    ("CylinderSpec", "z_min"): "m", ("CylinderSpec", "z_max"): "m",
    ("CylinderSpec", "influence"): "m",
    ("GoalsSpec", "points"): "m", ("GoalsSpec", "tolerance"): "m",
    ("EstimatorSettings", "accel_spectral_density"): "m^2/s^3",
}
_SUFFIX_UNITS = (("_mps2", "m/s^2"), ("_mps", "m/s"), ("_m2", "m^2"), ("_m", "m"), ("_s", "s"),
                 ("_hz", "Hz"))


def _unit(model: str, field: str) -> str:
    if (model, field) in _UNITS:
        return _UNITS[model, field]
    return next((u for suffix, u in _SUFFIX_UNITS if field.endswith(suffix)), "")


def _docstring_fields(cls: type, names: set[str]) -> dict[str, str]:
    """``name: text`` entries of the class docstring (several may share a line, and an entry
    goes on over the more indented lines under it); only names of fields count."""
    doc = inspect.getdoc(cls) or ""
    entry = re.compile(r"^(\s*)([a-z_][a-z0-9_]*(?:, [a-z_][a-z0-9_]*)*): (.*)$")
    entries: list[tuple[list[str], str]] = []
    indent = -1
    for line in doc.splitlines():
        m = entry.match(line)
        if m and set(m.group(2).split(", ")) <= names:
            indent = len(m.group(1))
            entries.append((m.group(2).split(", "), m.group(3)))
        elif entries and indent >= 0 and line.strip() and len(line) - len(line.lstrip()) > indent:
            entries[-1] = (entries[-1][0], entries[-1][1] + " " + line.strip())
        else:
            indent = -1
    out: dict[str, str] = {}
    for keys, text in entries:
        # "k_a: attraction (1/s). k, delta: pair potential ...": one line, several entries.
        parts = re.split(r"(?<=\.) ([a-z_][a-z0-9_]*(?:, [a-z_][a-z0-9_]*)*): ", text)
        out.update(dict.fromkeys(keys, parts[0].strip()))
        for i in range(1, len(parts) - 1, 2):
            more = parts[i].split(", ")
            if set(more) <= names:
                out.update(dict.fromkeys(more, parts[i + 1].strip()))
            else:
                for k in keys:
                    out[k] += f" {parts[i]}: {parts[i + 1]}"
    return out


def _comment_fields(cls: type, names: set[str]) -> dict[str, str]:
    """The comment on a field's line (and the comment lines indented under it), else the
    comment lines just above it, from the class's source."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    field = re.compile(r"^    ([a-z_][a-z0-9_]*)\s*:")
    out: dict[str, str] = {}
    for i, line in enumerate(lines):
        m = field.match(line)
        if not m or m.group(1) not in names:
            continue
        text = ""
        if "  # " in line:
            text = line.split("  # ", 1)[1].strip()
            j = i + 1
            while j < len(lines) and re.match(r"^    #\s{4,}\S", lines[j]):
                text += " " + lines[j].strip("# ").strip()
                j += 1
        else:
            above = []
            j = i - 1
            while j >= 0 and lines[j].strip().startswith("#"):
                above.insert(0, lines[j].strip().lstrip("#").strip())
                j -= 1
            text = " ".join(above)
        if text:
            out[m.group(1)] = text
    return out


def _sentence(text: str) -> str:
    """One line, ending in a full stop (a symbol's case is kept: ``tau, s``)."""
    text = " ".join(text.split())
    return text if text.endswith(".") or not text else text + "."


def _describe_fields(schema: dict[str, Any]) -> None:
    """Give every property of every model a description, from its class where pydantic had
    none."""
    for name, model in schema["$defs"].items():
        cls = _MODELS.get(name)
        props = model.get("properties", {})
        if cls is None:
            continue
        names = set(props)
        found = {**_comment_fields(cls, names), **_docstring_fields(cls, names)}
        for field, prop in props.items():
            if "description" not in prop and field in found:
                prop["description"] = _sentence(found[field])
            unit = _unit(name, field)
            if unit:
                prop["x-unit"] = unit


def _flatten_telemetry(schema: dict[str, Any]) -> None:
    """The file's ``telemetry_faults`` section is flat: the fault fields beside rate_hz and seed."""
    link = schema["$defs"]["TelemetryLink"]
    faults = schema["$defs"].pop("TelemetryFaults")
    props = {k: v for k, v in link["properties"].items() if k != "faults"}
    props.update(faults["properties"])
    link["properties"] = props
    link["description"] = (_sentence(inspect.getdoc(TelemetryLink) or "") + " Every fault "
                           "zero (the default) is a clean, instant link.")


def _editor_hints(schema: dict[str, Any]) -> None:
    """What validators check in code, as schema keywords an editor can use: the shapes, the
    link schemes, at least one vehicle."""
    defs = schema["$defs"]
    defs["FormationSpec"]["properties"]["shape"]["enum"] = sorted(SHAPES)
    # Lower case only: editors' regexes are ECMAScript's, which has no inline (?i) flag.
    pattern = "^(" + "|".join(("sim", *known_schemes())) + ")://"
    for name in ("VehicleSpec", "VehicleGrid"):
        defs[name]["properties"]["link"]["pattern"] = pattern
    for branch in schema["properties"]["vehicles"].get("anyOf", []):
        if branch.get("type") == "array":
            branch["minItems"] = 1


def _draft7(node: Any) -> Any:
    """Pydantic's 2020-12 schema in draft-07 terms: ``prefixItems`` as an ``items`` list,
    ``$defs`` as ``definitions``, and a ``$ref`` with sibling keywords (its description and
    default, which draft-07 ignores beside a ``$ref``) wrapped in ``allOf``."""
    if isinstance(node, list):
        return [_draft7(n) for n in node]
    if not isinstance(node, dict):
        return node
    out: dict[str, Any] = {}
    for key, value in node.items():
        if key == "prefixItems":
            out["items"] = _draft7(value)
        elif key == "$defs":
            out["definitions"] = {k: _draft7(v) for k, v in value.items()}
        elif key == "$ref":
            out[key] = value.replace("#/$defs/", "#/definitions/")
        elif key in ("properties", "definitions"):
            out[key] = {k: _draft7(v) for k, v in value.items()}
        else:
            out[key] = _draft7(value)
    if "$ref" in out and len(out) > 1:
        ref = out.pop("$ref")
        out = {"allOf": [{"$ref": ref}], **out}
    return out


def mission_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft-07) of a mission file, for editors and validators. It says
    what pydantic checks field by field; checks across fields (unique ids, points inside the
    arena, the safety distances) are made only when the mission loads (``gcs mission check``)."""
    schema = Mission.model_json_schema()
    _describe_fields(schema)
    _flatten_telemetry(schema)
    _editor_hints(schema)
    mission_props = schema.get("properties", {})
    for field, prop in mission_props.items():
        if "description" not in prop:
            prop["description"] = _sentence(field)
    schema = _draft7(schema)
    return {
        "$schema": SCHEMA_DIALECT,
        "title": "swarm-gcs mission file",
        "description": "A mission of the swarm formation ground control service: the vehicles "
                       "and their links, the formation, gains, safety distances, arena, "
                       "obstacles and goals. Lengths are metres, points world ENU (x east, y "
                       "north, z up). `gcs mission check FILE` also runs the checks across "
                       "fields.",
        **{k: v for k, v in schema.items() if k not in ("title", "description")},
    }


# Markdown ---------------------------------------------------------------------------------

def _type(prop: dict[str, Any]) -> str:
    if "$ref" in prop or "allOf" in prop:
        return "mapping"
    if "const" in prop:
        return f"`{prop['const']}`"
    if "enum" in prop:
        return " | ".join(f"`{v}`" for v in prop["enum"])
    if "anyOf" in prop:
        kinds = [_type(p) for p in prop["anyOf"] if p.get("type") != "null"]
        nullable = any(p.get("type") == "null" for p in prop["anyOf"])
        return " or ".join(kinds) + (" or null" if nullable else "")
    t = prop.get("type")
    if t == "array":
        items = prop.get("items", {})
        if isinstance(items, list):
            return f"[{len(items)} numbers]" if all(
                i.get("type") == "number" for i in items) else f"[{len(items)} values]"
        inner = items
        if isinstance(inner.get("items"), list):
            return f"list of [{len(inner['items'])} numbers]"
        if "oneOf" in inner or "discriminator" in inner:
            return "list of mappings"
        return f"list of {_type(inner)}s" if inner else "list"
    return {"number": "number", "integer": "integer", "boolean": "boolean",
            "string": "string", "object": "mapping"}.get(str(t), str(t))


def _bounds(prop: dict[str, Any]) -> list[str]:
    out = []
    for key, sign in (("exclusiveMinimum", ">"), ("minimum", ">="), ("exclusiveMaximum", "<"),
                      ("maximum", "<=")):
        if key in prop:
            out.append(f"{sign} {prop[key]:g}")
    if "minLength" in prop:
        out.append(f"at least {prop['minLength']} character" + ("s" * (prop["minLength"] > 1)))
    fixed = isinstance(prop.get("items"), list)  # [x, y, z]: its type says how many
    if "minItems" in prop and not fixed:
        out.append(f"at least {prop['minItems']} item" + ("s" * (prop["minItems"] > 1)))
    if "maxItems" in prop and not fixed:
        out.append(f"at most {prop['maxItems']} items")
    return out


def _constraints(prop: dict[str, Any]) -> str:
    found = _bounds(prop)
    for sub in prop.get("anyOf", []):
        found += _bounds(sub)
    items = prop.get("items", [])
    each = items if isinstance(items, list) else items.get("items", [])
    each = each if isinstance(each, list) else []
    inner = sorted({b for i in each for b in _bounds(i)})
    if inner:
        found.append("each " + ", ".join(inner))
    return ", ".join(found)


def _default(prop: dict[str, Any], required: bool) -> str:
    if required:
        return "**required**"
    if "default" not in prop:
        # A default_factory: an empty section (its own defaults) or an empty list.
        return "`[]`" if prop.get("type") == "array" else "see below"
    value = prop["default"]
    if isinstance(value, dict) and value:
        return "see below"
    text = json.dumps(value)
    return f"`{text}`"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(model: dict[str, Any], name: str) -> list[str]:
    required = set(model.get("required", []))
    rows = ["| field | type | default | unit | constraints | description |",
            "|---|---|---|---|---|---|"]
    for field, prop in model.get("properties", {}).items():
        unit = prop.get("x-unit", _unit(name, field))
        rows.append("| " + " | ".join(_cell(c) for c in (
            f"`{field}`", _type(prop), _default(prop, field in required), unit,
            _constraints(prop), _clean_rst(prop.get("description", "")))) + " |")
    return rows


# (heading path in the file, $defs model, note): every model, in the order of the file.
_SECTIONS: tuple[tuple[str, str, str], ...] = (
    ("vehicles[] (a list)", "VehicleSpec", "One entry per vehicle."),
    ("vehicles (a grid)", "VehicleGrid",
     "A mapping instead of a list: `count` identical vehicles at rest on a grid on the floor."),
    ("formation", "FormationSpec", "The formation flown, Eq. (2)'s slots."),
    ("gains", "Gains", ""),
    ("safety", "SafetySettings", ""),
    ("safety.response", "VehicleResponse", ""),
    ("arena", "ArenaSpec", ""),
    ("arena.datum", "DatumSpec", ""),
    ("obstacles[] with type: sphere", "SphereSpec", ""),
    ("obstacles[] with type: box", "BoxSpec", ""),
    ("obstacles[] with type: cylinder", "CylinderSpec", ""),
    ("goals", "GoalsSpec", ""),
    ("control", "ControlSpec", ""),
    ("timeouts", "TimeoutsSpec", "How long each phase may take; a timeout aborts the "
     "mission (everyone lands) unless it says otherwise."),
    ("estimator", "EstimatorSettings", ""),
    ("telemetry_faults", "TelemetryLink", ""),
)


def _first_paragraph(text: str) -> str:
    return " ".join(text.split("\n\n")[0].split())


def markdown_reference(schema: dict[str, Any] | None = None) -> str:
    """Every section and field of the mission file as Markdown (generated; ``docs/missions.md``
    holds it between its markers)."""
    schema = copy.deepcopy(schema or mission_json_schema())
    defs = schema["definitions"]
    out = ["## Reference", "",
           "Generated from the schema (`gcs mission schema`) by `python -m "
           "gcs.mission.reference`; do not edit by hand. Every section is optional unless "
           "marked **required**; unknown fields, NaN and infinities are refused everywhere. "
           "Lengths are metres, points world ENU.", "",
           "### The sections", ""]
    top = {"properties": schema["properties"], "required": schema.get("required", [])}
    out += _table(top, "Mission")
    listed = {name for _, name, _ in _SECTIONS}
    missing = sorted(set(defs) - listed)
    if missing:
        raise ValueError(f"models without a reference section: {', '.join(missing)}")
    for heading, name, note in _SECTIONS:
        model = defs[name]
        out += ["", f"### `{heading}`", ""]
        about = note or _first_paragraph(model.get("description", ""))
        if about:
            out += [_clean_rst(about), ""]
        out += _table(model, name)
    return "\n".join(out) + "\n"


def _clean_rst(text: str) -> str:
    """Docstring markup as Markdown: ``x`` and :class:`~a.b.C` as `x` and `C`."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`", text)
    return text.replace("``", "`")


def update_document(text: str, reference: str) -> str:
    """``text`` (a Markdown document with the two markers) with ``reference`` between them."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"expected the markers {BEGIN!r} and {END!r}")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n\n{reference}\n{END}{tail}"


def _args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m gcs.mission.reference",
                                description="Write the mission-file reference, generated from "
                                            "the schema, into docs/missions.md.")
    p.add_argument("--doc", type=Path, default=DOCUMENT,
                   help="the Markdown file with the markers (default: docs/missions.md)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the file is out of date")
    p.add_argument("--print", action="store_true", dest="print_",
                   help="print the generated reference instead")
    return p.parse_args(argv)


def main(argv: Iterable[str] | None = None) -> int:
    """``python -m gcs.mission.reference``: exit 0 written (or up to date), 1 out of date."""
    args = _args(list(argv) if argv is not None else None)
    reference = markdown_reference()
    if args.print_:
        sys.stdout.write(reference)
        return 0
    text = args.doc.read_text(encoding="utf-8")
    new = update_document(text, reference)
    if args.check:
        if new != text:
            print(f"{args.doc}: the mission reference is out of date; regenerate it with "
                  f"`.venv/bin/python -m gcs.mission.reference`", file=sys.stderr)
            return 1
        return 0
    if new != text:
        args.doc.write_text(new, encoding="utf-8")
        print(f"{args.doc}: reference written")
    else:
        print(f"{args.doc}: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
