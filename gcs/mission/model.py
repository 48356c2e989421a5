"""Mission files: YAML parsed once, at the edge, into frozen typed models.

A broken file is answered by :class:`MissionError` whose message is one line naming the file, the
field and what was expected (``missions/x.yaml: goals.points.1: expected 3 numbers [x, y, z] in
metres, got [1, 2]``). Nothing past :func:`load_mission` sees a raw dict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from gcs.formation.controller import Gains
from gcs.formation.obstacles import Box, Cylinder, Obstacle, Room, Sphere
from gcs.formation.planner import PlannerConfig
from gcs.formation.shapes import SHAPES

__all__ = ["Mission", "MissionError", "load_mission", "parse_mission"]



def _length(n: int, what: str):
    def check(v: Any) -> Any:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ValueError(f"expected {n} numbers {what} in metres")
        return v

    return BeforeValidator(check)


Vec3 = Annotated[tuple[float, float, float], _length(3, "[x, y, z]")]
Vec2 = Annotated[tuple[float, float], _length(2, "[x, y]")]
PosFloat = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


# The link registry's schemes (links/registry.py), checked at load so a typo is a mission error.
LINK_SCHEMES = ("sim", "udpin", "udpout", "tcp", "serial", "radio", "udp")


class MissionError(Exception):
    """A mission file that cannot be flown; ``str()`` is the one-line message for the user."""


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class VehicleSpec(_Model):
    id: str = Field(min_length=1)
    link: str = "sim://"  # URI; sim:// = a simulated PX4-like vehicle started by the service
    system_id: int | None = Field(default=None, ge=1, le=255)
    start: Vec3 | None = None  # simulated vehicles only: start position, m, ENU

    @field_validator("link")
    @classmethod
    def _uri(cls, v: str) -> str:
        if "://" not in v:
            raise ValueError("expected a link URI such as sim://, udpin://0.0.0.0:14540, "
                             "udp://127.0.0.1:19850 or radio://0/80/2M/E7E7E7E701")
        scheme = v.split("://", 1)[0].lower()
        if scheme not in LINK_SCHEMES:
            raise ValueError(f"unknown link scheme {scheme}:// (expected one of "
                             f"{', '.join(s + '://' for s in LINK_SCHEMES)})")
        return v


class VehicleGrid(_Model):
    """Shorthand for many identical vehicles at rest on a grid (simulation)."""

    count: int = Field(ge=1, le=5000)
    link: str = "sim://"
    origin: Vec2 = (0.5, 0.5)
    spacing: PosFloat = 0.5
    columns: int | None = Field(default=None, ge=1)
    id_prefix: str = "uav"

    def expand(self) -> list[VehicleSpec]:
        cols = self.columns or int(np.ceil(np.sqrt(self.count)))
        out = []
        for k in range(self.count):
            r, c = divmod(k, cols)
            out.append(VehicleSpec(
                id=f"{self.id_prefix}{k + 1}", link=self.link, system_id=(k % 255) + 1,
                start=(self.origin[0] + c * self.spacing, self.origin[1] + r * self.spacing, 0.0),
            ))
        return out


class FormationSpec(_Model):
    shape: str = "arrow"
    spacing: PosFloat = 0.6  # d, m
    altitude: PosFloat = 1.0  # m above the floor

    @field_validator("shape")
    @classmethod
    def _shape(cls, v: str) -> str:
        if v not in SHAPES:
            raise ValueError(f"expected one of {', '.join(sorted(SHAPES))}")
        return v


class GainsSpec(_Model):
    k_a: PosFloat = 0.2
    k: PosFloat = 1.0
    delta: NonNeg = 0.002
    c: NonNeg = 0.2
    k_r: NonNeg = 0.02
    k_g: NonNeg = 0.1
    d0: PosFloat = 1.0
    v_max: PosFloat = 0.5
    k_alt: NonNeg = 1.0
    safety_priority: bool = False

    def to_gains(self) -> Gains:
        return Gains(**self.model_dump())


class ArenaSpec(_Model):
    size: tuple[PosFloat, PosFloat, PosFloat] = (6.0, 5.0, 2.0)  # m, x y z
    origin: Vec3 = (0.0, 0.0, 0.0)
    wall_influence: PosFloat = 0.4  # the walls' d0, m
    walls: bool = True

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=float)

    @property
    def hi(self) -> np.ndarray:
        return self.lo + np.asarray(self.size, dtype=float)

    def contains(self, p: Vec3 | np.ndarray, margin: float = 0.0) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= self.lo + margin) and np.all(p <= self.hi - margin))


class SphereSpec(_Model):
    type: Literal["sphere"]
    center: Vec3
    radius: PosFloat
    influence: PosFloat | None = None


class BoxSpec(_Model):
    type: Literal["box"]
    min: Vec3
    max: Vec3
    influence: PosFloat | None = None

    @model_validator(mode="after")
    def _order(self) -> BoxSpec:
        if any(a >= b for a, b in zip(self.min, self.max, strict=True)):
            raise ValueError("expected min < max on every axis")
        return self


class CylinderSpec(_Model):
    type: Literal["cylinder"]
    center: Vec2
    radius: PosFloat
    z_min: float = 0.0
    z_max: float = 1e9
    influence: PosFloat | None = None


ObstacleSpec = Annotated[SphereSpec | BoxSpec | CylinderSpec, Field(discriminator="type")]


class GoalsSpec(_Model):
    points: list[Vec3] = Field(min_length=1)
    order: Literal["sequence", "random"] = "sequence"
    seed: int = 0
    tolerance: PosFloat = 0.3  # m, barycenter to goal
    timeout_s: PosFloat = 120.0  # per goal

    def ordered(self) -> list[np.ndarray]:
        """The goals in the order they are flown (a seeded permutation for ``random``)."""
        idx = np.arange(len(self.points))
        if self.order == "random":
            idx = np.random.default_rng(self.seed).permutation(len(self.points))
        return [np.asarray(self.points[i], dtype=float) for i in idx]


class ControlSpec(_Model):
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 20.0
    allocation: Literal["lap", "ilp"] = "lap"
    hysteresis_m2: NonNeg = 1e-3
    dense_limit: int = Field(default=64, ge=2)
    slot_neighbours: int = Field(default=8, ge=2)
    # Above this many vehicles, gcs start solves Eq. (3) in a worker thread off the control
    # loop (the loop keeps the last allocation until the new one lands): an exact assignment
    # of ~1000 vehicles far from their slots takes longer than a 50 Hz step.
    offloop_allocation_above: int = Field(default=200, ge=1)


class TimeoutsSpec(_Model):
    connect_s: PosFloat = 30.0  # all vehicles healthy before this, or the mission aborts
    vehicle_lost_s: PosFloat = 1.0  # silent this long: the vehicle leaves the formation
    rejoin: bool = False  # a vehicle that comes back rejoins (else it is told to land)
    takeoff_s: PosFloat = 20.0
    land_s: PosFloat = 20.0


def _build(section: str, factory: Any, values: dict[str, Any]) -> Any:
    """Build another module's settings object, turning its complaints into field errors."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(factory)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r} (known: {', '.join(sorted(known))})")
    try:
        return factory(**values)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        raise ValueError(msg.split(": ", 1)[1] if msg.startswith(f"{section}.") else msg) from None


@dataclass(frozen=True)
class TelemetryLink:
    """How telemetry reaches the planner in simulation: rate, fault settings and their seed."""

    rate_hz: float = 50.0
    seed: int = 0
    faults: Any = None  # gcs.app.faults.TelemetryFaults

    @classmethod
    def from_section(cls, section: dict[str, Any]) -> TelemetryLink:
        from gcs.app.faults import TelemetryFaults

        values = dict(section)
        rate = values.pop("rate_hz", 50.0)
        seed = values.pop("seed", 0)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= 1000:
            raise ValueError(f"rate_hz: expected a number in (0, 1000] Hz, got {rate!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed: expected an integer, got {seed!r}")
        return cls(float(rate), seed, _build("telemetry_faults", TelemetryFaults, values))


class Mission(_Model):
    name: str = "mission"
    vehicles: list[VehicleSpec] | VehicleGrid
    formation: FormationSpec = FormationSpec()
    gains: GainsSpec = GainsSpec()
    arena: ArenaSpec = ArenaSpec()
    obstacles: list[ObstacleSpec] = []
    goals: GoalsSpec
    control: ControlSpec = ControlSpec()
    timeouts: TimeoutsSpec = TimeoutsSpec()
    # Sections whose fields belong to other modules (gcs.estimation.swarm, gcs.app.faults);
    # validated here at load by building those modules' settings.
    estimator: dict[str, Any] = {}
    telemetry_faults: dict[str, Any] = {}

    @field_validator("estimator")
    @classmethod
    def _estimator(cls, v: dict[str, Any]) -> dict[str, Any]:
        from gcs.estimation.settings import EstimatorSettings

        _build("estimator", EstimatorSettings, v)
        return v

    @field_validator("telemetry_faults")
    @classmethod
    def _faults(cls, v: dict[str, Any]) -> dict[str, Any]:
        TelemetryLink.from_section(v)
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Mission:
        vehicles = self.vehicle_list()
        if not vehicles:
            raise ValueError("vehicles: expected at least one vehicle")
        ids = [v.id for v in vehicles]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"vehicles: duplicate vehicle id {dup[0]!r}")
        seen: dict[tuple[str, int], str] = {}
        for v in vehicles:
            if v.system_id is not None and not v.link.startswith("sim"):
                k = (v.link, v.system_id)
                if k in seen:
                    raise ValueError(f"vehicles: {v.id!r} and {seen[k]!r} share system_id "
                                     f"{v.system_id} on link {v.link}")
                seen[k] = v.id
        for k, v in enumerate(vehicles):
            if v.start is not None and not self.arena.contains(v.start):
                raise ValueError(f"vehicles.{k}.start: expected a point inside the arena "
                                 f"{self._arena_text()}, got {list(v.start)}")
        for k, g in enumerate(self.goals.points):
            if not self.arena.contains(g):
                raise ValueError(f"goals.points.{k}: expected a point inside the arena "
                                 f"{self._arena_text()}, got {list(g)}")
            for j, obs in enumerate(self.obstacle_models()):
                d, _ = obs.distance_normal(np.asarray([g], dtype=float))
                if d[0] <= 0:
                    raise ValueError(f"goals.points.{k}: goal {list(g)} is inside obstacles.{j}")
        if self.formation.altitude >= self.arena.size[2]:
            raise ValueError(f"formation.altitude: expected less than the arena height "
                             f"{self.arena.size[2]} m, got {self.formation.altitude}")
        return self

    def _arena_text(self) -> str:
        lo, hi = (", ".join(f"{v:g}" for v in a) for a in (self.arena.lo, self.arena.hi))
        return f"[{lo}]..[{hi}]"

    def vehicle_list(self) -> list[VehicleSpec]:
        v = self.vehicles
        return v.expand() if isinstance(v, VehicleGrid) else list(v)

    def start_positions(self) -> np.ndarray:
        """Where simulated vehicles start, (N, 3) m, ENU: each vehicle's ``start``, or a grid
        0.5 m apart from 0.5 m off the arena's corner, on the floor."""
        vehicles = self.vehicle_list()
        lo = self.arena.lo
        cols = math.ceil(math.sqrt(len(vehicles)))
        out = []
        for k, v in enumerate(vehicles):
            if v.start is not None:
                out.append(v.start)
            else:
                r, c = divmod(k, cols)
                out.append((lo[0] + 0.5 + 0.5 * c, lo[1] + 0.5 + 0.5 * r, lo[2]))
        return np.asarray(out, dtype=float)

    def obstacle_models(self) -> tuple[Obstacle, ...]:
        out: list[Obstacle] = []
        for o in self.obstacles:
            if isinstance(o, SphereSpec):
                out.append(Sphere(o.center, o.radius, o.influence))
            elif isinstance(o, BoxSpec):
                out.append(Box(o.min, o.max, o.influence))
            else:
                out.append(Cylinder(o.center, o.radius, o.z_min, o.z_max, o.influence))
        return tuple(out)

    def room(self) -> Room | None:
        if not self.arena.walls:
            return None
        return Room(tuple(self.arena.lo), tuple(self.arena.hi), self.arena.wall_influence)

    def flight_goals(self) -> list[np.ndarray]:
        """Goals in flight order, (3,) m ENU each; a goal's z is the altitude flown to it."""
        return self.goals.ordered()

    def estimator_settings(self) -> Any:
        """The ``estimator`` section as :class:`gcs.estimation.swarm.EstimatorSettings`; its track
        timeout defaults to the mission's vehicle-lost timeout."""
        from gcs.estimation.settings import EstimatorSettings

        raw = {"timeout_s": self.timeouts.vehicle_lost_s, **self.estimator}
        return EstimatorSettings(**raw)

    def telemetry_link(self) -> TelemetryLink:
        return TelemetryLink.from_section(self.telemetry_faults)

    def planner_config(self) -> PlannerConfig:
        return PlannerConfig(
            shape=self.formation.shape,
            spacing=self.formation.spacing,
            gains=self.gains.to_gains(),
            method=self.control.allocation,
            margin_m2=self.control.hysteresis_m2,
            dense_limit=self.control.dense_limit,
            slot_neighbours=self.control.slot_neighbours,
            obstacles=self.obstacle_models(),
            room=self.room(),
        )


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


_EXPECT = {
    "float_parsing": "expected a number",
    "float_type": "expected a number",
    "int_parsing": "expected an integer",
    "int_type": "expected an integer",
    "bool_parsing": "expected true or false",
    "missing": "required field is missing",
    "extra_forbidden": "unknown field (check the spelling)",
    "tuple_type": "expected a list",
    "list_type": "expected a list",
    "string_type": "expected a string",
    "too_short": "expected more items",
    "too_long": "expected fewer items",
    "model_type": "expected a mapping of fields",
    "model_attributes_type": "expected a mapping of fields",
    "union_tag_invalid": "expected type: sphere, box or cylinder",
    "union_tag_not_found": "expected a 'type' field: sphere, box or cylinder",
}


def _format_error(path: str, err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "tagged")))
    # Drop pydantic's union branch names ("list[VehicleSpec]") from the location.
    loc = ".".join(p for p in loc.split(".") if "[" not in p and p not in ("VehicleGrid",))
    kind = e["type"]
    if kind == "value_error":
        msg = str(e.get("ctx", {}).get("error", e["msg"]))
        if not loc:  # a cross-field check: its message names the fields itself
            return f"{path}: {msg}"
        return f"{path}: {loc}: {msg}, got {_describe(e.get('input'))}"
    expected = _EXPECT.get(kind, e["msg"][0].lower() + e["msg"][1:])
    if kind in ("too_short", "too_long", "tuple_type") and "Vec" not in expected:
        expected = e["msg"][0].lower() + e["msg"][1:]
    if kind == "missing":
        return f"{path}: {loc}: {expected}"
    return f"{path}: {loc or 'mission'}: {expected}, got {_describe(e.get('input'))}"


def parse_mission(data: Any, path: str = "<mission>") -> Mission:
    if data is None:
        raise MissionError(f"{path}: the mission file is empty; expected at least the "
                           "sections vehicles and goals")
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a YAML mapping of mission sections, got "
                           f"{type(data).__name__}")
    try:
        return Mission.model_validate(data)
    except ValidationError as err:
        raise MissionError(_format_error(path, err)) from None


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
