"""Which vehicles the planner still waits for, by shard: the connect phase's report when a
swarm is served by several link processes (``gcs link --vehicles uav1..uav250``).

A vehicle whose state has come is grouped under the link process that published it (its
state's ``source``, the bridge's name); one never heard is grouped under its mission link URI
(the vehicles of one radio or one ``udpin://`` port, which one link process serves), since no
process has claimed it yet. Each group is written as a slice (``uav251..uav500``), so a shard
that never started is one line, not 250 names:

    connect: timed out after 120 s waiting for 260 of 1000 vehicles: not heard from any link
    process: uav251..uav500 (250; link udpin://127.0.0.1:14601); from link process shard-0:
    uav3,uav17 (2) ...

Pure functions; the handles are read, never called into.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from gcs.mission import Mission
from gcs.mission.slices import compact

__all__ = ["missing_by_shard", "shard_of", "waiting_message"]


def shard_of(handle: object) -> str | None:
    """The link process a vehicle's newest state came from (``state.source`` of a bus handle),
    or None: never heard, or not a bus vehicle."""
    state = getattr(handle, "state", None)
    source = getattr(state, "source", None)
    return source if isinstance(source, str) and source else None


def missing_by_shard(mission: Mission, missing: Sequence[str],
                     source: Callable[[str], str | None]) -> list[tuple[str, list[str]]]:
    """``missing`` grouped as (label, ids in mission order): first the vehicles no link
    process has published, one group per mission link URI, then one group per link process."""
    order = {v.id: k for k, v in enumerate(mission.vehicle_list())}
    link = {v.id: v.link for v in mission.vehicle_list()}
    unheard: dict[str, list[str]] = {}
    heard: dict[str, list[str]] = {}
    for vid in sorted(missing, key=lambda v: order.get(v, len(order))):
        name = source(vid)
        if name is None:
            unheard.setdefault(link.get(vid, "?"), []).append(vid)
        else:
            heard.setdefault(name, []).append(vid)
    groups = [(f"not heard from any link process (link {uri})", ids)
              for uri, ids in unheard.items()]
    groups += [(f"from link process {name}", ids) for name, ids in sorted(heard.items())]
    return groups


def waiting_message(phase: str, timeout_s: float, mission: Mission, missing: Sequence[str],
                    handles: Mapping[str, object],
                    why: Mapping[str, str] | None = None) -> str:
    """One line: how many vehicles the phase still waits for, by shard, each group as a slice,
    with ``why`` (a diagnosis of one vehicle of the group, if given) after it."""
    total = len(mission.vehicle_list())
    parts = []
    for label, ids in missing_by_shard(mission, missing, lambda v: shard_of(handles.get(v))):
        told = next((v for v in ids if why and why.get(v)), None)
        said = f"; {told}: {why[told]}" if why and told else ""
        parts.append(f"{label}: {compact(ids)} ({len(ids)}{said})")
    return (f"{phase}: timed out after {timeout_s:g} s waiting for {len(missing)} of {total} "
            f"vehicles: " + "; ".join(parts))
