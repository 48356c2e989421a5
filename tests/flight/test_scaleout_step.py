"""Issue 13's cheap per-step paths write and publish what the per-vehicle Python did: the step
log's numbers, the status's slots and allocation, who is connected."""

from __future__ import annotations

import json
import math

import numpy as np

from gcs.flight.roster import Connectivity, allocation_of, slots_of
from gcs.flight.steplog import StepLogWriter, read_log


def _old_num(x: float) -> float | None:
    x = float(x)
    return round(x, 5) if math.isfinite(x) else None


def test_the_step_log_numbers_are_rounded_as_before_and_non_finite_ones_are_null(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(0.0, 30.0, (50, 3)) * 10.0 ** rng.integers(-6, 3, (50, 1))
    u = rng.normal(0.0, 1.0, (50, 3))
    u[7] = (math.nan, math.inf, 0.1)
    ages = [None if k % 9 == 0 else float(rng.uniform(0.0, 0.2)) for k in range(50)]
    ids = [f"v{k}" for k in range(50)]
    w = StepLogWriter(tmp_path / "log.jsonl", {"mission": "m", "vehicle_ids": ids})
    w.step(1.25, "goals", 0, np.array([1.0, 2.0, 3.0]), ids, q, u, np.arange(50), 0.5, 0.25,
           math.inf, safety={"changed": 3}, telemetry_age=ages)
    w.step(1.35, "takeoff", None, None, ids, q, np.full((50, 3), math.nan), None, math.nan,
           0.25, 1.0)
    w.close()
    first, second = read_log(tmp_path / "log.jsonl").steps
    assert first["positions"] == [[_old_num(v) for v in row] for row in q]
    assert first["velocities"] == [[_old_num(v) for v in row] for row in u]
    assert first["velocities"][7] == [None, None, 0.1]
    assert first["telemetry_age"] == [None if a is None else _old_num(a) for a in ages]
    assert first["assign"] == list(range(50)) and first["min_obstacle_distance"] is None
    assert list(first) == ["type", "t", "phase", "goal_index", "goal", "ids", "positions",
                           "velocities", "assign", "formation_error", "min_separation",
                           "min_obstacle_distance", "safety", "telemetry_age"]
    assert second["velocities"] == [[None, None, None]] * 50 and "telemetry_age" not in second
    # Every line is plain JSON (no NaN or Infinity tokens).
    for line in (tmp_path / "log.jsonl").read_text().splitlines():
        json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_status_slots_and_allocation_are_the_old_dicts():
    rng = np.random.default_rng(2)
    ids = [f"v{k}" for k in range(40)]
    slots = rng.normal(0.0, 20.0, (40, 3))
    assign = rng.permutation(40)
    assert slots_of(ids, slots) == {
        v: (round(float(p[0]), 3), round(float(p[1]), 3), round(float(p[2]), 3))
        for v, p in zip(ids, slots, strict=True)}
    assert allocation_of(ids, assign) == {v: int(a) for v, a in zip(ids, assign, strict=True)}


class _Handle:
    def __init__(self) -> None:
        self.up = True
        self.asked = 0

    def connected(self) -> bool:
        self.asked += 1
        return self.up


def test_connectivity_asks_each_handle_once_per_step_and_sees_changes():
    handles = {f"v{k}": _Handle() for k in range(5)}
    links = Connectivity(handles, 0.05)  # type: ignore[arg-type]
    assert links.sweep(0.0) == frozenset()
    assert links.connected(0.01) == ("v0", "v1", "v2", "v3", "v4")
    assert all(h.asked == 1 for h in handles.values())  # the status reused the sweep
    handles["v3"].up = False
    assert links.sweep(0.1) == {"v3"}
    assert links.connected(0.1) == ("v0", "v1", "v2", "v4")
    handles["v3"].up = True
    assert links.connected(0.2) == ("v0", "v1", "v2", "v3", "v4")  # too old: asked again
