"""Every MAVSDK Telemetry stream the harness needs is live and true (real process, UDP, MAVSDK)."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl


async def first(gen, timeout_s: float = 5.0):
    """The next item of a MAVSDK stream (wall timeout: a stream that never yields fails)."""
    try:
        return await asyncio.wait_for(gen.__anext__(), timeout_s)
    finally:
        await gen.aclose()


async def test_every_stream_is_live_and_consistent(card, drone: Drone, sitl_config):
    await card.wait_until_ready()
    t = drone.telemetry
    await t.set_rate_ground_truth(10.0)
    await t.set_rate_odometry(10.0)
    pos = await first(t.subscribe_position())
    vel = await first(t.subscribe_velocity_ned())
    hdg = await first(t.subscribe_heading())
    home = await first(t.subscribe_home())
    eul = await first(t.subscribe_attitude_euler())
    quat = await first(t.subscribe_attitude_quaternion())
    rates = await first(t.subscribe_attitude_angular_velocity_body())
    pvn = await first(t.subscribe_position_velocity_ned())
    odo = await first(t.subscribe_odometry())
    gps = await first(t.subscribe_gps_info())
    raw = await first(t.subscribe_raw_gps())
    bat = await first(t.subscribe_battery())
    truth = await first(t.subscribe_ground_truth())
    epoch = await first(t.subscribe_unix_epoch_time())
    health = await first(t.subscribe_health())
    assert await first(t.subscribe_armed()) is False
    assert await first(t.subscribe_in_air()) is False

    # Position, home, raw GPS and truth agree (centimetres on the ground at rest).
    assert abs(pos.latitude_deg - home.latitude_deg) < 1e-6
    assert abs(raw.latitude_deg - pos.latitude_deg) < 1e-5
    assert abs(truth.latitude_deg - pos.latitude_deg) < 1e-5
    assert abs(pos.relative_altitude_m) < 0.3
    assert math.hypot(vel.north_m_s, vel.east_m_s) < 0.2
    assert gps.num_satellites >= 6 and raw.hdop > 0
    # Attitude: Euler, quaternion and heading describe one orientation.
    q = quat
    yaw_q = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)))
    assert abs(math.remainder(yaw_q - eul.yaw_deg, 360.0)) < 1.0
    assert abs(math.remainder(hdg.heading_deg - eul.yaw_deg, 360.0)) < 1.5
    assert abs(eul.roll_deg) < 2 and abs(eul.pitch_deg) < 2
    assert abs(rates.yaw_rad_s) < 0.1
    # Local position and odometry: the same estimate.
    assert abs(odo.position_body.x_m - pvn.position.north_m) < 0.2
    assert abs(odo.position_body.z_m - pvn.position.down_m) < 0.2
    assert 0 < bat.remaining_percent <= 100 and bat.voltage_v > 14.0
    assert health.is_global_position_ok and health.is_home_position_ok
    # Sim-time epoch: starts at the launch wall time and runs speed times faster.
    now_us = time.time() * 1e6
    assert now_us - 60e6 < epoch < now_us + 3600e6


async def test_battery_drains_and_status_text_streams(card, drone: Drone):
    await card.wait_until_ready()
    # MAVSDK registers a stream when it is first iterated: start listening before arming.
    listening = asyncio.ensure_future(first(drone.telemetry.subscribe_status_text()))
    await asyncio.sleep(0.05)
    await card.arm()
    text = await listening
    assert "Armed" in text.text
    await card.takeoff(3.0)
    b0 = drone.tel.battery_pct
    await drone.clock.sleep(60.0)
    drop = b0 - drone.tel.battery_pct
    # ~11.6 min of hover from 100 %: one minute costs about 8.6 %.
    assert 5.0 < drop < 13.0, f"battery dropped {drop:.1f} % in 60 s of hover"
    await card.land()


async def test_speed_factor_as_mavsdk_measures_it(drone: Drone, sitl_config):
    await drone.clock.sleep(5.0)
    factor = await drone.info.get_speed_factor()
    assert factor == pytest.approx(sitl_config.speed, rel=0.2)
