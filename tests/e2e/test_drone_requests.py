"""MAVSDK requests through the tester object over a link that loses them: a request MAVSDK gave
up on is sent again while the vehicle is still heard (``Drone.request``). In lockstep sim time
stands while a request waits; free-running, MAVSDK's per-attempt timeout is kept in sim
seconds."""

from __future__ import annotations

import pytest

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone, VehicleError

pytestmark = pytest.mark.sitl


async def _arm_with_the_uplink_cut(drone: Drone) -> float:
    """Arm with nothing reaching the vehicle: MAVSDK's four sends, then the Drone's three
    re-sends, all lost; the sim time the whole attempt took."""
    await drone.wait_until_ready(30.0)
    await drone.set_param("SIM_LINK_ULOSS", 100.0)  # from now on nothing reaches the vehicle
    retries: list[str] = []
    drone.on_command_retry = lambda t, what: retries.append(what)
    t0 = drone.clock.now()
    with pytest.raises(VehicleError, match=r"^arm: TIMEOUT$"):
        await drone.arm()
    assert retries == ["arm"] * drone.command_retries
    assert not drone.tel.armed
    return drone.clock.now() - t0


async def test_unanswered_request_costs_no_sim_time_in_lockstep(drone: Drone, sitl_config):
    """All sixteen sends of an arm lost: MAVSDK gives up in wall time (its own 0.5 s a send),
    the Drone re-sends three times, and the vehicle's clock has not moved meanwhile."""
    if sitl_config.connect:
        pytest.skip("cuts the link with the bundled fake's SIM_LINK_ULOSS")
    assert drone.lockstep and drone.request_timeout_wall_s == 0.5  # MAVSDK's default
    assert await _arm_with_the_uplink_cut(drone) == 0.0, "sim time moved while it waited"


async def test_unanswered_request_times_out_in_sim_seconds_free_running(sitl_config):
    """The same against a free-running fake at 10x (an external vehicle's case): MAVSDK's
    per-send timeout is set to 0.5 s of sim time, so sixteen sends take 8 s of sim time (with
    MAVSDK's own wall-clock 0.5 s it would be 80 s)."""
    if sitl_config.connect:
        pytest.skip("cuts the link with the bundled fake's SIM_LINK_ULOSS")
    with launch(LaunchOptions(sim_speed=10.0)) as ap:
        drone = Drone(10.0)
        await drone.connect(ap.mavsdk_url)
        try:
            assert drone.request_timeout_wall_s == pytest.approx(0.05)  # 0.5 s sim at 10x
            took = await _arm_with_the_uplink_cut(drone)
        finally:
            await drone.close()
    assert took == pytest.approx(16 * 0.5, rel=0.15), took
