"""The fake autopilot's plain-float WGS84 conversions agree with pymap3d."""

import pymap3d
import pytest

from fake_autopilot.geodesy import GeoOrigin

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
