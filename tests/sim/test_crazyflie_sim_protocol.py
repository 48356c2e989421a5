"""The simulated Crazyflie's protocol core and flight logic, without sockets (fast time)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.crazyflie.battery import Battery
from sim.crazyflie.crtp import FrameError, Port, build, parse
from sim.crazyflie.dynamics import SwarmDynamics
from sim.crazyflie.firmware import PROTOCOL_VERSION, CrazyflieFirmware
from sim.crazyflie.flight import FlightCore
from sim.crazyflie.hl_planner import PlanState

DT = 0.005


class Rig:
    """N firmwares on shared arrays, stepped by hand."""

    def __init__(self, positions=((0.0, 0.0, 0.0),)) -> None:
        pos = np.asarray(positions, dtype=float)
        self.dyn = SwarmDynamics(pos, DT)
        self.flight = FlightCore(len(pos))
        self.battery = Battery(len(pos))
        self.t = 0.0
        self.fw = [
            CrazyflieFirmware(i, self.flight, self.dyn, self.battery, 0.0) for i in range(len(pos))
        ]

    def send(self, port: int, channel: int, payload: bytes, i: int = 0) -> list[tuple]:
        out = self.fw[i].handle(build(port, channel, payload), self.t)
        return [(p.port, p.channel, p.payload) for p in map(parse, out)]

    def run(self, seconds: float) -> list[bytes]:
        logs: list[bytes] = []
        for _ in range(round(seconds / DT)):
            self.t += DT
            cmd, motors = self.flight.tick(
                self.t,
                self.dyn.position,
                self.dyn.velocity,
                self.dyn.on_ground(),
                ~self.battery.empty(),
            )
            self.dyn.step(cmd, motors)
            self.battery.step(DT, motors)
            for fw in self.fw:
                logs += fw.poll(self.t)
        return logs

    def velocity_setpoint(self, v, i: int = 0) -> None:
        self.send(Port.COMMANDER_GENERIC, 0, struct.pack("<Bffff", 8, *v, 0.0), i)

    def hl(self, cmd: int, fmt: str, *args, i: int = 0) -> int:
        ((_, _, payload),) = self.send(Port.SETPOINT_HL, 0, struct.pack(fmt, cmd, *args), i)
        assert payload[0] == cmd
        return payload[3]


def test_framing():
    assert build(Port.LOGGING, 2, b"ab") == bytes((0x5E,)) + b"ab"
    pk = parse(b"\xff")
    assert (pk.port, pk.channel, pk.payload) == (15, 3, b"")
    for bad in (b"", bytes(32)):
        with pytest.raises(FrameError):
            parse(bad)


def test_connect_sequence_answers():
    r = Rig()
    ((_, ch, magic),) = r.send(Port.LINKCTRL, 1, b"\x00")
    assert ch == 1 and magic[:18] == b"Bitcraze Crazyflie"
    assert r.send(Port.PLATFORM, 1, b"\x00") == [(Port.PLATFORM, 1, bytes((0, PROTOCOL_VERSION)))]
    assert r.send(Port.LINKCTRL, 0, b"\x00ping1234") == [(Port.LINKCTRL, 0, b"\x00ping1234")]
    assert r.send(Port.MEM, 0, b"\x01") == [(Port.MEM, 0, b"\x01\x00")]
    assert r.send(Port.LOGGING, 1, b"\x05") == [(Port.LOGGING, 1, b"\x05\x00\x00")]
    # log TOC v2: count, CRC, then every item by 16-bit id
    ((_, _, info),) = r.send(Port.LOGGING, 0, b"\x03")
    cmd, count, crc, max_blocks, max_ops = struct.unpack("<BHIBB", info)
    assert (cmd, count, crc) == (3, len(r.fw[0].log.toc), r.fw[0].log.toc.crc)
    assert (max_blocks, max_ops) == (16, 128)
    names = []
    for ident in range(count):
        ((_, _, item),) = r.send(Port.LOGGING, 0, struct.pack("<BH", 2, ident))
        assert struct.unpack("<H", item[1:3])[0] == ident
        group, name, _ = item[4:].split(b"\0")
        names.append(f"{group.decode()}.{name.decode()}")
    for want in ("stateEstimate.x", "stateEstimate.vz", "pm.vbat", "pm.state", "stabilizer.yaw"):
        assert want in names
    # param TOC v2 and reads
    ((_, _, pinfo),) = r.send(Port.PARAM, 0, b"\x03")
    _, pcount, _ = struct.unpack("<BHI", pinfo)
    assert pcount == len(r.fw[0].params.toc)
    est = r.fw[0].params.toc.by_name("stabilizer.estimator")
    assert r.send(Port.PARAM, 1, struct.pack("<H", est.ident)) == [
        (Port.PARAM, 1, struct.pack("<HBB", est.ident, 0, 2))
    ]


def test_param_write_read_only_and_reset_flag():
    r = Rig()
    toc = r.fw[0].params.toc
    vtoff = toc.by_name("hlCommander.vtoff")
    ((_, _, echo),) = r.send(Port.PARAM, 2, struct.pack("<Hf", vtoff.ident, 0.25))
    assert struct.unpack("<Hf", echo) == (vtoff.ident, 0.25)
    rev = toc.by_name("firmware.revision0")
    before = r.fw[0].params.get("firmware.revision0")
    ((_, _, echo),) = r.send(Port.PARAM, 2, struct.pack("<HI", rev.ident, 7))
    assert struct.unpack("<HI", echo)[1] == before  # read-only: unchanged, still answered
    reset = toc.by_name("kalman.resetEstimation")
    ((_, _, echo),) = r.send(Port.PARAM, 2, struct.pack("<HB", reset.ident, 1))
    assert echo[2] == 1
    r.run(DT)
    assert r.fw[0].params.get("kalman.resetEstimation") == 0.0
    # set by name (cflib's set_value_raw) answers "value updated"
    out = r.send(Port.PARAM, 3, b"\x00hlCommander\0vland\0\x06" + struct.pack("<f", 0.3))
    assert out[0][2][0] == 1 and struct.unpack("<f", out[0][2][3:7])[0] == pytest.approx(0.3)


def test_log_blocks_and_errors():
    r = Rig([(1.0, 2.0, 0.0)])
    toc = r.fw[0].log.toc
    x, vbat = toc.by_name("stateEstimate.x"), toc.by_name("pm.vbat")
    ops = struct.pack("<BHBH", 0x77, x.ident, 0x78, vbat.ident)  # x float, vbat as FP16
    assert r.send(Port.LOGGING, 1, bytes((6, 1)) + ops)[0][2] == bytes((6, 1, 0))
    assert r.send(Port.LOGGING, 1, bytes((6, 1)) + ops)[0][2] == bytes((6, 1, 17))  # EEXIST
    assert r.send(Port.LOGGING, 1, bytes((7, 9)) + ops)[0][2] == bytes((7, 9, 2))  # ENOENT
    six = struct.pack("<BH", 0x77, x.ident) * 6  # 24 bytes of floats
    assert r.send(Port.LOGGING, 1, bytes((6, 2)) + six)[0][2] == bytes((6, 2, 0))
    assert r.send(Port.LOGGING, 1, bytes((7, 2)) + six[:3])[0][2] == bytes((7, 2, 7))  # E2BIG
    assert r.send(Port.LOGGING, 1, bytes((6, 3, 0x77, 0xFF, 0x7F)))[0][2] == bytes((6, 3, 2))
    assert r.send(Port.LOGGING, 1, bytes((3, 1, 2)))[0][2] == bytes((3, 1, 0))  # 20 ms
    logs = [parse(p) for p in r.run(0.2)]
    assert 9 <= len(logs) <= 11
    body = logs[-1].payload
    assert body[0] == 1
    (value_x,) = struct.unpack("<f", body[4:8])
    (value_v,) = struct.unpack("<e", body[8:10])
    assert value_x == pytest.approx(1.0) and value_v == pytest.approx(4.2, abs=0.01)
    stamp = body[1] | body[2] << 8 | body[3] << 16
    assert stamp == pytest.approx(200, abs=25)
    assert r.send(Port.LOGGING, 1, bytes((4, 1)))[0][2] == bytes((4, 1, 0))
    assert r.run(0.1) == []
    assert r.send(Port.LOGGING, 1, bytes((2, 1)))[0][2] == bytes((2, 1, 0))
    assert r.send(Port.LOGGING, 1, bytes((3, 1, 2)))[0][2] == bytes((3, 1, 2))
    for ident in range(10, 30):
        r.send(Port.LOGGING, 1, bytes((6, ident)) + struct.pack("<BH", 0x77, x.ident))
    assert r.send(Port.LOGGING, 1, bytes((6, 40)) + ops)[0][2] == bytes((6, 40, 12))  # ENOMEM


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=40))
def test_garbage_never_raises(data):
    r = Rig()
    r.fw[0].handle(data, 0.0)
    r.fw[0].handle(bytes((data[0] & 0xF0 | 0x0C,)) + data[1:] if data else b"", 0.0)
    r.run(DT)


def test_truncated_payloads_are_counted():
    r = Rig()
    for port in Port:
        for ch in range(4):
            r.send(port, ch, b"\x08")
            r.send(port, ch, b"")
    assert r.fw[0].counters["bad_payload"] > 0


def test_velocity_setpoints_fly_the_model():
    r = Rig()
    assert r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0) == 0
    r.run(2.5)
    assert r.dyn.position[0, 2] == pytest.approx(0.5, abs=0.03)
    for _ in range(40):  # 2 s at 20 Hz
        r.velocity_setpoint((0.5, -0.25, 0.0))
        r.run(0.05)
    assert r.dyn.velocity[0, :2] == pytest.approx([0.535, -0.2675], abs=0.02)  # K_p = 1.07
    assert r.flight.hl.state[0] == PlanState.IDLE  # streaming stopped the HL planner
    assert r.flight.level_events[0] == 0


def test_watchdog_levels_out_then_cuts_motors():
    r = Rig()
    r.hl(7, "<BBff?f", 0, 1.0, 0.0, True, 1.0)
    r.run(2.0)
    for _ in range(10):
        r.velocity_setpoint((0.5, 0.0, 0.1))
        r.run(0.05)
    r.run(0.45)
    assert r.flight.level_events[0] == 0 and r.flight.motors[0]
    r.run(0.2)  # > 0.5 s since the last set point
    assert r.flight.level_events[0] == 1
    r.run(0.4)
    assert abs(r.dyn.velocity[0, 0]) < 0.05  # levelled out: horizontal command 0
    assert r.dyn.velocity[0, 2] > 0.05  # "keep Z as it is": still climbing
    r.run(1.0)
    assert r.flight.cut_events[0] == 1 and not r.flight.motors[0]
    r.run(1.0)
    assert r.dyn.position[0, 2] == 0.0  # fell to the floor
    r.velocity_setpoint((0.0, 0.0, 0.3))  # a fresh set point after landing: flies again
    r.run(0.3)
    assert r.flight.motors[0] and r.dyn.position[0, 2] > 0.0


def test_high_level_rules():
    r = Rig()
    assert r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0) == 0
    assert r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0) == 1  # already flying
    assert r.hl(7, "<BBff?f", 0, float("nan"), 0.0, True, 1.0) == 22
    assert r.hl(5, "<BBBBBf", 0, 0, 0, 0, 1.0) == 8  # trajectories: not supported
    r.run(1.5)
    assert r.hl(12, "<BBBBfffff", 0, 0, 0, 0.5, 0.0, 0.5, 0.0, 1.0) == 0  # go to
    r.run(2.0)
    assert r.dyn.position[0] == pytest.approx([0.5, 0.0, 0.5], abs=0.03)
    r.hl(0, "<BB", 0b10)  # group mask: only commands to group 2 (or all) apply
    assert r.hl(8, "<BBff?f", 0b01, 0.0, 0.0, True, 1.0) == 0
    assert r.flight.hl.state[0] == PlanState.FLYING
    assert r.hl(8, "<BBff?f", 0, 0.0, 0.0, True, 1.0) == 0
    assert r.hl(8, "<BBff?f", 0, 0.0, 0.0, True, 1.0) == 1  # already landing
    r.run(1.5)
    assert r.flight.hl.state[0] == PlanState.IDLE and not r.flight.motors[0]
    assert r.dyn.position[0, 2] == pytest.approx(0.0, abs=0.02)


def test_notify_stop_hands_back_to_the_idle_high_level_commander():
    r = Rig()
    r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0)
    r.run(1.5)
    r.velocity_setpoint((0.0, 0.0, 0.0))
    r.run(0.1)
    r.send(Port.COMMANDER_GENERIC, 1, struct.pack("<BI", 0, 0))
    r.run(0.05)
    assert not r.flight.motors[0]  # HL planner was stopped by streaming: null set point


def test_emergency_stops_and_supervisor():
    r = Rig([(0, 0, 0), (1, 0, 0), (2, 0, 0)])
    for i in range(3):
        r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0, i=i)
    r.run(1.5)
    r.send(Port.SUPERVISOR, 1, b"\x03", i=0)
    r.send(Port.LOCALIZATION, 1, b"\x03", i=1)
    r.send(Port.LOCALIZATION, 1, b"\x04", i=2)  # watchdog armed, never fed again
    r.run(0.5)
    assert list(r.flight.motors) == [False, False, True]
    r.run(0.6)
    assert list(r.flight.locked) == [True, True, True]
    ((_, _, bits),) = r.send(Port.SUPERVISOR, 0, b"\x0c")
    assert bits[0] == 0x8C and struct.unpack("<H", bits[1:])[0] & (1 << 6)
    assert r.send(Port.SUPERVISOR, 1, b"\x01\x01") == [(Port.SUPERVISOR, 1, bytes((0x81, 0, 0)))]
    assert r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0) == 1  # its planner still "flies"
    r.hl(3, "<BB", 0)
    assert r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0) == 0  # accepted, but motors stay off
    r.run(0.5)
    assert not r.flight.motors.any()


def test_disarm_and_battery():
    r = Rig()
    r.send(Port.SUPERVISOR, 1, b"\x01\x00")
    r.hl(7, "<BBff?f", 0, 0.5, 0.0, True, 1.0)
    r.run(1.0)
    assert r.dyn.position[0, 2] == 0.0
    assert r.send(Port.SUPERVISOR, 1, b"\x01\x01") == [(Port.SUPERVISOR, 1, bytes((0x81, 1, 1)))]
    r.run(2.0)
    assert r.dyn.position[0, 2] > 0.4
    v0 = r.battery.voltage(r.flight.motors)[0]
    r.run(5.0)
    assert r.battery.voltage(r.flight.motors)[0] < v0
