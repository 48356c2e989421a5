"""``--vehicles`` slices of a mission's vehicles (gcs.mission.slices)."""

from __future__ import annotations

import pytest

from gcs.mission.slices import compact, parse_slice, select

IDS = [f"uav{k}" for k in range(1, 31)] + ["lead", "cf7"]


def test_a_range_takes_its_ids_in_mission_order() -> None:
    assert select("uav3..uav6", IDS) == ["uav3", "uav4", "uav5", "uav6"]


def test_a_mix_of_ranges_and_ids_keeps_mission_order_and_drops_duplicates() -> None:
    assert select("lead,uav20,uav1..uav3,uav2", IDS) == ["uav1", "uav2", "uav3", "uav20", "lead"]


def test_a_range_may_skip_ids_the_mission_lacks() -> None:
    assert select("uav29..uav40", IDS) == ["uav29", "uav30"]


def test_a_one_id_range_and_a_plain_id() -> None:
    assert select("cf7..cf7", IDS) == ["cf7"]
    assert select(" uav1 , lead ", IDS) == ["uav1", "lead"]


def test_unknown_ids_and_empty_ranges_are_one_line_naming_them() -> None:
    with pytest.raises(ValueError) as e:
        select("uav1,ghost,uav40..uav50,x9", IDS)
    text = str(e.value)
    assert "\n" not in text
    assert "ghost, x9 not in the mission" in text
    assert "uav40..uav50 names no vehicle" in text


@pytest.mark.parametrize(("text", "words"), [
    ("", "no vehicle named"),
    ("uav1,,uav2", "empty item"),
    ("uav9..uav2", "runs backwards"),
    ("uav1..cf7", "one prefix"),
    ("uav..uav3", "one prefix"),
])
def test_malformed_slices(text: str, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        parse_slice(text)


def test_compact_writes_runs_back_as_ranges() -> None:
    assert compact(["uav1", "uav2", "uav3", "uav7", "uav8", "lead", "uav10"]) == (
        "uav1..uav3,uav7,uav8,lead,uav10")
    assert select(compact(IDS), IDS) == IDS


def test_compact_limits_its_items() -> None:
    ids = [f"v{k}" for k in range(0, 40, 2)]
    text = compact(ids, limit=3)
    assert text == "v0,v2,v4,... (+17 more)"
