"""The pytest plugin's flight-card API, as a user's test suite would use it."""

from __future__ import annotations

import itertools

import pytest

from sitl_harness.drone import Drone
from sitl_harness.geo import GeoPoint, TrackFrame

pytestmark = pytest.mark.sitl


async def test_flight_card_reads_like_a_flight(card):
    await card.wait_until_ready()
    home = GeoPoint(card.tel.home_lat, card.tel.home_lon)
    # A 20 m line to the north-east of home.
    a2 = TrackFrame(home, GeoPoint(home.lat_deg + 1e-3, home.lon_deg)).to_geodetic(14.1, 14.1, 0)
    a2 = GeoPoint(a2[0], a2[1])
    await card.arm()
    await card.takeoff(2.5)
    runner = await card.track(home, a2, altitude_m=4.0, speed_m_s=3.0, control="velocity")
    card.assert_within(a2, 0.5)
    # The card flew the runner's stages, in order, back to back, each taking sim time.
    st = runner.result.stage_times
    names = ["climb", "offboard", "track", "hold"]
    assert list(st) == names, st
    for a, b in itertools.pairwise(names):
        assert st[a][1] == st[b][0] and st[a][0] < st[a][1], st
    # 20 m at up to 3 m/s, with a 1 m/s^2 ramp and braking into A2: no faster than the speed
    # allows, not much slower.
    track_s = st["track"][1] - st["track"][0]
    assert 20.0 / 3.0 < track_s < 3 * 20.0 / 3.0, track_s
    await card.land()
    await card.wait_until_disarmed()
    card.assert_within(a2, 0.5)


@pytest.mark.sitl_home(10.250546006300228, 105.96175657854099, 5.0)
async def test_sitl_home_and_the_vehicle_factory(card, sitl_vehicle_factory, sitl_config):
    """The marker puts the card's vehicle at the paper's A1; the factory launches another
    anywhere, stopped after the test."""
    if sitl_config.connect:
        pytest.skip("homes are the bundled fake's")
    await card.wait_until_ready()
    card.assert_home_within(1.0)
    card.assert_within((10.250546006300228, 105.96175657854099), 1.0)
    assert card.tel.home_alt == pytest.approx(5.0, abs=0.5)
    url = sitl_vehicle_factory(home=(47.0, 8.0, 400.0))
    other = Drone(sitl_config.sim_speed, lockstep=True)
    await other.connect(url)
    try:
        await other.wait_until_ready(30.0)
        assert (other.tel.home_lat, other.tel.home_lon) == pytest.approx((47.0, 8.0), abs=1e-6)
        assert other.tel.home_alt == pytest.approx(400.0, abs=0.5)
    finally:
        await other.close()
