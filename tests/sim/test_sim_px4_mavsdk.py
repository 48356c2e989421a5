"""The real MAVSDK (mavsdk 4.x, the native C++ library) flies one simulated PX4 vehicle.

MAVSDK only treats a system as an autopilot it can arm, take off, fly offboard and land if the
messages look like PX4's: this test is the evidence that the simulator speaks MAVLink the way a
real autopilot does. Loopback UDP only; MAVSDK listens (udpin) on a free port.
"""

from __future__ import annotations

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from sim.mavlink import SimSwarm
from tests.support.aio import eventually, run
from tests.support.net import free_udp_port

pytestmark = pytest.mark.timeout(120)


async def fly() -> None:
    port = free_udp_port()
    async with SimSwarm(
        [[0.0, 0.0, 0.0]], gcs_ports=[port], local_base_port=0, position_ready_s=0.5
    ) as swarm:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mav:
            await mav.add_any_connection(swarm.endpoints()[0].uri)
            system = await mav.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            telemetry, action, offboard = (
                TelemetryAsync(system),
                ActionAsync(system),
                OffboardAsync(system),
            )

            async def healthy() -> bool:
                h = await telemetry.health()
                return bool(
                    h.is_global_position_ok
                    and h.is_local_position_ok
                    and h.is_home_position_ok
                    and h.is_armable
                )

            await eventually(healthy, 15.0, "MAVSDK to see a healthy, armable vehicle")
            position = await telemetry.position()
            assert position.latitude_deg == pytest.approx(47.397742, abs=1e-6)
            assert position.longitude_deg == pytest.approx(8.545594, abs=1e-6)
            battery = await telemetry.battery()
            assert battery.voltage_v == pytest.approx(16.8, abs=0.1)
            assert battery.remaining_percent == pytest.approx(100.0, abs=1.0)

            with pytest.raises(ActionError):
                await action.takeoff()  # refused: disarmed
            await action.set_takeoff_altitude(1.5)  # the parameter protocol, through MAVSDK
            assert await action.get_takeoff_altitude() == pytest.approx(1.5)

            await action.arm()
            await action.takeoff()

            async def up() -> bool:
                p = await telemetry.position()
                return p.relative_altitude_m > 1.35 and await telemetry.in_air()

            await eventually(up, 15.0, "takeoff to 1.5 m")
            assert swarm.true_position(1)[2] == pytest.approx(1.5, abs=0.2)

            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()

            async def in_offboard() -> bool:
                return await telemetry.flight_mode() == FlightMode.OFFBOARD

            await eventually(in_offboard, 5.0, "OFFBOARD in the heartbeat")
            start = swarm.true_position(1).copy()
            await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))  # north

            async def moved_north() -> bool:
                return swarm.true_position(1)[1] - start[1] > 1.5  # ENU y is north

            await eventually(moved_north, 10.0, "1.5 m north under offboard velocity")
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            pv = await telemetry.position_velocity_ned()
            assert pv.position.north_m > 1.4 and abs(pv.position.east_m) < 0.1
            await offboard.stop()
            await action.land()

            async def down_and_disarmed() -> bool:
                landed = await telemetry.landed_state() == LandedState.ON_GROUND
                return landed and not await telemetry.armed()

            await eventually(down_and_disarmed, 20.0, "landing and auto disarm")
            assert swarm.true_position(1)[2] == 0.0
            assert swarm.counters.handler_errors == 0 and swarm.counters.tick_errors == 0


def test_mavsdk_arms_takes_off_flies_offboard_and_lands_a_simulated_px4():
    run(fly(), timeout_s=100.0)
