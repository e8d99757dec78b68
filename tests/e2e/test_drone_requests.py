"""MAVSDK requests through the tester object over a link that loses them: a request MAVSDK gave
up on is sent again while the vehicle is still heard (``Drone._do``). In lockstep sim time stands
while a request waits; free-running, MAVSDK's per-attempt timeout is kept in sim seconds."""

from __future__ import annotations

import pytest

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone, VehicleError

pytestmark = pytest.mark.sitl


async def test_unanswered_request_costs_no_sim_time_in_lockstep(drone: Drone, sitl_config):
    """All sixteen sends of an arm lost: MAVSDK gives up in wall time (its own 0.5 s a send),
    the Drone re-sends three times, and the vehicle's clock has not moved meanwhile."""
    if sitl_config.connect:
        pytest.skip("cuts the link with the bundled fake's SIM_LINK_ULOSS")
    assert drone.lockstep and drone.request_timeout_wall_s == 0.5  # MAVSDK's default
    await drone.wait_until_ready(30.0)
    await drone.set_param("SIM_LINK_ULOSS", 100.0)  # from now on nothing reaches the vehicle
    retries: list[str] = []
    drone.on_command_retry = lambda t, what: retries.append(what)
    t0 = drone.clock.now()
    with pytest.raises(VehicleError, match=r"^arm: TIMEOUT$"):
        await drone.arm()
    assert retries == ["arm"] * drone.command_retries
    assert drone.clock.now() == t0, "sim time moved while the request waited"
    assert not drone.tel.armed


async def test_unanswered_request_times_out_in_sim_seconds_free_running(sitl_config):
    """The same against a free-running fake at 10x (an external vehicle's case): MAVSDK's
    per-send timeout is set to 0.5 s of sim time, so sixteen sends take 8 s of sim time."""
    if sitl_config.connect:
        pytest.skip("cuts the link with the bundled fake's SIM_LINK_ULOSS")
    speed = 10.0
    with launch(LaunchOptions(sim_speed=speed)) as ap:
        drone = Drone(speed)
        await drone.connect(ap.mavsdk_url)
        try:
            await _unanswered_arm_free_running(drone, speed)
        finally:
            await drone.close()


async def _unanswered_arm_free_running(drone: Drone, speed: float) -> None:
    assert speed == 10.0
    assert drone.request_timeout_wall_s == pytest.approx(0.05)  # 0.5 s of sim time at 10x
    await drone.wait_until_ready(30.0)
    await drone.set_param("SIM_LINK_ULOSS", 100.0)  # from now on nothing reaches the vehicle
    retries: list[str] = []
    drone.on_command_retry = lambda t, what: retries.append(what)
    t0 = drone.clock.now()
    with pytest.raises(VehicleError, match=r"^arm: TIMEOUT$"):
        await drone.arm()
    took = drone.clock.now() - t0
    assert retries == ["arm"] * drone.command_retries
    assert not drone.tel.armed
    # Four requests of four sends each, one timeout apart; with MAVSDK's own wall-clock 0.5 s
    # this would be 16 x 0.5 x speed (80 s of sim time at 10x).
    per_send = drone.request_timeout_wall_s * speed  # sim s
    assert took == pytest.approx(16 * per_send, rel=0.15), took
