"""``gcs mission``: the mission file itself. ``gcs mission schema`` prints its JSON Schema (for
editors: VS Code's YAML extension, any ``yaml-language-server``), ``gcs mission check M`` loads
and validates a mission and says what is in it in one paragraph.

Standard library only at import (:func:`register` runs when the ``gcs`` parser is built, for
every command): the mission package (pydantic, numpy) is imported when a subcommand runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.cli.common import SubcommandParser, UserError

if TYPE_CHECKING:
    from gcs.mission import Mission

__all__ = ["check", "register", "schema", "summary_text"]


def schema(args: argparse.Namespace) -> int:
    """Print (or write to ``--out``) the mission file's JSON Schema."""
    # Imported on use (see the module docstring): pydantic and the mission's models.
    from gcs.mission.reference import mission_json_schema

    text = json.dumps(mission_json_schema(), indent=2) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    out = Path(args.out)
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot write the schema to {out} ({exc.strerror or exc}); pass "
                        "--out a file in a folder that exists and is writable") from None
    print(f"wrote the mission file's JSON Schema to {out}", file=sys.stderr)
    return 0


def _fmt(values: object) -> str:
    return "[" + ", ".join(f"{float(v):g}" for v in values) + "]"  # type: ignore[attr-defined]


def summary_text(mission: Mission, path: str) -> str:
    """One paragraph: the vehicles and their links, the goals, the arena and its obstacles."""
    vehicles = mission.vehicle_list()
    schemes: dict[str, int] = {}
    for v in vehicles:
        scheme = v.link.split("://", 1)[0].lower() + "://"
        schemes[scheme] = schemes.get(scheme, 0) + 1
    links = ", ".join(f"{n} on {s}" for s, n in schemes.items())
    ids = [v.id for v in vehicles]
    shown = ", ".join(ids[:6]) + (f", ... ({len(ids) - 6} more)" if len(ids) > 6 else "")
    goals = mission.goals
    points = "; ".join(_fmt(p) for p in goals.points[:4]) + ("; ..." if len(goals.points) > 4
                                                             else "")
    a = mission.arena
    arena = (f"Arena {_fmt(a.size)} m from {_fmt(a.origin)}, "
             f"{'walls' if a.walls else 'no walls'}"
             + (f", datum {a.datum.lat:g}, {a.datum.lon:g}, {a.datum.alt:g} m" if a.datum else ""))
    kinds: dict[str, int] = {}
    for o in mission.obstacles:
        kinds[o.type] = kinds.get(o.type, 0) + 1
    obstacles = (", ".join(f"{n} {k}{'s' if n > 1 else ''}" for k, n in kinds.items())
                 if kinds else "no obstacles")
    f = mission.formation
    s = mission.safety
    return (f"{path}: mission {mission.name!r} is valid. {len(vehicles)} vehicle"
            f"{'s' if len(vehicles) != 1 else ''} ({shown}): {links}. "
            f"{len(goals.points)} goal{'s' if len(goals.points) != 1 else ''} in "
            f"{goals.order} order ({points}), tolerance {goals.tolerance:g} m. "
            f"Formation {f.shape}, spacing {f.spacing:g} m, altitude {f.altitude:g} m. "
            f"{arena}; {obstacles}. Safety filter {'on' if s.filter else 'off'}: separation "
            f"{s.min_separation_m:g} m, obstacle margin {s.obstacle_margin_m:g} m, wall margin "
            f"{s.wall_margin_m:g} m. Bus prefix swarm/{mission.name}.")


def check(args: argparse.Namespace) -> int:
    """Load and validate ``args.mission``; print its summary (exit 0) or raise the one-line
    error (:class:`UserError`, exit 2)."""
    # Imported on use (see the module docstring): the mission's loader.
    from gcs.cli.commands.missions import load_mission_file

    mission = load_mission_file(args.mission)
    print(summary_text(mission, args.mission))
    return 0


def register(sub: argparse._SubParsersAction, name: str) -> None:
    """Add ``gcs <name> schema`` and ``gcs <name> check`` to the ``gcs`` subparsers."""
    p = sub.add_parser(name, help="the mission file: its JSON Schema, or check one",
                       description="The mission file: print its JSON Schema for editors, or "
                                   "load and validate a mission. docs/missions.md is the "
                                   "reference of every field.")
    group = p.add_subparsers(dest="mission_command", required=True, metavar="SUBCOMMAND",
                             parser_class=SubcommandParser)
    s = group.add_parser(
        "schema", help="print the mission file's JSON Schema (draft-07)",
        description="Print the mission file's JSON Schema (draft-07) for editors and "
                    "validators. In VS Code (YAML extension by Red Hat) point a mission at it "
                    "with a first line '# yaml-language-server: $schema=mission.schema.json', "
                    "or with yaml.schemas in settings.json. Checks across fields (unique ids, "
                    "points inside the arena, safety distances) are gcs mission check's.")
    s.add_argument("--out", metavar="FILE",
                   help="write the schema to FILE instead of printing it")
    s.set_defaults(func=schema)
    c = group.add_parser(
        "check", help="load and validate a mission file; print what is in it",
        description="Load and validate a mission file as gcs start would: exit 0 with a "
                    "one-paragraph summary (vehicles, links, goals, arena), or exit 2 with "
                    "the one-line error.")
    c.add_argument("mission", metavar="M", help="the mission file (YAML)")
    c.set_defaults(func=check)
