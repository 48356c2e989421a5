"""The fast periodic logic and the plain-float set-point path change nothing a vehicle does: a
core with them (``Px4Vehicle.update_row``, set points kept as floats, control rows written in
one go) and one without (``update`` every tick, numpy rows) flown in lockstep through what the
shortcut skips and must notice (offboard loss and its failsafe timings, a set point that comes
back, COM_OF_LOSS_T changed in flight, battery thresholds crossed, a lost position, landing and
auto disarm) keep the same state, the same control targets and send the same bytes; and the
plain-float LOCAL_NED set point is the numpy one."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.mavlink.codec import DatagramParser, VehicleEncoder
from sim.mavlink.coordinates import ned_to_enu, yaw_from_heading
from sim.mavlink.core import SwarmCore
from sim.mavlink.setpoints import _ACC_BITS, _POS_BITS, _VEL_BITS, _masked, parse_local_ned

M = mavlink
N = 8
STATE = ("armed", "nav", "user_nav", "failsafe", "home", "_hold", "_took_off", "_landed_since",
         "_battery_level", "_remaining", "_failsafe_since", "_dirty")
TARGETS = ("position", "velocity", "accel", "yaw", "yaw_rate", "max_xy", "max_up", "max_down",
           "max_yaw_rate", "gain_xy", "gain_z", "powered")


class Ground:
    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def frame(self, msg: M.MAVLink_message) -> bytes:
        return bytes(msg.pack(self.mav))

    def setpoint(self, sysid: int, t: float) -> bytes:
        c, s = math.cos(0.3 * t), math.sin(0.3 * t)
        return self.frame(self.mav.set_position_target_local_ned_encode(
            0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 64 | 128 | 256 | 2048, 2 * (c - 1), 2 * s,
            -3.0, -0.6 * s, 0.6 * c, math.nan, 0, 0, 0, 0.1 * sysid, 0))

    def command(self, sysid: int, command: int, *params: float) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self.frame(self.mav.command_long_encode(sysid, 1, command, 0, *p))

    def param(self, sysid: int, name: str, value: float) -> bytes:
        return self.frame(self.mav.param_set_encode(sysid, 1, name.encode(), value,
                                                    M.MAV_PARAM_TYPE_REAL32))


def _same(fast: SwarmCore, slow: SwarmCore, step: int) -> None:
    for vf, vs in zip(fast.vehicles, slow.vehicles, strict=True):
        for name in STATE:
            a, b = getattr(vf, name), getattr(vs, name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=f"{step} {vf.system_id} {name}")
            else:
                assert a == b, (step, vf.system_id, name, a, b)
    for name in TARGETS:
        np.testing.assert_array_equal(getattr(fast.targets, name), getattr(slow.targets, name),
                                      err_msg=f"step {step}: targets.{name}")


@pytest.mark.parametrize("fail_action_s", [0.0, 2.0])
def test_fast_logic_does_what_the_full_logic_does(fail_action_s: float) -> None:
    pos = np.column_stack([np.arange(N) * 3.0, np.zeros(N), np.zeros(N)])
    options = dict(physics_hz=50.0, telemetry_hz=10.0, logic_hz=50.0,
                   params={"COM_DISARM_PRFLT": 60.0, "COM_FAIL_ACT_T": fail_action_s,
                           "COM_OBL_RC_ACT": 4.0, "COM_DISARM_LAND": 1.0})
    fast, slow = SwarmCore(pos, fast=True, **options), SwarmCore(pos, fast=False, **options)
    assert fast.targets.fast and not slow.targets.fast
    enc_f = [VehicleEncoder(s) for s in fast.system_ids]
    enc_s = [VehicleEncoder(s, fast=False) for s in slow.system_ids]
    parse_f, parse_s = DatagramParser(), DatagramParser(fast=False)
    ground = Ground()
    rng = random.Random(5)
    quiet = {3: (12.0, 13.5), 4: (12.0, 40.0), 5: (14.0, 14.5)}  # sysid: no set points (s)
    texts: set[bytes] = set()
    seen = DatagramParser()
    frames = 0
    for step in range(60 * 50):
        now = step * 0.02
        datagrams = []
        if step % 5 == 0 and now > 0.5:
            for k in range(N):
                sid = k + 1
                gap = quiet.get(sid)
                if gap is None or not gap[0] <= now < gap[1]:
                    datagrams.append(ground.setpoint(sid, now))
        if step == 60:
            datagrams += [ground.command(k + 1, M.MAV_CMD_DO_SET_MODE, 1, 6) for k in range(N)]
            datagrams += [ground.command(k + 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                          for k in range(N)]
        if step == 500:
            datagrams.append(ground.param(5, "COM_OF_LOSS_T", 0.3))  # then a 0.5 s gap
        if step == 1500:
            datagrams.append(ground.command(6, M.MAV_CMD_NAV_LAND))
        if step == 1600:
            datagrams.append(ground.command(7, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
        rng.shuffle(datagrams)
        for data in datagrams:
            for mf, ms in zip(parse_f.feed(data), parse_s.feed(data), strict=True):
                i = fast.index_of(mf.target_system)
                got = [enc_f[i].encode(r) for r in fast.receive(i, mf, now)]
                want = [enc_s[i].encode(r) for r in slow.receive(i, ms, now)]
                assert got == want, (step, mf.get_type())
        for core in (fast, slow):
            if step == 900:
                core.set_battery(0, 0.14)  # sysid 1 below BAT_LOW_THR
            if step == 1000:
                core.set_battery(0, 0.06)  # below BAT_CRIT_THR
            if step == 1100:
                core.set_battery(1, 0.5)  # sysid 2
                core.set_position_lost(7, True)  # sysid 8, in flight
            if step == 1200:
                core.set_position_lost(7, False)
        got = [(i, enc_f[i].encode(m)) for i, m in fast.advance(now, packed=True)]
        want = [(i, enc_s[i].encode(m)) for i, m in slow.advance(now)]
        assert got == want, step
        frames += len(got)
        texts.update(m.text.encode() if isinstance(m.text, str) else m.text
                     for _, f in got for m in seen.feed(f) if m.get_type() == "STATUSTEXT")
        np.testing.assert_array_equal(fast.state.position, slow.state.position)
        _same(fast, slow, step)
    assert frames > 10_000
    # What the flight went through (so the comparison covered it).
    for text in (b"Failsafe activated: no offboard, hold", b"Failsafe: no offboard, AUTO_LAND",
                 b"Low battery", b"Critical battery", b"Failsafe: no position, descending",
                 b"Disarmed by auto disarm: landed"):
        assert text in texts, (text, texts)
    if fail_action_s > 0:
        assert b"Failsafe cleared: offboard back" in texts
    assert fast.vehicles[0].nav.name == "OFFBOARD" and fast.vehicles[0].armed
    assert not fast.vehicles[3].armed  # lost offboard, landed, disarmed


def test_plain_float_local_ned_is_the_numpy_one() -> None:
    rng = random.Random(11)
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    specials = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e30]
    origin = np.array([3.5, -2.25, 0.125])
    for trial in range(3000):
        def value() -> float:
            return rng.choice(specials) if rng.random() < 0.15 else rng.uniform(-50, 50)

        mask = rng.getrandbits(12)
        msg = mav.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *(value() for _ in range(11)))
        sp = parse_local_ned(msg, 0.3, 7.0, origin if trial % 3 else None)
        assert sp is not None
        acc_mask = mask | sum(_ACC_BITS) if mask & 512 else mask
        pos = _masked((msg.x, msg.y, msg.z), mask, _POS_BITS)
        vel = _masked((msg.vx, msg.vy, msg.vz), mask, _VEL_BITS)
        acc = _masked((msg.afx, msg.afy, msg.afz), acc_mask, _ACC_BITS)
        base = origin if trial % 3 else np.zeros(3)
        np.testing.assert_array_equal(sp.position, ned_to_enu(pos) + base)
        np.testing.assert_array_equal(sp.velocity, ned_to_enu(vel))
        np.testing.assert_array_equal(sp.accel, ned_to_enu(acc))
        want_yaw = (float(yaw_from_heading(msg.yaw))
                    if not mask & 1024 and math.isfinite(msg.yaw) else math.nan)
        assert sp.yaw == want_yaw or (math.isnan(sp.yaw) and math.isnan(want_yaw))
        want_rate = -msg.yaw_rate if not mask & 2048 and math.isfinite(msg.yaw_rate) else math.nan
        assert sp.yaw_rate == want_rate or (math.isnan(sp.yaw_rate) and math.isnan(want_rate))
        assert sp.moves == bool(np.isfinite(np.concatenate([pos, vel, acc])).any())
        assert sp.has_accel == bool(np.isfinite(acc).any())
        assert sp.received_s == 7.0

