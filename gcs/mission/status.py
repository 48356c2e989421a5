"""The vocabulary of a mission in flight: its phases, its events, its status and its summary.

One definition shared by the flight code (which produces them), the bus (which carries them: the
wire form is :class:`gcs.bus.schema.SwarmStatus` and :class:`gcs.bus.schema.BusEvent`, mapped
once in the bus adapter) and the command line (which shows them). It sits in the mission layer
so that the bus can use it without importing the flight code.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields

__all__ = ["LARGE_SWARM_STATUS_N", "LARGE_SWARM_STATUS_PERIOD_S", "LiveGoal", "LiveGoalOutcome",
           "MissionEvent", "MissionStatus", "MissionSummary", "Phase", "SafetyViolation",
           "VehicleOutcome"]

# From this many vehicles the live status goes out at 5 Hz, not every control step (the
# planner, gcs.app.service.status_period), and the web view refreshes its vehicle rows as often.
LARGE_SWARM_STATUS_N = 200
LARGE_SWARM_STATUS_PERIOD_S = 0.2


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
    SAFETY_FALLBACK = "safety_fallback"  # the filter's constraints could not all be met
    SAFETY_BREACH = "safety_breach"  # a safety distance was broken (the first time)

    @property
    def is_failsafe(self) -> bool:
        """An event the operator must see as a failsafe (bus ``failsafe`` events)."""
        return self in (MissionEvent.MISSION_ABORTED, MissionEvent.LAND_TIMEOUT,
                        MissionEvent.COMMAND_FAILED, MissionEvent.INTERRUPTED,
                        MissionEvent.SAFETY_FALLBACK, MissionEvent.SAFETY_BREACH)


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
    # Nearest obstacle surface / room face (walls and ceiling) over the vehicles, now and over
    # the run so far, m; None with no obstacle (or before the first control step).
    obstacle_distance_m: float | None = None
    lowest_obstacle_distance_m: float | None = None
    wall_distance_m: float | None = None
    lowest_wall_distance_m: float | None = None
    allocation: dict[str, int] = field(default_factory=dict)  # vehicle id -> slot
    # vehicle id -> the slot's position it steers towards now, m world ENU
    slots: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    message: str = ""
    # Who sent the goal flown now: "" for a goal of the mission file, else the live goal's
    # sender ("live" when it gave none); goal_index then counts the mission goals passed.
    goal_source: str = ""


@dataclass(frozen=True)
class VehicleOutcome:
    """One vehicle at the end of a live run, as last heard (``armed``/``landed`` None: never
    heard). ``lost``: it was not heard at the end (silent for the link's timeout); ``silent_s``
    how long before the end it was last heard, s (None: never heard)."""

    armed: bool | None
    landed: str | None  # links.base.LandedState value
    lost: bool = False
    silent_s: float | None = None

    @property
    def down(self) -> bool:
        """Last heard disarmed and not in the air (some autopilots never say they landed)."""
        return self.armed is False and self.landed in ("on_ground", "unknown")

    def describe(self) -> str:
        """How it ended, for the operator: ``never heard``, ``landed and disarmed``, ``lost
        in the air, armed, last heard 12.3 s before the end``..."""
        if self.armed is None:
            return "never heard"
        where = {"on_ground": "on the ground", "in_air": "in the air",
                 "taking_off": "taking off", "landing": "landing"}.get(self.landed or "",
                                                                      "landed state unknown")
        heard = ("" if self.silent_s is None
                 else f", last heard {self.silent_s:.1f} s before the end")
        if self.down:
            return "landed and disarmed" + (f", then silent{heard}" if self.lost else "")
        text = f"{where}, {'armed' if self.armed else 'disarmed'}"
        return f"lost {text}{heard}" if self.lost else text

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"armed": self.armed, "landed": self.landed}
        if self.lost:
            out["lost"] = True
            out["silent_s"] = self.silent_s
        return out


@dataclass(frozen=True)
class SafetyViolation:
    """The first time a run broke a safety distance (``safety:`` section of the mission).

    ``kind`` is ``separation`` (two vehicles: ``vehicles`` names both), ``obstacle`` (one
    vehicle and ``obstacle``, the index in the mission's ``obstacles``) or ``wall`` (one vehicle
    and a room face). ``distance_m`` is how close it came at that step, ``limit_m`` the distance
    it had to keep, ``t_s`` the run time of the step, s.
    """

    t_s: float
    kind: str
    vehicles: tuple[str, ...]
    distance_m: float
    limit_m: float
    obstacle: int | None = None

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"t_s": self.t_s, "kind": self.kind,
                                  "vehicles": list(self.vehicles),
                                  "distance_m": self.distance_m, "limit_m": self.limit_m}
        if self.obstacle is not None:
            out["obstacle"] = self.obstacle
        return out

    def describe(self) -> str:
        """One line for the operator, e.g. ``uav1 and uav2 came 0.12 m apart (limit 0.2 m)
        at t = 3.4 s``."""
        if self.kind == "separation":
            who = " and ".join(self.vehicles) + " came"
            what = "apart"
        elif self.kind == "obstacle":
            who = f"{self.vehicles[0]} came"
            what = f"from obstacles.{self.obstacle}"
        else:
            who = f"{self.vehicles[0]} came"
            what = "from a wall"
        return (f"{who} {self.distance_m:.3f} m {what} (limit {self.limit_m:g} m) "
                f"at t = {self.t_s:.1f} s")


class LiveGoalOutcome(str, enum.Enum):
    """What became of one live goal (``gcs goal``)."""

    REFUSED = "refused"  # failed the checks a mission goal meets at load: never flown
    PENDING = "pending"  # accepted, not taken yet (flown from the next control step)
    FLYING = "flying"  # the swarm is flying to it
    REACHED = "reached"
    REPLACED = "replaced"  # a newer live goal took its place before it was reached
    NOT_REACHED = "not reached"  # the run ended (landing, failure, Ctrl-C) before it was reached
    NOT_FLOWN = "not flown"  # accepted, but the goals were over before it could be taken


@dataclass(frozen=True)
class LiveGoal:
    """One live goal as the planner received it, and what became of it.

    ``number`` counts the live goals of the run from 1, in the order received; ``position`` m
    world ENU; ``sender`` is who the goal message says sent it (``gcs goal --sender``; the bus's
    access control decides who may send at all); ``received_s`` the planner's UNIX time when it
    was decided on; ``reason`` why it was refused ("" if accepted). ``flown_from_s`` and
    ``reached_s`` are run times (s, as ``duration_s``), None if it never got there.
    ``replaced`` names what it displaced when flown: ``mission goal K`` (K counts the mission's
    goals in flight order from 1, and that goal is not flown), ``live goal K``, or "" (flown after
    the mission's goals).
    """

    number: int
    position: tuple[float, float, float]
    sender: str
    received_s: float
    accepted: bool
    reason: str = ""
    outcome: LiveGoalOutcome = LiveGoalOutcome.PENDING
    flown_from_s: float | None = None
    reached_s: float | None = None
    replaced: str = ""

    @property
    def reached(self) -> bool:
        return self.outcome is LiveGoalOutcome.REACHED

    def label(self) -> str:
        """``live goal 2 [1, 2, 1] from alice@ops``: how messages name it."""
        where = "[" + ", ".join(f"{round(v, 3) + 0.0:g}" for v in self.position) + "]"
        return f"live goal {self.number} {where} from {self.sender or 'an unnamed sender'}"

    def as_dict(self) -> dict[str, object]:
        return {"number": self.number, "position": list(self.position), "sender": self.sender,
                "received_s": self.received_s, "accepted": self.accepted, "reason": self.reason,
                "outcome": self.outcome.value, "reached": self.reached,
                "flown_from_s": self.flown_from_s, "reached_s": self.reached_s,
                "replaced": self.replaced}


@dataclass(frozen=True)
class MissionSummary:
    """The ``--summary`` record of one run. Distances in metres, times in seconds; ``None``
    where a figure was never measured (e.g. no obstacle). :meth:`as_dict` is the JSON form.

    ``goals_total`` and ``goals_reached`` count the mission file's goals only;
    ``mission_goals_skipped`` those that live goals replaced before they were reached (never
    flown). ``completed`` is true only when every mission goal was reached and (live runs)
    every vehicle ended landed and disarmed: a run whose live goals replaced some is not
    completed, whatever it reached, nor one that lost a vehicle in the air. ``outcome`` says
    how the run ended in one phrase (:data:`OUTCOMES`); ``live_goals`` lists every live goal
    received, accepted or refused (:class:`LiveGoal`); ``interrupted`` is true when Ctrl-C (or
    SIGTERM) stopped the run, after everyone was told to land.

    ``safe`` is the safety verdict: no separation, obstacle or wall margin of the mission's
    ``safety`` section was broken (``first_violation`` says when and by whom, if one was).
    ``vehicles_final`` is a live run's (``gcs start``); ``wall_clock_s``, ``speedup``,
    ``control_rate_hz`` and ``dynamics_hz`` are a fast-time run's (``gcs simulate``).
    """

    vehicles: int
    goals_total: int
    goals_reached: int
    completed: bool
    duration_s: float
    min_separation_m: float | None
    min_obstacle_distance_m: float | None
    min_wall_distance_m: float | None
    final_formation_error_m: float | None
    reallocations: int
    distance_flown_m: float
    vehicles_lost: tuple[str, ...] = ()
    failure: str | None = None
    safe: bool = True
    first_violation: SafetyViolation | None = None
    outcome: str = ""
    mission_goals_skipped: int = 0
    live_goals: tuple[LiveGoal, ...] = ()
    interrupted: bool = False
    vehicles_final: dict[str, VehicleOutcome] | None = None
    wall_clock_s: float | None = None
    speedup: float | None = None
    control_rate_hz: float | None = None
    dynamics_hz: float | None = None

    def as_dict(self) -> dict[str, object]:
        """The JSON form: every figure, and the live or fast-time fields that were set."""
        out: dict[str, object] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _OPTIONAL_FIELDS and value is None:
                continue
            if f.name == "vehicles_lost":
                value = list(value)
            elif f.name == "live_goals":
                value = [g.as_dict() for g in value]
            elif f.name == "first_violation":
                value = None if value is None else value.as_dict()
            elif f.name == "vehicles_final":
                value = {vid: o.as_dict() for vid, o in value.items()}
            out[f.name] = value
        return out


# MissionSummary.outcome: how a run ended.
OUTCOMES = {
    "completed": "every goal of the mission was reached",
    "live goals": "live goals replaced some of the mission's goals; the last goal flown was "
                  "reached",
    "landed before the last goal": "an operator asked everyone to land",
    "not all landed": "the goals were flown, but a vehicle did not end landed and disarmed (lost "
                      "in the air, still armed: vehicles_final says which and how)",
    "vehicles left": "the goals were flown, but a vehicle left the formation by itself (its "
                     "autopilot or link landed or disarmed it in flight: vehicles_lost names "
                     "it, its vehicle_lost event says why)",
    "refused": "nothing took off: vehicles not heard in time, the preflight check refused the "
               "start positions, or a vehicle refused to arm (failure says why)",
    "failed": "the mission was aborted after take-off (failure says why)",
    "interrupted": "Ctrl-C or SIGTERM: everyone was told to land",
}

_OPTIONAL_FIELDS = ("vehicles_final", "wall_clock_s", "speedup", "control_rate_hz", "dynamics_hz")
