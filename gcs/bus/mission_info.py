"""``P/mission/query``: the mission's geometry, for whoever draws it (``gcs web``).

The planner serves one :class:`MissionInfo`, built once from the mission it flies
(:meth:`MissionInfo.from_mission`): the arena box and whether its walls repel, the obstacles, the
mission's goals in flight order, the vehicle ids, the formation and the safety distances the
flight keeps. A step log's header (``gcs.flight.steplog.mission_header``) carries the same
geometry; :meth:`MissionInfo.from_header` reads it, so that a replay draws what a live view draws.

Units: m, world ENU. The message is a :class:`~gcs.bus.schema.BusMessage` like every other
payload (``"v": 1``, ``"type": "mission_info"``), decoded strictly by
:func:`gcs.bus.schema.decode`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from gcs.bus.keys import KeySpace
from gcs.bus.queries import ask, drop_query
from gcs.bus.schema import (
    MAX_SWARM_PAYLOAD_BYTES,
    BusMessage,
    Coord,
    Ident,
    Metres,
    Name,
    PayloadError,
    Position,
    Seconds,
    decode,
    encode,
)
from gcs.bus.session import SessionOptions, open_session_async, undeclare

__all__ = [
    "BoxInfo",
    "CylinderInfo",
    "MissionInfo",
    "MissionInfoService",
    "MissionInfoUnavailable",
    "ObstacleInfo",
    "SphereInfo",
    "query_mission_info",
]

log = logging.getLogger(__name__)

_MAX_COORD_M = 1.0e6


class _Shape(BaseModel):
    """An obstacle; ``influence_m`` its repulsion's reach d0 (None: the gains' d0), m."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    influence_m: Metres | None = None


class SphereInfo(_Shape):
    kind: Literal["sphere"] = "sphere"
    center: Position
    radius: Metres


class BoxInfo(_Shape):
    kind: Literal["box"] = "box"
    min: Position
    max: Position


class CylinderInfo(_Shape):
    """A vertical cylinder over the disc (``center`` x y, ``radius``) from ``z_min`` to
    ``z_max`` (clipped to the wire's bounds: a mission's "no top" is 1e9 m)."""

    kind: Literal["cylinder"] = "cylinder"
    center: tuple[Coord, Coord]
    radius: Metres
    z_min: Coord = 0.0
    z_max: Coord = _MAX_COORD_M


ObstacleInfo = Annotated[SphereInfo | BoxInfo | CylinderInfo, Field(discriminator="kind")]


class MissionInfo(BusMessage):
    """The geometry a view of the mission needs, m world ENU.

    ``arena_lo`` / ``arena_hi``: the room's corners; ``walls``: whether the walls repel (the
    wall distance is watched either way); ``goals``: the mission's goals in flight order;
    ``goal_tolerance_m``: the barycenter's distance at which a goal counts as reached;
    ``min_separation_m``, ``obstacle_margin_m``, ``wall_margin_m``: the safety distances
    (the ``safety:`` section); ``spacing_m`` / ``altitude_m`` / ``shape``: the formation.
    """

    TYPE: ClassVar[str] = "mission_info"
    MAX_BYTES: ClassVar[int] = MAX_SWARM_PAYLOAD_BYTES
    type: Literal["mission_info"] = "mission_info"
    mission: Name = ""
    vehicle_ids: Annotated[tuple[Ident, ...], Field(max_length=10_000)] = ()
    arena_lo: Position
    arena_hi: Position
    walls: bool = True
    obstacles: Annotated[list[ObstacleInfo], Field(max_length=1000)] = Field(default_factory=list)
    goals: Annotated[list[Position], Field(max_length=10_000)] = Field(default_factory=list)
    goal_tolerance_m: Metres = 0.3
    min_separation_m: Metres = 0.2
    obstacle_margin_m: Metres = 0.1
    wall_margin_m: Metres = 0.1
    shape: Name = ""
    spacing_m: Metres | None = None
    altitude_m: Metres | None = None
    sent_s: Seconds = 0.0

    @classmethod
    def from_mission(cls, mission: Any, sent_s: float = 0.0) -> MissionInfo:
        """The geometry of ``mission``, a :class:`gcs.mission.Mission` (read by its fields:
        the bus may not import the mission package, which brings the formation maths).

        Raises pydantic's ValidationError for values beyond the wire's bounds (a 2 km arena's
        far corner: not a mission anyone flies).
        """
        safety = mission.safety
        return cls(
            mission=mission.name[:64],
            vehicle_ids=tuple(v.id for v in mission.vehicle_list()),
            arena_lo=_pos(mission.arena.lo),
            arena_hi=_pos(mission.arena.hi),
            walls=mission.arena.walls,
            obstacles=[_obstacle(o.model_dump()) for o in mission.obstacles],
            goals=[_pos(g) for g in mission.flight_goals()],
            goal_tolerance_m=mission.goals.tolerance,
            min_separation_m=safety.min_separation_m,
            obstacle_margin_m=safety.obstacle_margin_m,
            wall_margin_m=safety.wall_margin_m,
            shape=str(mission.formation.shape)[:64],
            spacing_m=mission.formation.spacing,
            altitude_m=mission.formation.altitude,
            sent_s=sent_s,
        )

    @classmethod
    def from_header(cls, header: Mapping[str, Any]) -> MissionInfo:
        """The geometry in a step log's header (``gcs.flight.steplog.mission_header``).

        A header has no ``safety`` section unless its writer added one: the defaults of the
        ``safety:`` section then stand. Raises ValueError (pydantic's ValidationError
        included) for a header that does not describe an arena.
        """
        arena = header.get("arena")
        if not isinstance(arena, Mapping) or "lo" not in arena or "hi" not in arena:
            raise ValueError("the log's header has no arena")
        formation = header.get("formation") if isinstance(header.get("formation"), Mapping) else {}
        safety = header.get("safety") if isinstance(header.get("safety"), Mapping) else {}
        extra: dict[str, Any] = {
            k: safety[k] for k in ("min_separation_m", "obstacle_margin_m", "wall_margin_m")
            if isinstance(safety.get(k), int | float)
        }
        return cls(
            mission=str(header.get("mission", ""))[:64],
            vehicle_ids=tuple(str(v) for v in header.get("vehicle_ids", ())),
            arena_lo=_pos(arena["lo"]),
            arena_hi=_pos(arena["hi"]),
            walls=bool(arena.get("walls", True)),
            obstacles=[_obstacle(o) for o in header.get("obstacles", ()) if isinstance(o, Mapping)],
            goals=[_pos(g) for g in header.get("goals", ())],
            shape=str(formation.get("shape", ""))[:64],
            spacing_m=formation.get("spacing"),
            altitude_m=formation.get("altitude"),
            **extra,
        )


def _pos(v: Any) -> tuple[float, float, float]:
    a = [float(x) for x in v]
    if len(a) != 3:
        raise ValueError(f"expected a point x, y, z, got {v!r}")
    return (a[0], a[1], a[2])


def _obstacle(o: Mapping[str, Any]) -> SphereInfo | BoxInfo | CylinderInfo:
    """One obstacle from its mission-file form (``ObstacleSpec.model_dump()``)."""
    kind = o.get("type")
    influence = o.get("influence")
    if kind == "sphere":
        return SphereInfo(center=_pos(o["center"]), radius=float(o["radius"]),
                          influence_m=influence)
    if kind == "box":
        return BoxInfo(min=_pos(o["min"]), max=_pos(o["max"]), influence_m=influence)
    if kind == "cylinder":
        c = [float(x) for x in o["center"]]
        return CylinderInfo(
            center=(c[0], c[1]),
            radius=float(o["radius"]),
            z_min=max(-_MAX_COORD_M, float(o.get("z_min", 0.0))),
            z_max=min(_MAX_COORD_M, float(o.get("z_max", _MAX_COORD_M))),
            influence_m=influence,
        )
    raise ValueError(f"unknown obstacle type {kind!r}")


class MissionInfoService:
    """Answers ``P/mission/query`` with one :class:`MissionInfo` (encoded once)."""

    def __init__(self, session: zenoh.Session, keys: KeySpace, info: MissionInfo) -> None:
        self._session = session
        self.keys = keys
        self.info = info
        self._payload = encode(info)
        self._queryable: zenoh.Queryable | None = None
        self.answered = 0

    async def start(self) -> None:
        self._queryable = self._session.declare_queryable(self.keys.mission_query, self._on_query)

    async def close(self) -> None:
        undeclare(self._queryable)
        self._queryable = None

    def _on_query(self, query: zenoh.Query) -> None:
        # Immutable answer: replied from zenoh's thread, no loop needed.
        try:
            query.reply(self.keys.mission_query, self._payload,
                        encoding=zenoh.Encoding.APPLICATION_JSON)
            self.answered += 1
        except Exception as e:  # the querier gave up, or the session is closing
            log.debug("mission info reply not sent: %s", e)
        finally:
            drop_query(query)


class MissionInfoUnavailable(RuntimeError):
    """No planner answered ``P/mission/query`` with a readable :class:`MissionInfo`."""


async def query_mission_info(
    options: SessionOptions | None,
    keys: KeySpace,
    *,
    timeout_s: float = 3.0,
    session: zenoh.Session | None = None,
) -> MissionInfo:
    """The planner's :class:`MissionInfo`; raises :class:`MissionInfoUnavailable`.

    A given ``session`` is used and left open; otherwise one is opened from ``options``.
    """
    own = session is None
    s = session if session is not None else await open_session_async(options)
    try:
        replies = await ask(s, keys.mission_query, timeout_s)
    finally:
        if own:
            await asyncio.to_thread(s.close)
    errors: list[str] = []
    for r in replies:
        if r.ok is not None:
            try:
                return decode(r.ok.payload.to_bytes(), MissionInfo)
            except PayloadError as e:
                errors.append(f"unreadable mission info: {e}")
        else:
            errors.append(r.err.payload.to_string()[:200])  # type: ignore[union-attr]
    if errors:
        raise MissionInfoUnavailable("; ".join(errors))
    raise MissionInfoUnavailable(f"no planner answered on {keys.mission_query}")

