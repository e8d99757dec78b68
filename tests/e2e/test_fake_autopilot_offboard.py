"""Every MAVSDK offboard setpoint kind, and the actions around them, move the vehicle as told."""

from __future__ import annotations

import math

import pytest
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    AttitudeRate,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl


async def _airborne(card, drone: Drone, alt: float = 3.0) -> None:
    await card.wait_until_ready()
    await card.arm()
    await card.takeoff(alt)


async def _stream(drone: Drone, send, seconds: float) -> None:
    """Re-send a setpoint at 20 Hz of sim time (MAVSDK's own re-send is 20 Hz of wall time)."""
    t_end = drone.clock.now() + seconds
    while drone.clock.now() < t_end:
        await send()
        await drone.clock.sleep(0.05)


async def _offboard(drone: Drone, send) -> None:
    await send()
    await drone.start_offboard()


async def test_position_ned_setpoint(card, drone: Drone):
    await _airborne(card, drone)
    off = drone.offboard

    async def send():
        await off.set_position_ned(PositionNedYaw(6.0, -2.0, -4.0, 45.0))

    await _offboard(drone, send)
    await _stream(drone, send, 10.0)
    n, e = await drone.local_north_east()
    assert abs(n - 6.0) < 0.3 and abs(e + 2.0) < 0.3
    assert abs(drone.tel.rel_alt - 4.0) < 0.3
    assert abs(math.remainder(drone.tel.yaw_deg - 45.0, 360)) < 3.0


async def test_velocity_body_setpoint_is_in_the_body_frame(card, drone: Drone):
    await _airborne(card, drone)
    off = drone.offboard

    async def face_east():
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))

    await _offboard(drone, face_east)
    await _stream(drone, face_east, 4.0)

    async def forward():
        await off.set_velocity_body(VelocityBodyYawspeed(2.0, 0.0, 0.0, 0.0))

    await _stream(drone, forward, 3.0)
    assert drone.tel.ve > 1.6 and abs(drone.tel.vn) < 0.4, "forward while facing east = east"


async def test_position_velocity_setpoint(card, drone: Drone):
    await _airborne(card, drone)
    off = drone.offboard

    async def send():
        await off.set_position_velocity_ned(
            PositionNedYaw(0.0, 5.0, -3.0, 0.0), VelocityNedYaw(0.0, 0.0, 0.0, 0.0)
        )

    await _offboard(drone, send)
    await _stream(drone, send, 8.0)
    n, e = await drone.local_north_east()
    assert abs(e - 5.0) < 0.3 and abs(n) < 0.3


async def test_acceleration_setpoint(card, drone: Drone):
    await _airborne(card, drone)
    off = drone.offboard

    async def send():
        await off.set_acceleration_ned(AccelerationNed(1.0, 0.0, 0.0))

    await _offboard(drone, send)
    await _stream(drone, send, 2.0)
    assert 1.2 < drone.tel.vn < 2.8, f"1 m/s^2 for 2 s gave vn {drone.tel.vn:.2f}"


async def test_attitude_rate_setpoint(card, drone: Drone):
    await _airborne(card, drone)
    hover = await drone.hover_thrust()
    off = drone.offboard
    yaw0 = drone.tel.yaw_deg

    async def send():
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, hover))

    await _offboard(drone, send)
    await _stream(drone, send, 2.0)
    turned = math.remainder(drone.tel.yaw_deg - yaw0, 360.0)
    assert 40.0 < turned < 75.0, f"30 deg/s for 2 s turned {turned:.0f} deg"


async def test_offboard_loss_action_land(card, drone: Drone):
    await drone.param.set_param_int("COM_OBL_RC_ACT", 4)
    await _airborne(card, drone)
    await drone.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    await drone.param.set_param_float("SIM_LINK_ULOSS", 100.0)
    await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.LAND, 5.0, "land failsafe")
    await drone.wait_until(lambda: not drone.tel.armed, 30.0, "landed and disarmed")
    assert drone.saw_status("offboard signal lost, landing")


async def test_goto_set_speed_and_return_to_launch(card, drone: Drone):
    await _airborne(card, drone)
    a = drone.action
    await a.set_current_speed(3.0)
    lat, lon = drone.tel.lat + 15.0 / 111_200.0, drone.tel.lon
    await a.goto_location(lat, lon, drone.tel.home_alt + 6.0, 0.0)
    await drone.wait_until(lambda: card.distance_to((lat, lon)) < 0.5, 20.0, "goto")
    assert abs(drone.tel.rel_alt - 6.0) < 0.5
    await a.return_to_launch()
    await drone.wait_until(lambda: not drone.tel.armed, 90.0, "RTL lands and disarms")
    card.assert_home_within(1.0)


@pytest.mark.sitl_destructive
async def test_kill_disarms_in_the_air(card, drone: Drone):
    await _airborne(card, drone, alt=2.0)
    await drone.action.kill()
    await drone.wait_until(lambda: not drone.tel.armed, 2.0, "killed")
    await drone.wait_until(
        lambda: drone.tel.landed_state == LandedState.ON_GROUND, 5.0, "fell to the ground"
    )
