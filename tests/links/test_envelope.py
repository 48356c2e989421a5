"""The flight envelope at the link (links/envelope.py): speed, room, plausibility."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from links.envelope import Envelope, Plausibility
from sim.vehicle_model import VehicleModel

ROOM = Envelope(v_max=0.8, lo=(0.0, 0.0, 0.0), hi=(6.0, 5.0, 2.0), margin_m=0.05)

finite = st.floats(-50.0, 50.0, allow_nan=False)
inside = st.tuples(st.floats(0.05, 5.95), st.floats(0.05, 4.95), st.floats(0.05, 1.95))


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, finite), inside)
def test_clipped_speed_never_exceeds_v_max(u, p):
    out = ROOM.clip_velocity(np.array(u), np.array(p))
    assert np.linalg.norm(out) <= 0.8 + 1e-9


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=4), inside)
def test_a_vehicle_following_clipped_commands_stays_in_the_room(commands, p0):
    """Whatever it is told (a rogue publisher's full-speed set points towards a wall), a vehicle
    with the paper's dynamics (Eq. (8), dead time included), its set point clipped by the link
    at 50 Hz from its own position, stays in the room."""
    model = VehicleModel(dt=0.005, floor_z=None)
    state = model.initial(np.array([p0]))
    for u in commands:
        for k in range(400):  # 2 s per command
            if k % 4 == 0:
                cmd = ROOM.clip_velocity(np.array(u), state.position[0])
            state = model.step(state, cmd[None, :])
            assert ROOM.outside_by(state.position[0]) == 0.0, (state.position[0], u)


def test_motion_away_from_a_face_is_untouched_and_the_floor_does_not_push_up():
    at_wall = np.array([5.98, 2.0, 1.0])
    np.testing.assert_allclose(ROOM.clip_velocity(np.array([-0.5, 0.2, 0.0]), at_wall),
                               [-0.5, 0.2, 0.0])
    out = ROOM.clip_velocity(np.array([0.5, 0.0, 0.0]), at_wall)
    assert out[0] == 0.0
    on_floor = np.array([1.0, 1.0, 0.0])  # before take-off: below the shrunk floor
    np.testing.assert_allclose(ROOM.clip_velocity(np.zeros(3), on_floor), 0.0)
    assert ROOM.clip_velocity(np.array([0.0, 0.0, -0.3]), on_floor)[2] == 0.0
    assert ROOM.clip_velocity(np.array([0.0, 0.0, 0.3]), on_floor)[2] == pytest.approx(0.3)
    assert np.all(ROOM.clip_velocity(np.array([np.nan, 0, 0]), on_floor) == 0.0)


def test_speed_only_envelope_and_bad_limits():
    env = Envelope(v_max=1.0)
    np.testing.assert_allclose(env.clip_velocity(np.array([3.0, 4.0, 0.0]), None), [0.6, 0.8, 0])
    assert env.outside_by(np.array([1e6, 0.0, 0.0])) == 0.0
    for bad in ({"v_max": 0.0}, {"v_max": float("nan")}, {"v_max": 1.0, "lo": (0, 0, 0)},
                {"v_max": 1.0, "lo": (0, 0, 0), "hi": (0.05, 1, 1)}):
        with pytest.raises(ValueError):
            Envelope(**bad)


def test_plausibility_rejects_far_outside_and_impossible_jumps_then_reacquires():
    rule = Plausibility(ROOM)
    assert rule.judge(np.array([1.0, 1.0, 1.0]), 0.0).ok
    far = rule.judge(np.array([1e4, 1.0, 1.0]), 0.02)
    assert not far.ok and "outside the room" in far.reason
    assert not rule.judge(np.array([np.inf, 1.0, 1.0]), 0.03).ok
    # 5 m/s physical limit + 0.5 m slack: 3 m in 20 ms is impossible, 0.05 m is fine.
    jump = rule.judge(np.array([4.0, 1.0, 1.0]), 0.04)
    assert not jump.ok and "jumped" in jump.reason
    assert rule.judge(np.array([1.05, 1.0, 1.0]), 0.06).ok
    # A position source that really moved: consistent samples for reacquire_s are believed.
    t, verdicts = 0.06, []
    while t < 1.5:
        t += 0.02
        verdicts.append(rule.judge(np.array([4.0, 1.0, 1.0]), t).ok)
    assert not verdicts[0] and verdicts[-1]
    assert rule.rejected["outside"] == 2 and rule.rejected["jump"] >= 10


def _clip_reference(e: Envelope, velocity: np.ndarray, position: np.ndarray | None) -> np.ndarray:
    """The clip as arrays (what the float version replaced): each axis kept to what reaches
    the room's margin within the horizon, then the speed limit."""
    u = np.asarray(velocity, dtype=float).reshape(3).copy()
    if not np.all(np.isfinite(u)):
        return np.zeros(3)
    if position is not None and np.all(np.isfinite(position)):
        p = np.asarray(position, dtype=float)
        u = np.minimum(u, np.maximum((np.asarray(e.hi) - e.margin_m - p) / e.horizon_s, 0.0))
        u = np.maximum(u, np.minimum((np.asarray(e.lo) + e.margin_m - p) / e.horizon_s, 0.0))
    speed = float(np.linalg.norm(u))
    return u * (e.v_max / speed) if speed > e.v_max else u


anywhere = st.floats(-1e3, 1e3) | st.sampled_from([float("nan"), float("inf"), -float("inf")])


@settings(max_examples=300, deadline=None)
@given(st.tuples(anywhere, anywhere, anywhere),
       st.none() | st.tuples(anywhere, anywhere, anywhere))
def test_the_float_clip_is_the_array_clip(u, p):
    pos = None if p is None else np.array(p)
    out = ROOM.clip_velocity(np.array(u), pos)
    assert out.shape == (3,)
    assert np.allclose(out, _clip_reference(ROOM, np.array(u), pos), rtol=1e-12, atol=1e-12)
