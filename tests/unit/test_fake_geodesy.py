"""The fake autopilot's plain-float WGS84 conversions agree with pymap3d."""

import pymap3d
import pytest

from fake_autopilot.geodesy import GeoOrigin

PX4_HOME = (47.397742, 8.545594, 488.0)
CASES = [(10.25, 105.96, 0.0), (47.397742, 8.545594, 488.0), (-33.9, 151.2, 50.0), (69.6, 18.9, 5)]


@pytest.mark.parametrize("lat0,lon0,alt0", CASES)
@pytest.mark.parametrize("ned", [(0, 0, 0), (15.1, -3.2, -5.0), (-2500.0, 4000.0, -120.0)])
def test_round_trip_matches_pymap3d(lat0, lon0, alt0, ned):
    o = GeoOrigin(lat0, lon0, alt0)
    lat, lon, alt = o.to_geodetic(*ned)
    rlat, rlon, ralt = pymap3d.ned2geodetic(*ned, lat0, lon0, alt0)
    assert lat == pytest.approx(rlat, abs=1e-10)
    assert lon == pytest.approx(rlon, abs=1e-10)
    assert alt == pytest.approx(ralt, abs=1e-6)
    back = o.to_ned(lat, lon, alt)
    assert back == pytest.approx(ned, abs=1e-6)
    assert o.to_ned(rlat, rlon, ralt) == pytest.approx(
        pymap3d.geodetic2ned(rlat, rlon, ralt, lat0, lon0, alt0), abs=1e-6
    )


POLAR = [(90.0, 0.0, 0.0), (-90.0, 0.0, 1.0), (-90.0, 180.0, 2800.0), (89.9999, -179.9, 10.0)]


@pytest.mark.parametrize("lat0,lon0,alt0", POLAR)
@pytest.mark.parametrize("ned", [(0, 0, 0), (15.1, -3.2, -5.0), (-2500.0, 4000.0, -120.0)])
def test_poles_are_ordinary_points(lat0, lon0, alt0, ned):
    """An origin on (or next to) a pole: what DO_SET_HOME with lat = -90 does."""
    o = GeoOrigin(lat0, lon0, alt0)
    rlat, rlon, ralt = pymap3d.ned2geodetic(*ned, lat0, lon0, alt0)
    lat, lon, alt = o.to_geodetic(*ned)
    assert lat == pytest.approx(rlat, abs=1e-9)
    assert alt == pytest.approx(ralt, abs=1e-6)
    if abs(rlat) < 90.0 - 1e-9:  # at the pole itself every longitude is the same point
        assert (lon - rlon + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-8)
    assert o.to_ned(lat, lon, alt) == pytest.approx(ned, abs=1e-6)


@pytest.mark.parametrize("lat", [90.0, -90.0])
@pytest.mark.parametrize("alt", [0.0, 1.0, 9000.0, -500.0])
def test_a_pole_seen_from_elsewhere(lat, alt):
    """The pole as a point far from the origin (home at the pole, vehicle in Zürich)."""
    o = GeoOrigin(47.397742, 8.545594, 488.0)
    ned = o.to_ned(lat, 0.0, alt)
    assert ned == pytest.approx(pymap3d.geodetic2ned(lat, 0.0, alt, *PX4_HOME), abs=1e-5)
    back_lat, _, back_alt = o.to_geodetic(*ned)
    assert back_lat == pytest.approx(lat, abs=1e-9)
    assert back_alt == pytest.approx(alt, abs=1e-5)
