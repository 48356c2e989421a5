"""The bus key space: where every message lives, under one configurable prefix.

Layout (``P`` is the prefix, by default ``swarm/<mission>``)::

    P/vehicle/<id>/state      vehicle state, published by a link bridge (latest value)
    P/vehicle/<id>/setpoint   velocity set point, published by the planner (latest value)
    P/vehicle/<id>/cmd        command queryable served by the link bridge (acknowledged)
    P/vehicle/<id>/alive      liveliness token held by the link bridge serving the vehicle
    P/link/<name>             liveliness token of one link bridge process
    P/batch/<name>/state      every vehicle's state of link bridge <name>, binary (gcs.bus.batch)
    P/batch/<name>/setpoint   the planner's set points for bridge <name>'s vehicles, binary
    P/status                  swarm status, published by the planner
    P/status/query            status queryable served by the planner
    P/goal                    a new live goal
    P/land                    land-everyone request
    P/events                  vehicle lost/back, failsafes, duplicate ids
    P/mission/query           mission geometry queryable served by the planner (arena, goals)

Identifiers that become key chunks (vehicle ids, mission names, bridge names) are restricted to
``[A-Za-z0-9_.-]`` so that no id can smuggle a ``/`` or a wildcard into a key expression.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["IDENT_PATTERN", "KeySpace", "validate_ident"]

IDENT_PATTERN = r"^[A-Za-z0-9_.\-]{1,64}$"
_IDENT = re.compile(IDENT_PATTERN)


def validate_ident(value: str, what: str = "identifier") -> str:
    """Return ``value`` if it can be one key chunk, else raise ValueError naming ``what``."""
    if not isinstance(value, str) or not _IDENT.match(value):
        raise ValueError(f"invalid {what} {value!r}: expected 1-64 characters from [A-Za-z0-9_.-]")
    return value


@dataclass(frozen=True)
class KeySpace:
    """Key builders for one mission's bus. ``prefix`` is one or more ``/``-separated chunks."""

    prefix: str = "swarm/default"

    def __post_init__(self) -> None:
        chunks = self.prefix.split("/")
        for c in chunks:
            validate_ident(c, f"key prefix chunk in {self.prefix!r}")

    @classmethod
    def for_mission(cls, mission: str, root: str = "swarm") -> KeySpace:
        return cls(f"{root}/{validate_ident(mission, 'mission name')}")

    # per vehicle
    def state(self, vehicle_id: str) -> str:
        return f"{self.prefix}/vehicle/{validate_ident(vehicle_id, 'vehicle id')}/state"

    def setpoint(self, vehicle_id: str) -> str:
        return f"{self.prefix}/vehicle/{validate_ident(vehicle_id, 'vehicle id')}/setpoint"

    def cmd(self, vehicle_id: str) -> str:
        return f"{self.prefix}/vehicle/{validate_ident(vehicle_id, 'vehicle id')}/cmd"

    def alive(self, vehicle_id: str) -> str:
        return f"{self.prefix}/vehicle/{validate_ident(vehicle_id, 'vehicle id')}/alive"

    # wildcards over every vehicle
    @property
    def all_states(self) -> str:
        return f"{self.prefix}/vehicle/*/state"

    @property
    def all_setpoints(self) -> str:
        return f"{self.prefix}/vehicle/*/setpoint"

    @property
    def all_alive(self) -> str:
        return f"{self.prefix}/vehicle/*/alive"

    # swarm-wide
    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def status_query(self) -> str:
        return f"{self.prefix}/status/query"

    @property
    def mission_query(self) -> str:
        return f"{self.prefix}/mission/query"

    @property
    def goal(self) -> str:
        return f"{self.prefix}/goal"

    @property
    def land(self) -> str:
        return f"{self.prefix}/land"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    def link(self, name: str) -> str:
        return f"{self.prefix}/link/{validate_ident(name, 'link bridge name')}"

    # batches, one pair per link bridge (gcs.bus.batch)
    def state_batch(self, link: str) -> str:
        return f"{self.prefix}/batch/{validate_ident(link, 'link bridge name')}/state"

    def setpoint_batch(self, link: str) -> str:
        return f"{self.prefix}/batch/{validate_ident(link, 'link bridge name')}/setpoint"

    @property
    def all_state_batches(self) -> str:
        return f"{self.prefix}/batch/*/state"

    def batch_link_of(self, key: str) -> str | None:
        """The link name in ``P/batch/<name>/<leaf>``, or None if ``key`` is not such a key."""
        return self._name_in(key, "batch")

    @property
    def all_links(self) -> str:
        return f"{self.prefix}/link/*"

    def vehicle_id_of(self, key: str) -> str | None:
        """The vehicle id in ``P/vehicle/<id>/<leaf>``, or None if ``key`` is not such a key."""
        return self._name_in(key, "vehicle")

    def _name_in(self, key: str, kind: str) -> str | None:
        """``<name>`` of ``P/<kind>/<name>/<leaf>`` (a valid identifier), else None."""
        head = f"{self.prefix}/{kind}/"
        if not key.startswith(head):
            return None
        rest = key[len(head) :].split("/")
        if len(rest) != 2 or not _IDENT.match(rest[0]):
            return None
        return rest[0]

    def link_name_of(self, key: str) -> str | None:
        head = f"{self.prefix}/link/"
        if not key.startswith(head):
            return None
        name = key[len(head) :]
        return name if _IDENT.match(name) else None
