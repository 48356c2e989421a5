"""The MAVLink parameter protocol of the link, and PX4's take-off floor (MIS_TAKEOFF_ALT).

PX4 up to v1.14 raises any NAV_TAKEOFF altitude below home + MIS_TAKEOFF_ALT (2.5 m by default)
to it, so the service's 0.3 m hop (gcs/flight/supervisor.py TAKEOFF_HOP_M) would climb every
PX4 vehicle to 2.5 m, through the ceiling of a 2 m room. The PX4 strategy now lowers
MIS_TAKEOFF_ALT for the take-off and restores it. Three levels: the sans-IO core with explicit
times (PARAM_REQUEST_READ / PARAM_SET and their PARAM_VALUE, retries, refusals), a scripted PX4
peer on loopback UDP (the take-off's sequence and its failures), and the simulated PX4 on
loopback UDP (a 0.3 m take-off stays near 0.3 m). Each test failed on the code before (no
parameter protocol: ``send_param`` / ``get_param`` did not exist, the take-off sent NAV_TAKEOFF
alone and the vehicle climbed to 2.5 m).
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from links.base import CommandError, CommandTimeout, LinkTarget
from links.mavlink.core import CommandDone, LinkCore, Transmit
from links.mavlink.options import MavlinkOptions
from links.mavlink.parameters import ParamValue
from sim.mavlink.px4 import NavState
from sim.mavlink.swarm import SimSwarm
from tests.links.test_link_mavlink_link import Peer, make_link, udp_peer
from tests.links.test_link_mavlink_sim import OPTIONS, patiently, sim_world
from tests.support.aio import run, until

M = mavlink
REAL32, INT32 = M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32
NAME = "MIS_TAKEOFF_ALT"
ADDR = ("127.0.0.1", 14540)


# ---- the sans-IO core ---------------------------------------------------------------------


class Px4Frames:
    """Frames of a PX4 autopilot (system 1, component ``comp``) for the core."""

    def __init__(self, comp: int = 1) -> None:
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=comp)

    def pack(self, msg) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(2, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3))

    def value(self, name: str, wire: float, ptype: int = REAL32) -> bytes:
        return self.pack(self.mav.param_value_encode(name.encode(), wire, ptype, 1, 0))


def started_core() -> tuple[LinkCore, Px4Frames]:
    core = LinkCore(
        [LinkTarget("a", 1)],
        MavlinkOptions(command_timeout_s=0.2, command_retries=2),
        uri="test",
    )
    px4 = Px4Frames()
    core.receive_datagram(px4.heartbeat(), ADDR, 0.0)
    core.start(0.0)
    core.take()
    return core, px4


def drain(core: LinkCore) -> tuple[list, list[CommandDone]]:
    """The parameter messages the core sent, and its answers, since the last call."""
    sent, done = [], []
    for o in core.take():
        if isinstance(o, Transmit):
            for m in M.MAVLink(None).parse_buffer(o.data) or []:
                if m.get_type().startswith("PARAM"):
                    sent.append(m)
        elif isinstance(o, CommandDone):
            done.append(o)
    return sent, done


def test_a_read_is_answered_by_the_autopilots_param_value_only() -> None:
    core, px4 = started_core()
    ticket = core.send_param("a", NAME, None, REAL32, 0.1)
    (req,), _ = drain(core)
    assert req.get_type() == "PARAM_REQUEST_READ"
    assert (req.target_system, req.target_component, req.param_id, req.param_index) == (
        1,
        1,
        NAME,
        -1,
    )
    # A companion computer under the same system id is not the autopilot: ignored.
    core.receive_datagram(Px4Frames(comp=191).value(NAME, 9.0), ADDR, 0.15)
    core.receive_datagram(px4.value("MIS_TKO_LAND_REQ", 1.0), ADDR, 0.16)  # another name
    assert drain(core) == ([], [])
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, 0.2)
    _, (done,) = drain(core)
    assert (done.ticket, done.error) == (ticket, None)
    assert done.value == ParamValue(NAME, 2.5, REAL32)


def test_an_unanswered_set_is_resent_then_times_out_saying_so() -> None:
    core, _ = started_core()
    core.send_param("a", NAME, 0.3, REAL32, 0.0)
    policy = core.vehicle("a").commands.policy
    schedule = policy.schedule()  # send times, then the timeout
    sets = []
    for t in schedule:
        core.tick(t)
        sent, done = drain(core)
        sets += sent
    assert len(sets) == len(schedule) - 1 >= policy.min_attempts
    assert all(m.get_type() == "PARAM_SET" and m.param_value == pytest.approx(0.3) for m in sets)
    (error,) = [d.error for d in done]
    assert isinstance(error, CommandTimeout)
    assert f"PARAM_SET {NAME}" in str(error) and "no PARAM_VALUE" in str(error)


def test_a_set_whose_answer_keeps_the_old_value_is_refused() -> None:
    core, px4 = started_core()
    core.send_param("a", NAME, 0.3, REAL32, 0.0)
    assert len(drain(core)[0]) == 1
    # The first PARAM_VALUE with another value may be stale: asked again at once.
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, 0.05)
    again, done = drain(core)
    assert [m.get_type() for m in again] == ["PARAM_SET"] and done == []
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, 0.1)
    _, (done,) = drain(core)
    assert isinstance(done.error, CommandError) and not isinstance(done.error, CommandTimeout)
    assert "keeps MIS_TAKEOFF_ALT = 2.5 (asked 0.3)" in str(done.error)


def test_a_stale_value_then_the_echo_is_a_success() -> None:
    core, px4 = started_core()
    core.send_param("a", NAME, 0.3, REAL32, 0.0)
    drain(core)
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, 0.05)
    drain(core)
    core.receive_datagram(px4.value(NAME, 0.3), ADDR, 0.1)  # float32 of 0.3
    _, (done,) = drain(core)
    assert done.error is None and done.value.value == pytest.approx(0.3)


def _late_read(core: LinkCore, px4: Px4Frames) -> float:
    """A read of NAME resent under load (three PARAM_REQUEST_READs), answered by the first
    of its three late PARAM_VALUEs; returns the time the read finished."""
    core.send_param("a", NAME, None, REAL32, 0.0)
    reads = drain(core)[0]
    for t in core.vehicle("a").commands.policy.schedule()[1:3]:
        core.tick(t)
        reads += drain(core)[0]
    assert [m.get_type() for m in reads] == ["PARAM_REQUEST_READ"] * 3
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, 0.5)
    _, (done,) = drain(core)
    assert done.error is None and done.value.value == 2.5
    return 0.5


def test_late_answers_to_an_earlier_read_never_fail_a_set() -> None:
    """Seen with 500 vehicles: two PARAM_VALUEs answering a read resent under load reached
    the link after the PARAM_SET went out, and the set failed ("keeps 2.5") although the
    vehicle took the new value. Failed on the code before (the set failed at the second one)."""
    core, px4 = started_core()
    t = _late_read(core, px4)
    ticket = core.send_param("a", NAME, 0.3, REAL32, t + 0.01)
    (sent,), _ = drain(core)
    assert sent.get_type() == "PARAM_SET"
    # The read's two other answers, late, still show the old value.
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.02)
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.03)
    sent, done = drain(core)
    assert done == []
    core.receive_datagram(px4.value(NAME, 0.3), ADDR, t + 0.05)  # the set's own answer
    _, (done,) = drain(core)
    assert (done.ticket, done.error) == (ticket, None)
    assert done.value.value == pytest.approx(0.3)
    assert core.vehicle("a").params.stale_answers == 2


def test_a_set_the_vehicle_keeps_refusing_fails_after_stale_answers_too() -> None:
    """The stale answers are waited out, not taken for the set's: a vehicle that keeps its
    value is still reported, naming it, once its own answers show it."""
    core, px4 = started_core()
    t = _late_read(core, px4)
    core.send_param("a", NAME, 0.3, REAL32, t)
    drain(core)
    for k in range(2):  # the read's two late answers
        core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.01 * (k + 1))
    assert drain(core) == ([], [])
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.05)  # the set's own answer
    again, done = drain(core)
    assert [m.get_type() for m in again] == ["PARAM_SET"] and done == []
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.1)  # and the resend's
    _, (d,) = drain(core)
    assert isinstance(d.error, CommandError) and not isinstance(d.error, CommandTimeout)
    assert "keeps MIS_TAKEOFF_ALT = 2.5 (asked 0.3)" in str(d.error)


def test_a_set_answered_only_by_stale_values_fails_at_its_deadline_naming_them() -> None:
    core, px4 = started_core()
    t = _late_read(core, px4)
    core.send_param("a", NAME, 0.3, REAL32, t)
    drain(core)
    core.receive_datagram(px4.value(NAME, 2.5), ADDR, t + 0.01)
    done: list[CommandDone] = []
    for at in core.vehicle("a").commands.policy.schedule()[1:]:
        core.tick(t + at)
        done += drain(core)[1]
    (d,) = done
    assert isinstance(d.error, CommandError) and not isinstance(d.error, CommandTimeout)
    assert "reported MIS_TAKEOFF_ALT = 2.5 (asked 0.3), then nothing" in str(d.error)


def test_px4_integers_travel_bytewise() -> None:
    core, px4 = started_core()
    core.send_param("a", "COM_OBL_RC_ACT", 4, INT32, 0.0)
    (sent,), _ = drain(core)
    assert struct.pack("<f", sent.param_value) == struct.pack("<i", 4)
    assert sent.param_type == INT32
    core.receive_datagram(px4.value("COM_OBL_RC_ACT", sent.param_value, INT32), ADDR, 0.1)
    _, (done,) = drain(core)
    assert done.value == ParamValue("COM_OBL_RC_ACT", 4.0, INT32)


# ---- a scripted PX4 on loopback UDP --------------------------------------------------------


def link_sent(peer: Peer) -> list[tuple]:
    """What the link sent about the take-off, in order: parameter messages and NAV_TAKEOFF."""
    out = []
    for m in peer.received:
        kind = m.get_type()
        if kind == "PARAM_REQUEST_READ":
            out.append((kind, m.param_id))
        elif kind == "PARAM_SET":
            out.append((kind, m.param_id, round(m.param_value, 3)))
        elif kind == "COMMAND_LONG" and m.command == M.MAV_CMD_NAV_TAKEOFF:
            out.append(("NAV_TAKEOFF", round(m.param7, 3)))
    return list(dict.fromkeys(out))  # (resends of the same thing count once)


def test_px4_takeoff_lowers_mis_takeoff_alt_for_the_hop_and_restores_it() -> None:
    async def scenario() -> None:
        peer = Peer(1)
        link = make_link([LinkTarget("a", 1)], param_settle_s=0.05)
        async with link, udp_peer(peer, link.local_address):
            h = link.vehicles()["a"]
            await until(lambda: h.telemetry() and h.telemetry().mode == "HOLD")
            await h.arm()
            await h.takeoff(0.3)
            assert link_sent(peer) == [
                ("PARAM_REQUEST_READ", NAME),
                ("PARAM_SET", NAME, 0.3),
                ("NAV_TAKEOFF", 488.3),  # home AMSL + 0.3 m
                ("PARAM_SET", NAME, 2.5),  # restored once the take-off was accepted
            ]
            assert peer.params[NAME] == pytest.approx(2.5)

    run(scenario())


def test_px4_takeoff_fails_naming_mis_takeoff_alt_when_it_cannot_be_set() -> None:
    """Never a silent climb to 2.5 m: no NAV_TAKEOFF is sent at all."""

    async def scenario() -> None:
        peer = Peer(1)
        peer.takes_set = lambda name, value: False  # echoes the value it keeps
        link = make_link([LinkTarget("a", 1)], param_settle_s=0.05)
        async with link, udp_peer(peer, link.local_address):
            h = link.vehicles()["a"]
            await until(lambda: h.telemetry() and h.telemetry().mode == "HOLD")
            await h.arm()
            with pytest.raises(CommandError) as caught:
                await h.takeoff(0.3)
            text = str(caught.value)
            assert "could not set MIS_TAKEOFF_ALT to 0.3 m" in text and "2.5" in text
            assert not peer.commands(M.MAV_CMD_NAV_TAKEOFF)

    run(scenario())


def test_a_failed_restore_is_logged_and_the_takeoff_stands(caplog) -> None:
    async def scenario() -> None:
        peer = Peer(1)
        peer.takes_set = lambda name, value: value < 1.0  # takes 0.3, keeps it after that
        link = make_link([LinkTarget("a", 1)], param_settle_s=0.05)
        async with link, udp_peer(peer, link.local_address):
            h = link.vehicles()["a"]
            await until(lambda: h.telemetry() and h.telemetry().mode == "HOLD")
            await h.arm()
            await h.takeoff(0.3)  # no exception
            assert peer.commands(M.MAV_CMD_NAV_TAKEOFF)
            assert peer.params[NAME] == pytest.approx(0.3)

    with caplog.at_level(logging.WARNING, logger="links.mavlink.autopilots"):
        run(scenario())
    assert any("MIS_TAKEOFF_ALT not restored to 2.5" in r.getMessage() for r in caplog.records)


def test_no_parameter_is_set_when_mis_takeoff_alt_is_low_enough() -> None:
    async def scenario() -> None:
        peer = Peer(1)
        peer.params[NAME] = 0.2
        link = make_link([LinkTarget("a", 1)], param_settle_s=0.05)
        async with link, udp_peer(peer, link.local_address):
            h = link.vehicles()["a"]
            await until(lambda: h.telemetry() and h.telemetry().mode == "HOLD")
            await h.arm()
            await h.takeoff(0.3)
            assert link_sent(peer) == [("PARAM_REQUEST_READ", NAME), ("NAV_TAKEOFF", 488.3)]

    run(scenario())


def test_bad_parameter_requests_are_one_line_errors() -> None:
    async def scenario() -> None:
        peer = Peer(1)
        link = make_link([LinkTarget("a", 1)])
        async with link, udp_peer(peer, link.local_address):
            h = link.vehicles()["a"]
            await until(lambda: h.connected())
            for call, needle in (
                (h.get_param(""), "non-empty"),
                (h.get_param("A_NAME_LONGER_THAN_16"), "1..16"),
                (h.set_param(NAME, math.nan), "finite"),
                (h.set_param(NAME, "high"), "not a number"),  # type: ignore[arg-type]
                (h.set_param("COM_OBL_RC_ACT", 2.5, INT32), "not an integer"),
                (h.set_param(NAME, 1.0, 99), "unsupported"),
            ):
                with pytest.raises(CommandError, match=needle):
                    await call
            assert (await h.set_param(NAME, 1.5)).value == pytest.approx(1.5)
            assert (await h.get_param(NAME)) == ParamValue(NAME, 1.5, REAL32)

    run(scenario())


# ---- the simulated PX4 on loopback UDP -----------------------------------------------------


def test_px4_sim_takeoff_to_0_3_m_stays_low_and_mis_takeoff_alt_comes_back() -> None:
    """Vehicle 1 takes off through the PX4 strategy (MIS_TAKEOFF_ALT lowered for it), vehicle
    2 gets the same NAV_TAKEOFF (home + 0.3 m) alone, as the link sent it before: the
    simulated PX4 raises that to home + MIS_TAKEOFF_ALT, 2.5 m."""

    async def scenario() -> tuple[float, float, float]:
        link = make_link(
            [LinkTarget("a", 1), LinkTarget("b", 2)],
            **OPTIONS,
            world=sim_world(),
            param_settle_s=0.2,
        )
        async with link:
            port = link.local_address[1]
            sim = SimSwarm(
                [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
                [1, 2],
                gcs_ports=[port, port],
                local_base_port=0,
                position_ready_s=0.2,
            )
            async with sim:
                a, b = link.vehicles()["a"], link.vehicles()["b"]
                await until(lambda: a.telemetry() and a.telemetry().position is not None)
                await until(lambda: b.telemetry() and b.telemetry().position is not None)
                await asyncio.gather(patiently(a.arm, "arm a"), patiently(b.arm, "arm b"))
                peak = {1: 0.0, 2: 0.0}

                async def watch() -> None:
                    while True:
                        for sid in peak:
                            peak[sid] = max(peak[sid], float(sim.true_position(sid)[2]))
                        await asyncio.sleep(0.02)

                watcher = asyncio.create_task(watch())
                home_b = b.home_amsl_m
                assert home_b is not None
                nan = math.nan
                await asyncio.gather(
                    a.takeoff(0.3),
                    b.command(M.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, home_b + 0.3),
                )
                assert sim.vehicle(1).params[NAME] == pytest.approx(2.5)  # restored
                # Both take-offs end in Hold (the simulator's own state: telemetry lags); b's
                # climb is the longer one, and a settles meanwhile.
                va, vb = sim.vehicle(1), sim.vehicle(2)
                await until(lambda: va.nav == NavState.AUTO_LOITER, what="a in Hold")
                await until(
                    lambda: vb.nav == NavState.AUTO_LOITER and sim.true_position(2)[2] > 2.45,
                    timeout_s=15.0,
                    what="b in Hold at its take-off altitude",
                )
                watcher.cancel()
                final_a = float(sim.true_position(1)[2])
                assert np.allclose(a.telemetry().position, sim.true_position(1), atol=0.1)
                return peak[1], final_a, peak[2]

    peak_a, final_a, peak_b = run(scenario())
    assert final_a == pytest.approx(0.3, abs=0.08)
    assert peak_a < 0.5  # not 2.5 m: under the ceiling of a 2 m room
    assert peak_b == pytest.approx(2.5, abs=0.1)  # NAV_TAKEOFF alone: PX4's minimum
