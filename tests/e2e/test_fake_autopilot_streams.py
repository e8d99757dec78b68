"""Every MAVSDK Telemetry stream the harness needs is live and true (real process, UDP, MAVSDK)."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl


async def first(gen, clock=None, timeout_s: float = 5.0):
    """The next item of a MAVSDK stream (wall timeout: a stream that never yields fails);
    with the drone's ``clock``, sim time flows meanwhile (in lockstep it would stand)."""
    try:
        wait = asyncio.wait_for(gen.__anext__(), timeout_s)
        return await (clock.while_waiting(wait) if clock is not None else wait)
    finally:
        await gen.aclose()


async def test_every_stream_is_live_and_consistent(card, drone: Drone, sitl_config):
    await card.wait_until_ready()
    t = drone.telemetry
    await t.set_rate_ground_truth(10.0)
    await t.set_rate_odometry(10.0)
    pos = await first(t.subscribe_position(), drone.clock)
    vel = await first(t.subscribe_velocity_ned(), drone.clock)
    hdg = await first(t.subscribe_heading(), drone.clock)
    home = await first(t.subscribe_home(), drone.clock)
    eul = await first(t.subscribe_attitude_euler(), drone.clock)
    quat = await first(t.subscribe_attitude_quaternion(), drone.clock)
    rates = await first(t.subscribe_attitude_angular_velocity_body(), drone.clock)
    pvn = await first(t.subscribe_position_velocity_ned(), drone.clock)
    odo = await first(t.subscribe_odometry(), drone.clock)
    gps = await first(t.subscribe_gps_info(), drone.clock)
    raw = await first(t.subscribe_raw_gps(), drone.clock)
    bat = await first(t.subscribe_battery(), drone.clock)
    truth = await first(t.subscribe_ground_truth(), drone.clock)
    epoch = await first(t.subscribe_unix_epoch_time(), drone.clock)
    # Taken as the epoch is read: sim time flows during the reads below by as much as the
    # machine's load makes MAVSDK's streams lag, and the second reading is timed the same way.
    t1 = drone.clock.now()
    health = await first(t.subscribe_health(), drone.clock)
    assert await first(t.subscribe_armed(), drone.clock) is False
    assert await first(t.subscribe_in_air(), drone.clock) is False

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
    # Sim-time epoch: the launch's wall time plus sim seconds. It starts within seconds of
    # now, and advances with sim time, not wall time (lockstep runs far faster than real time).
    assert abs(epoch - time.time() * 1e6) < 30e6, epoch
    await drone.clock.sleep(20.0)
    epoch2 = await first(t.subscribe_unix_epoch_time(), drone.clock)
    t2 = drone.clock.now()
    ran = (epoch2 - epoch) * 1e-6
    assert ran == pytest.approx(t2 - t1, abs=1.5), ran
    assert t2 - t1 >= 20.0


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
    """MAVSDK's own estimate (ATTITUDE stamps against its wall clock) sees the pace the
    harness grants: a lockstep flight capped at 5x real time runs at 5x. (The cap is well below
    what lockstep reaches here, 17-31x with nothing else running, so that a loaded machine still
    holds it: at a 20x cap a loaded CI machine gave 12.4x, the machine's pace, not the cap.)"""
    if sitl_config.connect:
        pytest.skip("the pace of an external vehicle is its own")
    drone.clock.max_speed = 5.0
    await drone.clock.sleep(6.0)
    factor = await drone.info.get_speed_factor()
    assert factor == pytest.approx(5.0, rel=0.2)
