"""The connect phase's report by shard (gcs.flight.waiting)."""

from __future__ import annotations

from types import SimpleNamespace

from gcs.flight.waiting import missing_by_shard, waiting_message
from gcs.mission import parse_mission


def _mission():
    return parse_mission({
        "name": "sh",
        "vehicles": [{"id": f"uav{k + 1}", "link": f"udpin://127.0.0.1:{14600 + k // 4}",
                      "system_id": k % 4 + 1, "start": [1.0 + k, 1.0, 0.0]} for k in range(12)],
        "arena": {"size": [20.0, 10.0, 3.0]},
        "goals": {"points": [[10.0, 5.0, 1.0]]},
    }, "test")


def _handle(source: str | None) -> SimpleNamespace:
    return SimpleNamespace(state=None if source is None else SimpleNamespace(source=source))


def test_unheard_vehicles_group_by_link_and_heard_ones_by_link_process() -> None:
    m = _mission()
    missing = ["uav9", "uav5", "uav6", "uav7", "uav8", "uav2"]
    sources = {"uav2": "shard-0"}
    groups = missing_by_shard(m, missing, sources.get)
    assert groups == [
        ("not heard from any link process (link udpin://127.0.0.1:14601)",
         ["uav5", "uav6", "uav7", "uav8"]),
        ("not heard from any link process (link udpin://127.0.0.1:14602)", ["uav9"]),
        ("from link process shard-0", ["uav2"]),
    ]


def test_the_message_is_one_line_of_slices() -> None:
    m = _mission()
    handles = {f"uav{k}": _handle("shard-0" if k == 2 else None) for k in range(1, 13)}
    text = waiting_message("connect", 120, m, [f"uav{k}" for k in range(5, 9)] + ["uav2"],
                           handles, {"uav2": "no position yet"})
    assert "\n" not in text
    assert text.startswith("connect: timed out after 120 s waiting for 5 of 12 vehicles: ")
    assert "(link udpin://127.0.0.1:14601): uav5..uav8 (4)" in text
    assert "from link process shard-0: uav2 (1; uav2: no position yet)" in text
