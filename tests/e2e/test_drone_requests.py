"""MAVSDK requests through the tester object over a link that loses them: MAVSDK's per-attempt
timeout is kept in sim seconds, and a request MAVSDK gave up on is sent again while the vehicle
is still heard (``Drone._do``)."""

from __future__ import annotations

import pytest

from sitl_harness.drone import (
    MIN_REQUEST_TIMEOUT_WALL_S,
    REQUEST_TIMEOUT_SIM_S,
    Drone,
    VehicleError,
)

pytestmark = pytest.mark.sitl


async def test_unanswered_request_times_out_in_sim_seconds(drone: Drone, sitl_config):
    if sitl_config.connect:
        pytest.skip("cuts the link with the bundled fake's SIM_LINK_ULOSS")
    expected_wall = max(MIN_REQUEST_TIMEOUT_WALL_S, REQUEST_TIMEOUT_SIM_S / sitl_config.speed)
    assert drone.request_timeout_wall_s == pytest.approx(expected_wall)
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
    per_send = drone.request_timeout_wall_s * sitl_config.speed  # sim s
    assert took == pytest.approx(16 * per_send, rel=0.15), took
