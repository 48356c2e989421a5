"""The mission: every section of a mission file as one frozen, validated model.

:class:`Mission` holds the sections (:mod:`gcs.mission.sections`, the formation's
:class:`~gcs.formation.controller.Gains`, the estimator's
:class:`~gcs.estimation.EstimatorSettings`, the :class:`~gcs.mission.telemetry.TelemetryLink`),
checks what no one section can (unique vehicle ids, points inside the arena, the altitude under
the ceiling, and in :mod:`gcs.mission.feasibility` the ``safety:`` section's distances: nothing
that invites contact) and hands the flight code what it needs in the formation package's terms:
obstacle models, the room, the planner's configuration. Lengths are metres, points world ENU.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from gcs.estimation import EstimatorSettings
from gcs.formation.controller import Gains
from gcs.formation.obstacles import Obstacle, Room
from gcs.formation.planner import PlannerConfig
from gcs.formation.safety_settings import SafetySettings
from gcs.mission.feasibility import check_clearances
from gcs.mission.sections import (
    ArenaSpec,
    ControlSpec,
    FormationSpec,
    GoalsSpec,
    ObstacleSpec,
    Section,
    TimeoutsSpec,
    VehicleGrid,
    VehicleSpec,
)
from gcs.mission.telemetry import TelemetryLink

__all__ = ["Mission"]


class Mission(Section):
    """A mission file, validated. Build it with :func:`gcs.mission.load_mission` (a file) or
    :func:`gcs.mission.parse_mission` (a mapping), which turn a fault into a one-line
    :class:`~gcs.mission.MissionError`."""

    name: str = Field(default="mission", description="The mission's name; the bus prefix is "
                                                     "swarm/<name>.")
    vehicles: list[VehicleSpec] | VehicleGrid = Field(
        description="The vehicles: a list of entries, one per vehicle, or a grid (a mapping "
                    "with count) of identical vehicles.")
    formation: FormationSpec = Field(default=FormationSpec(),
                                     description="The formation flown.")
    gains: Gains = Field(default=Gains(), description="The controller's gains (the paper's "
                                                      "Table 1 by default).")
    safety: SafetySettings = Field(default=SafetySettings(),
                                   description="The distances every run keeps, and the safety "
                                               "filter that keeps them (docs/safety.md).")
    arena: ArenaSpec = Field(default=ArenaSpec(), description="The room.")
    obstacles: list[ObstacleSpec] = Field(
        default_factory=list, description="Spheres, boxes and vertical cylinders the swarm "
                                          "flies around (each with type: sphere, box or "
                                          "cylinder).")
    goals: GoalsSpec = Field(description="The goals the formation's barycenter flies to.")
    control: ControlSpec = Field(default=ControlSpec(), description="The control loop.")
    # Before estimator: its track timeout defaults to it.
    timeouts: TimeoutsSpec = Field(default=TimeoutsSpec(),
                                   description="How long each phase may take.")
    # Validated from {} when the file has no such section, so the track timeout default applies.
    estimator: EstimatorSettings = Field(
        default_factory=dict, validate_default=True,
        description="The per-vehicle Kalman filter (docs/estimator.md); its timeout_s defaults "
                    "to timeouts.vehicle_lost_s.")
    # The section's name in the file; it also holds the link's rate and seed.
    telemetry_faults: TelemetryLink = Field(
        default=TelemetryLink(),
        description="Simulation only: how telemetry reaches the planner (rate, seed of the "
                    "fault draws, and noise, dropouts, latency, outliers, duplicates). The "
                    "section is flat: rate_hz, seed and the fault fields side by side.")

    @field_validator("estimator", mode="before")
    @classmethod
    def _track_timeout(cls, value: object, info: ValidationInfo) -> object:
        """Unless the section sets ``timeout_s``, a track ends when its vehicle is lost."""
        timeouts = info.data.get("timeouts")
        if isinstance(value, Mapping) and "timeout_s" not in value and timeouts is not None:
            return {**value, "timeout_s": timeouts.vehicle_lost_s}
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Mission:
        vehicles = self.vehicle_list()
        if not vehicles:
            raise ValueError("vehicles: expected at least one vehicle")
        ids = Counter(v.id for v in vehicles)  # not list.count: O(N^2) for a 5000-vehicle grid
        dup = sorted(i for i, n in ids.items() if n > 1)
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
        if self.formation.altitude >= self.arena.size[2]:
            raise ValueError(f"formation.altitude: expected less than the arena height "
                             f"{self.arena.size[2]} m, got {self.formation.altitude}")
        # The safety section's distances: starts, goals and formation that invite contact.
        check_clearances(self)
        return self

    def _arena_text(self) -> str:
        lo, hi = (", ".join(f"{v:g}" for v in a) for a in (self.arena.lo, self.arena.hi))
        return f"[{lo}]..[{hi}]"

    def vehicle_list(self) -> list[VehicleSpec]:
        """Every vehicle, in the file's order (a grid expanded row by row)."""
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
        """The obstacles as the formation maths' models, in the file's order."""
        return tuple(o.to_obstacle() for o in self.obstacles)

    def room(self) -> Room | None:
        """The arena's walls as a repulsive room, or None when ``arena.walls`` is false."""
        if not self.arena.walls:
            return None
        return Room(tuple(self.arena.lo), tuple(self.arena.hi), self.arena.wall_influence)

    def flight_goals(self) -> list[np.ndarray]:
        """Goals in flight order, (3,) m ENU each; a goal's z is the altitude flown to it."""
        return self.goals.ordered()

    def estimator_settings(self) -> EstimatorSettings:
        """The ``estimator`` section; its track timeout defaults to ``timeouts.vehicle_lost_s``."""
        return self.estimator

    def telemetry_link(self) -> TelemetryLink:
        """The ``telemetry_faults`` section: telemetry rate, fault settings and their seed."""
        return self.telemetry_faults

    def planner_config(self) -> PlannerConfig:
        """The planner's configuration: formation, gains, allocation, obstacles and room."""
        return PlannerConfig(
            shape=self.formation.shape,
            spacing=self.formation.spacing,
            gains=self.gains,
            method=self.control.allocation,
            margin_m2=self.control.hysteresis_m2,
            dense_limit=self.control.dense_limit,
            slot_neighbours=self.control.slot_neighbours,
            obstacles=self.obstacle_models(),
            room=self.room(),
            safety=self.safety,
        )
