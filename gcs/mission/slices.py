"""Slices of a mission's vehicles: ``uav1..uav250``, ``a,b,c`` and mixes (``uav1..uav10,uav20``).

One mission file drives several ``gcs sim`` and ``gcs link`` processes, each serving a slice
(a *shard*) of its vehicles; :func:`select` turns the ``--vehicles`` text into the ids it names,
in the mission's order, and :func:`compact` is the inverse the reports use (the ids of a shard
written back as ranges).

A range ``PREFIXa..PREFIXb`` covers the ids ``PREFIXa``, ``PREFIXa+1`` ... ``PREFIXb`` with a
common prefix and a decimal suffix (without leading zeros, as a grid's ids are); a range may
skip ids the mission does not have, but a range that names none of them is an error, and so is
a plain id the mission does not have. Pure functions; ``ValueError`` with one line naming what
is wrong.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

__all__ = ["compact", "parse_slice", "select"]

_NUMBERED = re.compile(r"^(?P<prefix>.*?)(?P<n>[1-9][0-9]*|0)$")


def _split(vehicle_id: str) -> tuple[str, int] | None:
    """(prefix, number) of an id with a numeric suffix, or None."""
    m = _NUMBERED.match(vehicle_id)
    return (m["prefix"], int(m["n"])) if m else None


def parse_slice(text: str) -> list[str | tuple[str, int, int]]:
    """The items of a slice: plain ids, and ranges as ``(prefix, first, last)``.

    Raises ValueError for an empty slice, an empty item (``a,,b``), a range whose ends do not
    share a prefix or have no number, and a range that runs backwards (``uav9..uav2``).
    """
    items: list[str | tuple[str, int, int]] = []
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise ValueError("--vehicles: no vehicle named (write ID,ID or PREFIXa..PREFIXb)")
    for part in parts:
        if not part:
            raise ValueError(f"--vehicles {text}: an empty item between commas")
        if ".." not in part:
            items.append(part)
            continue
        lo_text, _, hi_text = part.partition("..")
        lo, hi = _split(lo_text.strip()), _split(hi_text.strip())
        if lo is None or hi is None or lo[0] != hi[0]:
            raise ValueError(f"--vehicles: range {part} needs two ids with one prefix and a "
                             "number each, e.g. uav1..uav250")
        if hi[1] < lo[1]:
            raise ValueError(f"--vehicles: range {part} is empty (it runs backwards)")
        items.append((lo[0], lo[1], hi[1]))
    return items


def select(text: str, ids: Sequence[str]) -> list[str]:
    """The ids of ``ids`` (a mission's, in its order) that ``text`` names, in that order.

    Raises ValueError naming the plain ids the mission does not have, and the ranges that
    cover none of its ids.
    """
    known = set(ids)
    index: dict[str, dict[int, str]] = {}
    for vid in ids:
        split = _split(vid)
        if split is not None:
            index.setdefault(split[0], {})[split[1]] = vid
    wanted: set[str] = set()
    unknown: list[str] = []
    empty: list[str] = []
    for item in parse_slice(text):
        if isinstance(item, str):
            (wanted.add if item in known else unknown.append)(item)
            continue
        prefix, first, last = item
        numbers = index.get(prefix, {})
        hit = {vid for n, vid in numbers.items() if first <= n <= last}
        if not hit:
            empty.append(f"{prefix}{first}..{prefix}{last}")
        wanted |= hit
    problems = []
    if unknown:
        problems.append(f"{', '.join(unknown)} not in the mission")
    if empty:
        problems.append(f"{', '.join(empty)} name{'s' if len(empty) == 1 else ''} no vehicle "
                        "of the mission")
    if problems:
        raise ValueError(f"--vehicles: {'; '.join(problems)}")
    return [vid for vid in ids if vid in wanted]


def compact(ids: Iterable[str], limit: int = 12) -> str:
    """``ids`` written as a slice (``uav1..uav250,uav300,x``): runs of consecutive numbers with
    one prefix become ranges, in the order given; past ``limit`` items, ``... (+K more)``."""
    items: list[str] = []
    run: tuple[str, int, int] | None = None

    def close() -> None:
        if run is not None:
            p, a, b = run
            items.append(f"{p}{a}" if a == b else f"{p}{a}..{p}{b}" if b > a + 1
                         else f"{p}{a},{p}{b}")

    for vid in ids:
        split = _split(vid)
        if run is not None and split is not None and split[0] == run[0] and split[1] == run[2] + 1:
            run = (run[0], run[1], split[1])
            continue
        close()
        run = None
        if split is None:
            items.append(vid)
        else:
            run = (split[0], split[1], split[1])
    close()
    flat = ",".join(items).split(",")
    if len(flat) > limit:
        return ",".join(flat[:limit]) + f",... (+{len(flat) - limit} more)"
    return ",".join(flat)
