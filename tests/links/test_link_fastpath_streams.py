"""The ``trim_streams`` option (issue 13, scale-out): a vehicle is asked, once per handshake, to
stop each stream the link drops unread, and to send GLOBAL_POSITION_INT at 1 Hz; what the
link decodes or asked for is never stopped; without the option nothing changes. The sans-IO
core with explicit times, and the simulated PX4 swarm's core answering the requests."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.base import LinkTarget
from links.mavlink.core import LinkCore, Transmit
from links.mavlink.options import MavlinkOptions

M = mavlink
ADDR = ("127.0.0.1", 14540)
SET_INTERVAL = M.MAV_CMD_SET_MESSAGE_INTERVAL


class Vehicle:
    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def pack(self, msg) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(2, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3))

    def attitude(self) -> bytes:
        return self.pack(self.mav.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))

    def gps_raw(self) -> bytes:
        return self.pack(self.mav.gps_raw_int_encode(1, 3, 1, 2, 3, 100, 100, 0, 0, 10))

    def position(self) -> bytes:
        return self.pack(self.mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0, 0, 0))

    def ack(self, command: int) -> bytes:
        return self.pack(self.mav.command_ack_encode(command, M.MAV_RESULT_ACCEPTED, 0, 0, 255,
                                                     190))


def intervals(core: LinkCore) -> list[tuple[int, float]]:
    """(message id, interval us) of every SET_MESSAGE_INTERVAL sent since the last call."""
    out = []
    for o in core.take():
        if isinstance(o, Transmit):
            for m in M.MAVLink(None).parse_buffer(o.data) or []:
                if m.get_type() == "COMMAND_LONG" and m.command == SET_INTERVAL:
                    out.append((int(m.param1), m.param2))
    return out


def started(trim: bool) -> tuple[LinkCore, Vehicle]:
    core = LinkCore([LinkTarget("a", 1)], MavlinkOptions(trim_streams=trim), uri="test")
    v = Vehicle()
    core.receive_datagram(v.heartbeat(), ADDR, 0.0)
    core.start(0.0)
    return core, v


def drain_handshake(core: LinkCore, v: Vehicle, now: float) -> list[tuple[int, float]]:
    """Ack every interval request (they go one at a time) until none is left."""
    sent = []
    for k in range(40):
        got = intervals(core)
        if not got:
            core.tick(now + 0.01 * k)
            got = intervals(core)
            if not got:
                break
        sent += got
        core.receive_datagram(v.ack(SET_INTERVAL), ADDR, now + 0.01 * k)
    return sent


def test_unread_streams_are_asked_to_stop_once() -> None:
    core, v = started(trim=True)
    handshake = drain_handshake(core, v, 0.0)
    assert (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6) in handshake  # 1 Hz
    core.receive_datagram(v.attitude() + v.gps_raw() + v.position(), ADDR, 1.0)
    stops = drain_handshake(core, v, 1.0)
    assert sorted(stops) == [(M.MAVLINK_MSG_ID_GPS_RAW_INT, -1.0),
                             (M.MAVLINK_MSG_ID_ATTITUDE, -1.0)]
    core.receive_datagram(v.attitude() + v.gps_raw(), ADDR, 2.0)
    assert drain_handshake(core, v, 2.0) == []  # once per handshake
    assert core.counters().extra["streams_trimmed"] == 2


def test_without_the_option_nothing_is_stopped() -> None:
    core, v = started(trim=False)
    handshake = drain_handshake(core, v, 0.0)
    assert M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in {m for m, _ in handshake}
    core.receive_datagram(v.attitude() + v.gps_raw(), ADDR, 1.0)
    assert drain_handshake(core, v, 1.0) == []


def test_the_simulated_px4_stops_a_trimmed_stream() -> None:
    """The sim's core answers SET_MESSAGE_INTERVAL -1 by stopping the stream."""
    import numpy as np

    from sim.mavlink.core import SwarmCore

    swarm = SwarmCore(np.zeros((1, 3)), telemetry_hz=10.0)
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    req = mav.command_long_encode(1, 1, SET_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0,
                                  0, 0)
    swarm.receive(0, req, 0.0)
    assert swarm.message_interval_us(0, M.MAVLINK_MSG_ID_ATTITUDE) == -1
