"""The mission file's JSON Schema (``gcs mission schema``), the reference generated from it
(``docs/missions.md``) and ``gcs mission check``."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from gcs.cli.main import _parser, main
from gcs.mission.reference import (
    DOCUMENT,
    SCHEMA_DIALECT,
    markdown_reference,
    mission_json_schema,
    update_document,
)

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))


def test_docs_missions_md_is_up_to_date() -> None:
    text = DOCUMENT.read_text(encoding="utf-8")
    assert update_document(text, markdown_reference()) == text, (
        "docs/missions.md is out of date with the mission models: regenerate its reference "
        "with `.venv/bin/python -m gcs.mission.reference` (from the repository root)")


def test_every_field_has_a_description() -> None:
    schema = mission_json_schema()
    missing = [f"(mission).{k}" for k, p in schema["properties"].items()
               if not p.get("description")]
    for name, model in schema["definitions"].items():
        missing += [f"{name}.{k}" for k, p in model.get("properties", {}).items()
                    if not p.get("description")]
    assert not missing, ("fields without a description (add Field(description=...), or a "
                         f"`name: text` docstring entry): {', '.join(missing)}")


def test_schema_is_for_editors() -> None:
    schema = mission_json_schema()
    assert schema["$schema"] == SCHEMA_DIALECT
    assert schema["title"] and schema["description"]
    assert set(schema["required"]) == {"vehicles", "goals"}
    # The file's telemetry_faults section is flat, as written.
    link = schema["definitions"]["TelemetryLink"]["properties"]
    assert {"rate_hz", "seed", "position_sigma_m", "dropout_probability"} <= set(link)
    assert "faults" not in link
    assert schema["definitions"]["FormationSpec"]["properties"]["shape"]["enum"]


def test_shipped_missions_validate_and_typos_do_not() -> None:
    schema = mission_json_schema()
    jsonschema.Draft7Validator.check_schema(schema)
    validator = jsonschema.Draft7Validator(schema)
    for path in MISSIONS:
        errors = [e.message for e in validator.iter_errors(yaml.safe_load(path.read_text()))]
        assert not errors, (path.name, errors)
    broken = yaml.safe_load((ROOT / "missions" / "short.yaml").read_text())
    broken["formation"]["shpe"] = "arrow"
    broken["goals"]["points"][0] = [1.0, 2.0]
    broken["telemetry_faults"] = {"dropout_probability": 2.0}
    messages = " ".join(e.message for e in validator.iter_errors(broken))
    assert "shpe" in messages and "2.0 is greater than" in messages
    assert "is too short" in messages


def test_gcs_mission_schema_prints_and_writes(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "schema"]) == 0
    assert json.loads(capsys.readouterr().out) == mission_json_schema()
    out = tmp_path / "mission.schema.json"
    assert main(["mission", "schema", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == mission_json_schema()
    assert "wrote the mission file's JSON Schema to" in capsys.readouterr().err
    assert main(["mission", "schema", "--out", str(tmp_path / "no" / "such.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcs: cannot write the schema to ")
    assert "--out" in err[0]


def test_gcs_mission_check(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "check", str(ROOT / "missions" / "udpin.yaml")]) == 0
    out = capsys.readouterr().out
    for words in ("mission 'udpin' is valid", "4 vehicles (px1, px2, px3, px4)",
                  "4 on udpin://", "2 goals", "Arena [6, 5, 2] m", "1 cylinder"):
        assert words in out
    broken = ROOT / "tests" / "mission" / "missions_broken" / "05_goal_two_coords.yaml"
    assert main(["mission", "check", str(broken)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcs: ") and "goals.points" in err[0]
    assert main(["mission", "check", "no_such_mission.yaml"]) == 2
    assert "no such mission file" in capsys.readouterr().err


def test_every_mission_subcommand_argument_has_help() -> None:
    parser = _parser()
    sub = parser._subparsers._group_actions[0].choices["mission"]
    inner = sub._subparsers._group_actions[0].choices
    for name in ("schema", "check"):
        for action in inner[name]._actions:
            assert action.help, (name, action.dest)
