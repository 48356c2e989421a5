"""The vocabulary of a mission in flight: its phases, its events and its status.

One definition shared by the flight code (which produces them), the bus (which carries them: the
wire form is :class:`gcs.bus.schema.SwarmStatus` and :class:`gcs.bus.schema.BusEvent`, mapped
once in the bus adapter) and the command line (which shows them). It sits in the mission layer
so that the bus can use it without importing the flight code.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

__all__ = ["MissionEvent", "MissionStatus", "Phase"]


class Phase(str, enum.Enum):
    CONNECT = "connect"
    ARM = "arm"
    TAKEOFF = "takeoff"
    GOALS = "goals"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


class MissionEvent(str, enum.Enum):
    """What the supervisor reports as it happens (the step log's ``event`` records)."""

    VEHICLE_LOST = "vehicle_lost"  # left the formation (silent, or its track ended)
    VEHICLE_BACK = "vehicle_back"  # heard again after being lost
    GOAL = "goal"  # a live goal is flown from now on
    GOAL_REACHED = "goal_reached"
    LAND_REQUESTED = "land_requested"  # an operator asked everyone to land
    COMMAND_FAILED = "command_failed"  # a vehicle refused a command, or never answered
    MISSION_ABORTED = "mission_aborted"
    LAND_TIMEOUT = "land_timeout"  # landing did not finish in time
    INTERRUPTED = "interrupted"  # cancelled (Ctrl-C): everyone is landed first

    @property
    def is_failsafe(self) -> bool:
        """An event the operator must see as a failsafe (bus ``failsafe`` events)."""
        return self in (MissionEvent.MISSION_ABORTED, MissionEvent.LAND_TIMEOUT,
                        MissionEvent.COMMAND_FAILED, MissionEvent.INTERRUPTED)


@dataclass(frozen=True)
class MissionStatus:
    """What the live display, the bus status publisher and the status query show.

    Distances in metres; ``None`` where nothing is known yet.
    """

    mission: str = ""
    phase: Phase = Phase.CONNECT
    goal_index: int = 0
    goals_total: int = 0
    goal: tuple[float, float, float] | None = None  # m, world ENU
    connected: tuple[str, ...] = ()
    active: tuple[str, ...] = ()  # flying in the formation
    lost: tuple[str, ...] = ()
    formation_error_m: float | None = None
    min_separation_m: float | None = None  # now
    lowest_separation_m: float | None = None  # over the run so far
    allocation: dict[str, int] = field(default_factory=dict)  # vehicle id -> slot
    message: str = ""
