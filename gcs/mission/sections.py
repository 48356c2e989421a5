"""The mission file's own sections as frozen pydantic models: vehicles, formation, arena,
obstacles, goals, control and timeouts.

Lengths are metres and points are world ENU (x east, y north, z up). Every model refuses unknown
fields, NaN and infinities; the constraints on a field are its type. The sections whose fields
belong to other packages are those packages' types (:class:`gcs.formation.controller.Gains`,
:class:`gcs.estimation.EstimatorSettings`), and the telemetry link is in
:mod:`gcs.mission.telemetry`.
"""

from __future__ import annotations

from typing import Annotated, Literal
from urllib.parse import parse_qs, urlsplit

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from gcs.formation.obstacles import Box, Cylinder, Obstacle, Sphere
from gcs.formation.shapes import SHAPES
from gcs.mission.uris import check_link_uri
from links.registry import known_schemes, protocol_of

__all__ = [
    "ArenaSpec",
    "BoxSpec",
    "ControlSpec",
    "CylinderSpec",
    "DatumSpec",
    "FormationSpec",
    "GoalsSpec",
    "LinkURI",
    "NonNeg",
    "ObstacleSpec",
    "PosFloat",
    "SphereSpec",
    "TimeoutsSpec",
    "Vec2",
    "Vec3",
    "VehicleGrid",
    "VehicleSpec",
]


def _length(n: int, what: str) -> BeforeValidator:
    """Check that a point has ``n`` coordinates before pydantic reads them as numbers."""

    def check(v: object) -> object:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ValueError(f"expected {n} numbers {what} in metres")
        return v

    return BeforeValidator(check)


def _link_uri(v: str) -> str:
    """A link URI whose scheme is ``sim`` (a vehicle the service simulates) or a known link's."""
    if "://" not in v:
        raise ValueError("expected a link URI such as sim://, udpin://0.0.0.0:14540, "
                         "udp://127.0.0.1:19850 or radio://0/80/2M/E7E7E7E701")
    scheme = v.split("://", 1)[0].lower()
    schemes = ("sim", *known_schemes())
    if scheme not in schemes:
        raise ValueError(f"unknown link scheme {scheme}:// (expected one of "
                         f"{', '.join(s + '://' for s in schemes)})")
    if "origin" in parse_qs(urlsplit(v).query):
        # Several vehicles may share one URI: an origin belongs to each vehicle's entry.
        raise ValueError("?origin= is not a link option; give the vehicle's local origin as "
                         "origin: [x, y, z] in its entry (vehicles[].origin), or the arena's "
                         "geodetic datum as arena.datum: {lat, lon, alt}")
    check_link_uri(v)  # its syntax, as its link will read it
    return v


def is_mavlink(uri: str) -> bool:
    """Whether ``uri`` reaches a real MAVLink vehicle (udpin, udpout, tcp, serial)."""
    return protocol_of(uri) == "links.mavlink"


Vec3 = Annotated[tuple[float, float, float], _length(3, "[x, y, z]")]
Vec2 = Annotated[tuple[float, float], _length(2, "[x, y]")]
PosFloat = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
# Checked at load, so that a typo in a scheme is a mission error rather than a failed start.
LinkURI = Annotated[str, AfterValidator(_link_uri)]


class Section(BaseModel):
    """A section of the mission file: frozen, unknown fields, NaN and infinities refused (a NaN
    would pass every ``<`` check of the mission as false, an infinity would make the arena or a
    speed limit unbounded)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class VehicleSpec(Section):
    """One vehicle: its id, the link that reaches it and, for simulated ones, where it starts."""

    id: str = Field(min_length=1, description="The vehicle's name: unique in the mission, used "
                    "on the bus (swarm/<mission>/vehicle/<id>/...) and in the summary.")
    link: LinkURI = Field(
        default="sim://",
        description="The link URI that reaches the vehicle: sim:// (or sim://px4), "
                    "sim://ardupilot or sim://crazyflie for a vehicle the service simulates "
                    "itself; udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT or "
                    "serial:///dev/ttyUSB0?baud=57600 for MAVLink (?signing=KEYFILE signs); "
                    "radio://0/80/2M/E7E7E7E701 or udp://HOST:PORT for a Crazyflie.")
    system_id: int | None = Field(
        default=None, ge=1, le=255,
        description="The vehicle's MAVLink system id on its link (vehicles sharing a port are "
                    "told apart by it).")
    start: Vec3 | None = Field(
        default=None,
        description="Start position [x, y, z], m, world ENU: where a simulated vehicle starts; "
                    "for real MAVLink vehicles, where the first of them (the anchor) is taken "
                    "to stand when it first reports (unless the arena has a datum or it has an "
                    "origin), and what the pre-arm check compares the others with. Default: a "
                    "grid 0.5 m apart from 0.5 m off the arena's corner.")
    origin: Vec3 | None = Field(
        default=None,
        description="MAVLink vehicles only: world ENU position [x, y, z], m, of the vehicle's "
                    "local NED origin (its EKF origin), e.g. a motion-capture frame shared by "
                    "every vehicle; used as is.")
    sim: Literal["px4", "ardupilot", "crazyflie"] | None = Field(
        default=None,
        description="Under `gcs start --sim` (and `gcs sim --mission`): which simulated "
                    "vehicle stands in for the real link. Default: a Crazyflie for radio:// "
                    "and udp://, an ArduCopter-like vehicle for tcp:// (ArduPilot SITL's serial "
                    "ports), a PX4-like one for anything else.")

    @model_validator(mode="after")
    def _origin_for_mavlink_only(self) -> VehicleSpec:
        if self.system_id is None and is_mavlink(self.link):
            # Checked at load, not when gcs start opens the link: gcs simulate and gcs sim
            # would fly the mission anyway, with system ids of their own choosing.
            raise ValueError(f"system_id: a MAVLink vehicle ({self.link}) needs the system id "
                             "it sends with (its MAV_SYS_ID or SYSID_THISMAV, 1..254); add "
                             "system_id: N to its entry")
        if self.origin is not None and not is_mavlink(self.link):
            what = ("a simulated vehicle's local origin is where the simulator puts it (its "
                    "start)" if self.link.lower().startswith("sim://") else
                    "a Crazyflie reports positions in its positioning system's frame, which is "
                    "the world frame")
            raise ValueError(f"origin is for MAVLink vehicles (udpin://, udpout://, tcp://, "
                             f"serial://) only: {what}")
        if self.sim is not None:
            if self.link.lower().startswith("sim://"):
                raise ValueError(f"sim: {self.sim} is for vehicles with a real link; a sim:// "
                                 f"link names its kind itself (sim://{self.sim})")
            if (self.sim == "crazyflie") == is_mavlink(self.link):
                raise ValueError(f"sim: {self.sim} does not speak the protocol of {self.link}")
        return self


class VehicleGrid(Section):
    """Shorthand for many identical vehicles at rest on a grid (simulation)."""

    count: int = Field(ge=1, le=5000, description="How many vehicles.")
    link: LinkURI = Field(default="sim://",
                          description="The link URI every vehicle of the grid shares (system "
                                      "ids 1..255, repeating).")
    origin: Vec2 = Field(default=(0.5, 0.5), description="The first vehicle's [x, y], m.")
    spacing: PosFloat = Field(default=0.5, description="Distance between neighbours, m.")
    columns: int | None = Field(default=None, ge=1,
                                description="Vehicles per row (default: a square grid).")
    id_prefix: str = Field(default="uav",
                           description="The vehicles' ids are <id_prefix>1 .. <id_prefix>N.")

    def expand(self) -> list[VehicleSpec]:
        """The vehicles ``<prefix>1`` .. ``<prefix>N``, row by row on the floor (z = 0), with
        system ids 1..255 repeating."""
        cols = self.columns or int(np.ceil(np.sqrt(self.count)))
        out = []
        for k in range(self.count):
            r, c = divmod(k, cols)
            out.append(VehicleSpec(
                id=f"{self.id_prefix}{k + 1}", link=self.link, system_id=(k % 255) + 1,
                start=(self.origin[0] + c * self.spacing, self.origin[1] + r * self.spacing, 0.0),
            ))
        return out


class FormationSpec(Section):
    """The formation flown: a shape from :data:`gcs.formation.shapes.SHAPES`."""

    shape: str = Field(default="arrow",
                       description=f"The formation's shape: {', '.join(sorted(SHAPES))}.")
    spacing: PosFloat = Field(default=0.6,
                              description="d: the distance between neighbouring slots, m.")
    altitude: PosFloat = Field(default=1.0,
                               description="Flight altitude above the arena's floor, m (the "
                                           "take-off climbs to it).")

    @field_validator("shape")
    @classmethod
    def _known_shape(cls, v: str) -> str:
        if v not in SHAPES:
            raise ValueError(f"expected one of {', '.join(sorted(SHAPES))}")
        return v


class DatumSpec(Section):
    """The geodetic position of the world ENU origin (0, 0, 0): WGS84 latitude and longitude in
    degrees, altitude in metres AMSL (as GPS_GLOBAL_ORIGIN and HOME_POSITION report it)."""

    lat: Annotated[float, Field(ge=-90.0, le=90.0)] = Field(
        description="WGS84 latitude of world (0, 0, 0), degrees.")
    lon: Annotated[float, Field(ge=-180.0, le=180.0)] = Field(
        description="WGS84 longitude of world (0, 0, 0), degrees.")
    alt: Annotated[float, Field(ge=-1000.0, le=20000.0)] = Field(
        description="Altitude of world (0, 0, 0), m AMSL. Required: a wrong altitude would "
                    "shift every vehicle up or down by as much.")


class ArenaSpec(Section):
    """The room: an axis-aligned box from ``origin`` of ``size`` (m), optionally with walls,
    and optionally where it is on earth (``datum``: each MAVLink vehicle is then placed in the
    world from the origin it reports, relative to the datum)."""

    size: tuple[PosFloat, PosFloat, PosFloat] = Field(
        default=(6.0, 5.0, 2.0), description="The room's size along x, y and z, m.")
    origin: Vec3 = Field(default=(0.0, 0.0, 0.0),
                         description="The room's lowest corner [x, y, z], m, world ENU.")
    wall_influence: PosFloat = Field(
        default=0.4, description="The walls' radius of influence d0, m: how far from a wall, "
                                 "the floor or the ceiling its repulsion reaches.")
    walls: bool = Field(default=True,
                        description="Whether walls and ceiling repel the vehicles and count "
                                    "in the safety checks and the verdict (the floor always "
                                    "counts).")
    datum: DatumSpec | None = Field(
        default=None,
        description="Where world (0, 0, 0) is on earth; each MAVLink vehicle is then placed "
                    "from the origin it reports (docs/autopilots.md).")

    @property
    def lo(self) -> np.ndarray:
        """(3,) the lowest corner, m."""
        return np.asarray(self.origin, dtype=float)

    @property
    def hi(self) -> np.ndarray:
        """(3,) the highest corner, m."""
        return self.lo + np.asarray(self.size, dtype=float)

    def contains(self, p: Vec3 | np.ndarray, margin: float = 0.0) -> bool:
        """Whether point ``p`` (m) is inside the arena, at least ``margin`` (m) from its sides."""
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= self.lo + margin) and np.all(p <= self.hi - margin))


class SphereSpec(Section):
    type: Literal["sphere"] = Field(description="sphere")
    center: Vec3 = Field(description="The centre [x, y, z], m, world ENU.")
    radius: PosFloat = Field(description="The radius, m.")
    influence: PosFloat | None = Field(
        default=None, description="Its radius of influence d0, m (default: gains.d0).")

    def to_obstacle(self) -> Obstacle:
        return Sphere(self.center, self.radius, self.influence)


class BoxSpec(Section):
    type: Literal["box"] = Field(description="box (axis-aligned)")
    min: Vec3 = Field(description="The lowest corner [x, y, z], m, world ENU.")
    max: Vec3 = Field(description="The highest corner [x, y, z], m (above min on every axis).")
    influence: PosFloat | None = Field(
        default=None, description="Its radius of influence d0, m (default: gains.d0).")

    @model_validator(mode="after")
    def _order(self) -> BoxSpec:
        if any(a >= b for a, b in zip(self.min, self.max, strict=True)):
            raise ValueError(f"expected min < max on every axis, got min {list(self.min)}, "
                             f"max {list(self.max)}")
        return self

    def to_obstacle(self) -> Obstacle:
        return Box(self.min, self.max, self.influence)


class CylinderSpec(Section):
    """A vertical cylinder over the disc (``center``, ``radius``) from ``z_min`` to ``z_max``."""

    type: Literal["cylinder"] = Field(description="cylinder (vertical)")
    center: Vec2 = Field(description="The axis's [x, y], m, world ENU.")
    radius: PosFloat = Field(description="The radius, m.")
    z_min: float = Field(default=0.0, description="The bottom, m.")
    z_max: float = Field(default=1e9, description="The top, m (default: unbounded).")
    influence: PosFloat | None = Field(
        default=None, description="Its radius of influence d0, m (default: gains.d0).")

    def to_obstacle(self) -> Obstacle:
        return Cylinder(self.center, self.radius, self.z_min, self.z_max, self.influence)


ObstacleSpec = Annotated[SphereSpec | BoxSpec | CylinderSpec, Field(discriminator="type")]


class GoalsSpec(Section):
    """The goals the formation's barycenter flies to, in order or in a seeded random order."""

    points: list[Vec3] = Field(
        min_length=1, description="The goals, [x, y, z] m each, world ENU; a goal's z is the "
                                  "altitude flown to it.")
    order: Literal["sequence", "random"] = Field(
        default="sequence", description="sequence: the file's order; random: a permutation "
                                        "drawn from seed.")
    seed: int = Field(default=0, description="Seed of the random order.")
    tolerance: PosFloat = Field(default=0.3, description="A goal is reached when the "
                                                         "barycenter is this close to it, m.")
    timeout_s: PosFloat = Field(default=120.0, description="Time allowed to reach each goal "
                                                           "before the mission aborts, s.")

    def order_indices(self) -> list[int]:
        """Indices into ``points`` in the order they are flown (a seeded permutation for
        ``random``)."""
        if self.order == "random":
            return [int(i) for i in np.random.default_rng(self.seed).permutation(len(self.points))]
        return list(range(len(self.points)))

    def ordered(self) -> list[np.ndarray]:
        """The goals in the order they are flown (a seeded permutation for ``random``)."""
        return [np.asarray(self.points[i], dtype=float) for i in self.order_indices()]


class ControlSpec(Section):
    """The control loop: its rate and how slots are allocated (Eq. (3))."""

    rate_hz: Annotated[float, Field(gt=0, le=1000)] = Field(
        default=20.0, description="The control loop's rate, Hz.")
    allocation: Literal["lap", "ilp"] = Field(
        default="lap", description="The solver of Eq. (3): lap (linear assignment) or ilp (the "
                                   "paper's integer program); both exact.")
    hysteresis_m2: NonNeg = Field(
        default=1e-3, description="A new allocation replaces the current one only if it is "
                                  "cheaper by more than this, m^2 (no flip-flop between ties).")
    dense_limit: int = Field(
        default=64, ge=2, description="Up to this many vehicles every pair is a neighbour; "
                                      "above it neighbourhoods are bounded (O(N log N)).")
    slot_neighbours: int = Field(
        default=8, ge=2, description="Above dense_limit: the nearest slots of a vehicle's slot "
                                     "that are its neighbours (plus every vehicle within "
                                     "1.5 d).")
    # An exact assignment of ~1000 vehicles far from their slots takes longer than a 50 Hz step.
    offloop_allocation_above: int = Field(
        default=200, ge=1,
        description="Above this many vehicles, gcs start solves Eq. (3) in a worker thread off "
                    "the control loop, which keeps the last allocation until the new one lands.")


class TimeoutsSpec(Section):
    connect_s: PosFloat = Field(default=30.0, description="Every vehicle connected and "
                                                          "healthy before this, or the mission "
                                                          "aborts, s.")
    vehicle_lost_s: PosFloat = Field(default=1.0, description="A vehicle silent this long "
                                                              "leaves the formation, s.")
    rejoin: bool = Field(default=False, description="A lost vehicle that comes back rejoins "
                                                    "the formation (false: it is told to land).")
    takeoff_s: PosFloat = Field(default=20.0, description="Time allowed for the take-off, s.")
    land_s: PosFloat = Field(default=20.0, description="Time allowed for the landing, s.")

