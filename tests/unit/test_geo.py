"""Tests for sitl_harness.geo: the paper's eqs. (2)-(6) and the WGS84 track frame."""

from __future__ import annotations

import math
import random
import timeit

import numpy as np
import pymap3d
import pytest
from geographiclib.geodesic import Geodesic

from sitl_harness.geo import (
    EARTH_RADIUS_M,
    GeoPoint,
    TrackFrame,
    eq2_deltas,
    eq2_line_coefficients,
    eq3_radians,
    eq4_distance,
    eq5_track_angle,
    eq6_cross_track,
    wrap_180,
    wrap_pi,
)

# Table I, as printed in the paper (Sect. IV): A1 is shared by all five tests.
A1 = GeoPoint(10.250546006300228, 105.96175657854099)
A2 = {
    1: GeoPoint(10.2504098802617, 105.961759458414),
    2: GeoPoint(10.2504039416131, 105.961756776205),
    3: GeoPoint(10.2503975401149, 105.961759260749),
    4: GeoPoint(10.2503953635649, 105.961757446757),
    5: GeoPoint(10.250394283607, 105.961755744337),
}
PRINTED_D = {1: 15.504, 2: 15.814, 3: 16.791, 4: 16.769, 5: 16.889}
# Eq. (4) is an equirectangular distance on the sphere of radius Er: for lines of metres it is
# the great-circle distance on that sphere, computed independently here by geographiclib.
SPHERE = Geodesic(EARTH_RADIUS_M, 0.0)


def sphere_distance(p: GeoPoint, q: GeoPoint) -> float:
    return SPHERE.Inverse(p.lat_deg, p.lon_deg, q.lat_deg, q.lon_deg)["s12"]


@pytest.mark.parametrize("test_no", [2, 4, 5])
def test_eq4_reproduces_printed_setting_distance_truncated(test_no: int) -> None:
    d = eq4_distance(A1, A2[test_no])
    # "Setting distance" is eq. (4) truncated (not rounded) to the millimetre.
    assert PRINTED_D[test_no] <= d < PRINTED_D[test_no] + 1e-3


@pytest.mark.parametrize("test_no", [1, 3])
def test_eq4_on_inconsistent_rows(test_no: int) -> None:
    # Note §6: tests 1 and 3 do not follow from their coordinates.
    d = eq4_distance(A1, A2[test_no])
    assert abs(d - sphere_distance(A1, A2[test_no])) <= 1e-6
    assert abs(d - PRINTED_D[test_no]) > 0.2  # the printed value is not eq. (4)


@pytest.mark.parametrize("test_no", [1, 2, 3, 4, 5])
def test_eq4_is_the_great_circle_distance_on_its_sphere(test_no: int) -> None:
    assert eq4_distance(A1, A2[test_no]) == pytest.approx(
        sphere_distance(A1, A2[test_no]), abs=1e-6
    )


# --- anywhere on Earth ---------------------------------------------------------------------------

# Lines across the antimeridian, both hemispheres (as (a1, a2)), a few tens of metres long.
ACROSS_180 = [
    (GeoPoint(0.0, 179.99999), GeoPoint(0.0, -179.99999)),
    (GeoPoint(-16.5, 179.99995), GeoPoint(-16.5002, -179.99993)),
    (GeoPoint(65.0, -179.9998), GeoPoint(65.0001, 179.9998)),
    (GeoPoint(-45.0, -179.99999), GeoPoint(-45.0003, 179.99998)),
]


def test_wrap_180() -> None:
    assert wrap_180(180.0) == 180.0 and wrap_180(-180.0) == 180.0
    assert wrap_180(-359.99998) == pytest.approx(0.00002, abs=1e-12)
    assert wrap_180(359.0) == pytest.approx(-1.0) and wrap_180(-0.5) == -0.5
    vals = np.array([180.0, -180.0, 540.0, 0.1, -359.5, 1000.0])
    arr = wrap_180(vals)
    assert isinstance(arr, np.ndarray)
    assert np.all(arr > -180.0) and np.all(arr <= 180.0) and arr[1] == 180.0
    assert np.allclose(np.cos(np.radians(arr)), np.cos(np.radians(vals)))
    assert np.allclose(np.sin(np.radians(arr)), np.sin(np.radians(vals)))


@pytest.mark.parametrize("a1, a2", ACROSS_180)
def test_eq2_eq4_across_the_antimeridian(a1: GeoPoint, a2: GeoPoint) -> None:
    _, dlo = eq2_deltas(a1, a2)
    assert abs(dlo) < 1e-3  # the short way round, not ~360 deg
    assert eq4_distance(a1, a2) == pytest.approx(sphere_distance(a1, a2), abs=1e-4)
    # eq. (5): the bearing sign follows the short way (east when A2's longitude is just past -180)
    g = Geodesic.WGS84.Inverse(a1.lat_deg, a1.lon_deg, a2.lat_deg, a2.lon_deg)
    assert math.copysign(1.0, eq5_track_angle(a1, a2)) == math.copysign(1.0, g["azi1"])


@pytest.mark.parametrize("a1, a2", ACROSS_180)
def test_frame_across_the_antimeridian_against_geodesic(a1: GeoPoint, a2: GeoPoint) -> None:
    frame = TrackFrame(a1, a2)
    g = Geodesic.WGS84.Inverse(a1.lat_deg, a1.lon_deg, a2.lat_deg, a2.lon_deg)
    assert abs(frame.length_m - g["s12"]) < 1e-6
    assert abs(wrap_pi(frame.bearing_rad - math.radians(g["azi1"]))) < 1e-6


def test_eq6_across_the_antimeridian() -> None:
    a1, a2 = GeoPoint(-16.5, 179.99999), GeoPoint(-16.5002, 179.99999)  # due south along 180
    a, b, c = eq2_line_coefficients(a1, a2)
    for p in (a1, a2):
        assert abs(a * p.lat_deg - b * p.lon_deg + c) < 1e-10
    # A point 2.1 m east of the line, across 180 deg: right of a southward line is west, so < 0
    q = GeoPoint(-16.5001, -179.99999)
    m_per_deg = Geodesic.WGS84.Inverse(q.lat_deg, 0.0, q.lat_deg, 1e-5)["s12"] / 1e-5
    east_m = Geodesic.WGS84.Inverse(q.lat_deg, 179.99999, q.lat_deg, q.lon_deg)["s12"]
    assert eq6_cross_track(a1, a2, q) * m_per_deg == pytest.approx(-east_m, rel=1e-3)


@pytest.mark.parametrize(
    "a1, a2",
    [
        (GeoPoint(89.99, 0.0), GeoPoint(89.99, 90.0)),
        (GeoPoint(-89.5, 10.0), GeoPoint(-89.5, 12.0)),
        (GeoPoint(88.0, -179.99), GeoPoint(88.0001, 179.99)),
    ],
)
def test_nearest_pole_against_geodesic(a1: GeoPoint, a2: GeoPoint) -> None:
    frame = TrackFrame(a1, a2)
    pole_lat = 90.0 if a1.lat_deg > 0 else -90.0
    # the nearest point of the segment to the pole, by sampling it with geographiclib
    line = Geodesic.WGS84.InverseLine(a1.lat_deg, a1.lon_deg, a2.lat_deg, a2.lon_deg)
    best = min(
        Geodesic.WGS84.Inverse(pole_lat, 0.0, p["lat2"], p["lon2"])["s12"]
        for p in (line.Position(line.s13 * k / 2000) for k in range(2001))
    )
    name, dist = frame.nearest_pole()
    assert name == ("north" if pole_lat > 0 else "south")
    assert dist == pytest.approx(best, rel=2e-3)


def test_eq2_eq3_by_hand() -> None:
    a2 = A2[2]
    dla, dlo = eq2_deltas(A1, a2)
    assert dla == a2.lat_deg - A1.lat_deg and dlo == a2.lon_deg - A1.lon_deg
    d_la, d_lo = eq3_radians(A1, a2)
    assert d_la == pytest.approx(dla * math.pi / 180, rel=1e-15)
    assert d_lo == pytest.approx(dlo * math.pi / 180 * math.cos(math.radians(A1.lat_deg)))
    assert eq4_distance(A1, a2) == pytest.approx(EARTH_RADIUS_M * math.hypot(d_la, d_lo))


def test_eq2_line_passes_through_both_points() -> None:
    for a2 in A2.values():
        a, b, c = eq2_line_coefficients(A1, a2)
        for p in (A1, a2):
            assert abs(a * p.lat_deg - b * p.lon_deg + c) < 1e-10


def test_eq4_is_longer_than_wgs84_by_0_64_percent() -> None:
    for a2 in A2.values():
        s12 = Geodesic.WGS84.Inverse(A1.lat_deg, A1.lon_deg, a2.lat_deg, a2.lon_deg)["s12"]
        ratio = eq4_distance(A1, a2) / s12
        assert 1.0060 < ratio < 1.0068


def test_eq5_track_angle() -> None:
    # Table I lines run almost due south: eq. (5) is close to the true bearing (note §5)
    for a2 in A2.values():
        theta = eq5_track_angle(A1, a2)
        assert abs(abs(theta) - math.pi) < math.radians(1.5)
        assert abs(wrap_pi(theta - TrackFrame(A1, a2).bearing_rad)) < 1e-3
    # ... but 18 deg wrong on a 45 deg line at 60 N, since dlo is not scaled by cos(la1)
    a1 = GeoPoint(60.0, 10.0)
    a2 = GeoPoint(60.001, 10.002)
    true = TrackFrame(a1, a2).bearing_rad
    assert math.degrees(true) == pytest.approx(45.0, abs=0.1)
    assert math.degrees(eq5_track_angle(a1, a2) - true) == pytest.approx(18.4, abs=0.2)


def test_eq6_raises_for_east_west_line() -> None:
    a1 = GeoPoint(10.0, 100.0)
    a2 = GeoPoint(10.0, 100.001)
    with pytest.raises(ValueError, match="east-west"):
        eq6_cross_track(a1, a2, GeoPoint(10.00001, 100.0005))


@pytest.mark.parametrize("test_no", [1, 2, 3, 4, 5])
def test_eq6_matches_track_frame_for_short_lines(test_no: int) -> None:
    frame = TrackFrame(A1, A2[test_no])
    deg_to_m = math.pi / 180 * EARTH_RADIUS_M * math.cos(math.radians(A1.lat_deg))
    for along in (0.0, 5.0, 10.0, 15.0):
        for cross in (-5.0, -1.0, -0.1, 0.1, 1.0, 5.0):
            n, e = frame.point_at(along, cross)
            lat, lon, _ = frame.to_geodetic(n, e, 0.0)
            l6 = eq6_cross_track(A1, A2[test_no], GeoPoint(lat, lon))
            assert math.copysign(1.0, l6) == math.copysign(1.0, cross)
            assert l6 * deg_to_m == pytest.approx(cross, rel=5e-3)


def test_eq6_sign_for_northward_line() -> None:
    a1, a2 = GeoPoint(10.0, 100.0), GeoPoint(10.001, 100.0)
    assert eq6_cross_track(a1, a2, GeoPoint(10.0005, 100.0001)) > 0  # east of a north line
    assert eq6_cross_track(a1, a2, GeoPoint(10.0005, 99.9999)) < 0


# --- track frame -------------------------------------------------------------------------------


@pytest.mark.parametrize("test_no", [1, 2, 3, 4, 5])
def test_frame_length_and_bearing_against_geodesic(test_no: int) -> None:
    a2 = A2[test_no]
    frame = TrackFrame(A1, a2)
    g = Geodesic.WGS84.Inverse(A1.lat_deg, A1.lon_deg, a2.lat_deg, a2.lon_deg)
    assert abs(frame.length_m - g["s12"]) < 1e-6
    assert abs(wrap_pi(frame.bearing_rad - math.radians(g["azi1"]))) < 1e-7


def test_frame_points_against_geodesic() -> None:
    rng = random.Random(3)
    for lat0 in (-60.0, 0.0, 10.25, 45.0, 75.0):
        a1 = GeoPoint(lat0, 33.3, 0.0)
        frame = TrackFrame(a1, GeoPoint(lat0 - 0.0002, 33.3))
        for _ in range(50):
            azi = rng.uniform(-180.0, 180.0)
            s = rng.uniform(0.1, 200.0)
            d = Geodesic.WGS84.Direct(a1.lat_deg, a1.lon_deg, azi, s)
            n, e, _ = frame.to_ned(d["lat2"], d["lon2"], 0.0)
            # tangent-plane distortion at 200 m is ~1e-8 m
            assert abs(math.hypot(n, e) - s) < 1e-6
            assert abs(wrap_pi(math.atan2(e, n) - math.radians(azi))) < 1e-7


def test_scalar_conversions_match_pymap3d_and_round_trip() -> None:
    rng = random.Random(5)
    for lat0 in (-89.0, -30.0, 0.0, 10.250546006300228, 60.0, 89.5):
        a1 = GeoPoint(lat0, -120.0, 35.0)
        frame = TrackFrame(a1, GeoPoint(lat0 + 0.0003 if lat0 < 89 else lat0 - 0.0003, -120.0))
        for _ in range(50):
            n, e, d = (rng.uniform(-3000.0, 3000.0) for _ in range(3))
            lat, lon, alt = frame.to_geodetic(n, e, d)
            ref = pymap3d.ned2geodetic(n, e, d, a1.lat_deg, a1.lon_deg, a1.alt_m)
            assert abs(lat - ref[0]) < 1e-10 and abs(wrap_pi(math.radians(lon - ref[1]))) < 1e-11
            assert abs(alt - ref[2]) < 1e-6
            back = frame.to_ned(lat, lon, alt)
            assert max(abs(back[0] - n), abs(back[1] - e), abs(back[2] - d)) < 1e-6
            ref_ned = pymap3d.geodetic2ned(lat, lon, alt, a1.lat_deg, a1.lon_deg, a1.alt_m)
            assert max(abs(x - y) for x, y in zip(back, ref_ned, strict=True)) < 1e-6


def test_vectorised_matches_scalar() -> None:
    frame = TrackFrame(A1, A2[4])
    rng = np.random.default_rng(1)
    n = rng.uniform(-30, 30, 100)
    e = rng.uniform(-30, 30, 100)
    d = rng.uniform(-10, 0, 100)
    lat, lon, alt = frame.to_geodetic_many(n, e, d)
    nn, ee, dd = frame.to_ned_many(lat, lon, alt)
    assert np.max(np.abs(nn - n)) < 1e-6 and np.max(np.abs(ee - e)) < 1e-6
    assert np.max(np.abs(dd - d)) < 1e-6
    along, cross = frame.track_many(n, e)
    for i in range(0, 100, 7):
        la, lo, _ = frame.to_geodetic(n[i], e[i], d[i])
        assert abs(la - lat[i]) < 1e-11 and abs(lo - lon[i]) < 1e-11
        a_i, c_i = frame.track(n[i], e[i])
        assert abs(a_i - along[i]) < 1e-12 and abs(c_i - cross[i]) < 1e-12
    pn, pe = frame.point_at_many(along, cross)
    assert np.max(np.abs(pn - n)) < 1e-12 and np.max(np.abs(pe - e)) < 1e-12


def test_track_coordinates_and_cross_track_sign() -> None:
    frame = TrackFrame(A1, A2[1])  # runs almost due south
    assert abs(abs(frame.bearing_rad) - math.pi) < math.radians(1.5)
    n2, e2 = frame.a2_ne
    along, cross = frame.track(n2, e2)
    assert along == pytest.approx(frame.length_m) and abs(cross) < 1e-12
    assert frame.track(0.0, 0.0) == (0.0, 0.0)
    # flying south, right is west: a point west of the line has positive cross-track
    n, e = frame.point_at(frame.length_m / 2, 2.0)
    lat, lon, _ = frame.to_geodetic(n, e, 0.0)
    mid_lon = 0.5 * (A1.lon_deg + A2[1].lon_deg)
    assert lon < mid_lon
    assert frame.track(*frame.to_ned(lat, lon, 0.0)[:2])[1] == pytest.approx(2.0, abs=1e-9)
    # a northward line: right is east
    north = TrackFrame(GeoPoint(10.0, 100.0), GeoPoint(10.001, 100.0))
    assert north.track(10.0, 1.0)[1] == pytest.approx(1.0)
    assert north.track(10.0, -1.0)[1] == pytest.approx(-1.0)
    # an eastward line (along a parallel, which curves 1.5 urad poleward over 110 m): right is south
    east = TrackFrame(GeoPoint(10.0, 100.0), GeoPoint(10.0, 100.001))
    assert east.bearing_rad == pytest.approx(math.pi / 2 - 1.52e-6, abs=1e-7)
    assert east.track(-1.0, 5.0)[1] == pytest.approx(1.0, abs=1e-4)


def test_frame_rejects_bad_points() -> None:
    with pytest.raises(ValueError):
        TrackFrame(GeoPoint(91.0, 0.0), GeoPoint(0.0, 0.0))
    with pytest.raises(ValueError):
        TrackFrame(GeoPoint(float("nan"), 0.0), GeoPoint(0.0, 0.0))
    degenerate = TrackFrame(GeoPoint(1.0, 2.0), GeoPoint(1.0, 2.0))
    assert degenerate.length_m == 0.0
    with pytest.raises(ValueError):
        degenerate.track(1.0, 1.0)


def test_scalar_calls_are_cheap() -> None:
    frame = TrackFrame(A1, A2[3])
    n_calls = 2000
    t_ned = timeit.timeit(lambda: frame.to_ned(10.2505, 105.96176, 5.0), number=n_calls)
    t_geo = timeit.timeit(lambda: frame.to_geodetic(3.0, -2.0, -5.0), number=n_calls)
    t_trk = timeit.timeit(lambda: frame.track(3.0, -2.0), number=n_calls)
    for t in (t_ned, t_geo, t_trk):
        assert t / n_calls < 50e-6


def test_wrap_pi() -> None:
    assert wrap_pi(math.pi) == math.pi
    assert wrap_pi(-math.pi) == math.pi
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(0.0) == 0.0
    assert wrap_pi(-0.5) == -0.5
    assert wrap_pi(2 * math.pi + 0.25) == pytest.approx(0.25)
    assert wrap_pi(-7.0) == pytest.approx(-7.0 + 2 * math.pi)
    arr = wrap_pi(np.array([math.pi, -math.pi, 3 * math.pi, 0.1, -7.0, 100.0]))
    assert isinstance(arr, np.ndarray)
    assert np.all(arr > -math.pi) and np.all(arr <= math.pi)
    assert arr[1] == math.pi
    assert np.allclose(np.cos(arr), np.cos([math.pi, -math.pi, 3 * math.pi, 0.1, -7.0, 100.0]))
