"""Tests for sitl_harness.metrics: Table I's orbital error, eq. (27) and the flight metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from geographiclib.geodesic import Geodesic

from sitl_harness.geo import EARTH_RADIUS_M, GeoPoint, TrackFrame, eq4_distance
from sitl_harness.metrics import (
    compute_metrics,
    foot_point_pairing,
    orbital_error,
    rmse,
    stage_durations,
    time_pairing,
)

# Table I: (setting distance, actual distance, orbital error %) as printed
TABLE_I = {
    1: (15.504, 15.714, 1.34),
    2: (15.814, 16.037, 1.39),
    3: (16.791, 16.997, 1.21),
    4: (16.769, 16.985, 1.27),
    5: (16.889, 17.112, 1.30),
}
A1 = GeoPoint(10.250546006300228, 105.96175657854099)
A2_TEST2 = GeoPoint(10.2504039416131, 105.961756776205)


@pytest.mark.parametrize("test_no", sorted(TABLE_I))
def test_orbital_error_reproduces_table_i(test_no: int) -> None:
    setting, actual, printed = TABLE_I[test_no]
    pct = 100.0 * orbital_error(actual, setting)
    assert abs(pct - printed) <= 0.005 + 1e-12  # to the printed 0.01 %
    assert round(pct, 2) == printed


def test_dividing_by_setting_reproduces_no_row() -> None:
    for setting, actual, printed in TABLE_I.values():
        assert round(100.0 * (actual - setting) / setting, 2) != printed


def test_orbital_error_basics() -> None:
    assert orbital_error(10.0, 10.0) == 0.0
    assert orbital_error(10.0, 9.0) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        orbital_error(0.0, 1.0)


def test_rmse_eq27() -> None:
    assert rmse(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0])) == 0.0
    assert rmse(np.array([0.0, 0.0]), np.array([3.0, 4.0])) == pytest.approx(math.sqrt(12.5))
    rng = np.random.default_rng(2)
    tau = rng.normal(size=500)
    lam = tau + rng.normal(scale=0.3, size=500)
    by_hand = math.sqrt(sum((t - x) ** 2 for t, x in zip(tau, lam, strict=True)) / 500)
    assert rmse(tau, lam) == pytest.approx(by_hand, rel=1e-12)
    assert rmse(tau, lam) == rmse(lam, tau)
    with pytest.raises(ValueError):
        rmse(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        rmse(np.zeros(0), np.zeros(0))


def test_stage_durations_from_start_times() -> None:
    d = stage_durations({"takeoff": 1.0, "track": 11.0, "land": 25.0, "hold": 20.0}, 40.0)
    assert d == {"takeoff": 10.0, "track": 9.0, "hold": 5.0, "land": 15.0}


def _synthetic_flight(
    frame: TrackFrame,
    *,
    speed: float = 2.0,
    lag_m: float = 0.0,
    cross_m: float = 0.0,
    overshoot_m: float = 0.2,
    dt: float = 0.05,
):
    """Track A1->A2 at constant speed, lag_m behind a reference leaving A1 at t = 10 s."""
    length = frame.length_m
    t = np.arange(0.0, 10.0 + length / speed + 5.0, dt)
    along = np.clip(speed * (t - 10.0) - lag_m, 0.0, length + overshoot_m)
    n, e = frame.point_at_many(along, np.full_like(along, cross_m))
    lat, lon, alt = frame.to_geodetic_many(n, e, -5.0)
    mask = (t >= 10.0) & (along < length)
    return t, lat, lon, alt, mask


def test_compute_metrics_cross_offset_and_lag() -> None:
    frame = TrackFrame(A1, A2_TEST2)
    lag, off = 0.24, 0.04
    t, lat, lon, alt, mask = _synthetic_flight(frame, lag_m=lag, cross_m=off)
    roll = np.full_like(t, 0.1)
    pitch = np.zeros_like(t)
    stages = {"takeoff": 0.0, "track": 10.0, "hold": float(t[mask][-1]), "land": float(t[-1])}
    m = compute_metrics(
        frame, t, lat, lon, alt, roll, pitch, mask, lat[-1], lon[-1], stages, speed_m_s=2.0
    )
    assert m.setting_distance_m == pytest.approx(eq4_distance(A1, A2_TEST2))
    assert m.setting_distance_wgs84_m == pytest.approx(frame.length_m)
    # final position: 0.2 m past A2, 0.04 m right of the line. (It is given as lat/lon only and
    # evaluated at ground level: at 5 m altitude the plumb line 16 m away is tilted 2.5 urad,
    # a 13 um shift, hence the 0.1 mm tolerance.)
    assert m.final_error_m == pytest.approx(math.hypot(0.2, off), abs=1e-4)
    assert m.final_along_m == pytest.approx(frame.length_m + 0.2, abs=1e-4)
    assert m.final_cross_m == pytest.approx(off, abs=1e-4)
    assert m.actual_distance_wgs84_m == pytest.approx(math.hypot(frame.length_m + 0.2, off))
    assert m.actual_distance_m == pytest.approx(
        eq4_distance(A1, GeoPoint(lat[-1], lon[-1])), rel=1e-12
    )
    # orbital error from eq. (4)'s distances computed independently: eq. (4) is, for lines of
    # metres, the great-circle distance on its sphere of radius Er (geographiclib)
    sphere = Geodesic(EARTH_RADIUS_M, 0.0)
    setting = sphere.Inverse(A1.lat_deg, A1.lon_deg, A2_TEST2.lat_deg, A2_TEST2.lon_deg)["s12"]
    actual = sphere.Inverse(A1.lat_deg, A1.lon_deg, lat[-1], lon[-1])["s12"]
    assert m.orbital_error_pct == pytest.approx(100 * (actual - setting) / actual, abs=1e-5)
    assert m.orbital_error_pct == pytest.approx(1.25, abs=0.02)  # 0.2 m past A2 on a 15.8 m line
    # cross-track statistics
    assert m.cross_track_rmse_m == pytest.approx(off, abs=1e-8)
    assert m.cross_track_max_m == pytest.approx(off, abs=1e-8)
    assert m.cross_track_p95_m == pytest.approx(off, abs=1e-8)
    # time pairing: the lag is an along-track error, i.e. latitude on this north-south line
    m_per_deg_lat = 110_600.0  # ~ meridional metres per degree at 10 N
    assert m.rmse_along_time_m == pytest.approx(lag, rel=0.05)  # reference clipped at start
    assert m.rmse_la_time_deg == pytest.approx(lag / m_per_deg_lat, rel=0.07)
    # foot-point pairing: no along-track error; La ~ 0, Lo ~ cross offset in lon degrees
    assert m.rmse_la_foot_deg < 1e-8
    m_per_deg_lon = 111_320.0 * math.cos(math.radians(A1.lat_deg))
    assert m.rmse_lo_foot_deg == pytest.approx(off / m_per_deg_lon, rel=0.01)
    # the same in metres: north (La) and east (Lo) components in the tangent plane
    assert m.rmse_la_foot_m < 1e-4 and m.rmse_lo_foot_m == pytest.approx(off, rel=1e-3)
    assert m.rmse_la_time_m == pytest.approx(lag, rel=0.05)
    assert m.rmse_lo_time_m == pytest.approx(off, rel=0.01)  # the cross offset, as foot
    # attitude (Fig. 7)
    assert m.max_roll_deg == pytest.approx(math.degrees(0.1))
    assert m.max_pitch_deg == 0.0
    assert m.tilt_rms_deg == pytest.approx(math.degrees(0.1))
    assert m.tilt_max_deg == pytest.approx(math.degrees(0.1))
    # flown path during tracking and durations
    # (a straight flight from A1 until the last sample before A2, at most one 0.1 m step short)
    assert frame.length_m - 0.1 - 1e-6 <= m.flown_path_length_m <= frame.length_m
    assert m.tracking_duration_s == pytest.approx(float(t[mask][-1] - t[mask][0]))
    assert m.stage_durations_s["track"] == pytest.approx(float(t[mask][-1]) - 10.0)
    assert m.n_tracking_samples == int(mask.sum())


def test_time_pairing_without_lag_is_zero() -> None:
    frame = TrackFrame(A1, A2_TEST2)
    t, lat, lon, alt, mask = _synthetic_flight(frame)
    z = np.zeros_like(t)
    m = compute_metrics(frame, t, lat, lon, alt, z, z, mask, lat[-1], lon[-1], speed_m_s=2.0)
    assert m.rmse_along_time_m < 1e-6
    assert m.rmse_la_time_deg < 1e-10 and m.rmse_lo_time_deg < 1e-10
    # speed estimated from the samples when not given
    m2 = compute_metrics(frame, t, lat, lon, alt, z, z, mask, lat[-1], lon[-1])
    assert m2.reference_speed_m_s == pytest.approx(2.0, rel=1e-6)
    assert m2.rmse_along_time_m < 1e-5


def test_pairing_functions() -> None:
    frame = TrackFrame(A1, A2_TEST2)
    n, e = frame.point_at_many(np.array([-1.0, 3.0, 100.0]), np.array([0.5, -0.2, 0.0]))
    fn, fe = foot_point_pairing(frame, n, e)
    along, cross = frame.track_many(fn, fe)
    assert np.allclose(along, [0.0, 3.0, frame.length_m]) and np.allclose(cross, 0.0)
    tn, te = time_pairing(frame, np.array([9.0, 10.0, 11.0, 100.0]), 10.0, 2.0)
    along, cross = frame.track_many(tn, te)
    assert np.allclose(along, [0.0, 0.0, 2.0, frame.length_m]) and np.allclose(cross, 0.0)


def test_to_dict_is_json_and_handles_no_tracking() -> None:
    frame = TrackFrame(A1, A2_TEST2)
    t, lat, lon, alt, mask = _synthetic_flight(frame)
    z = np.zeros_like(t)
    m = compute_metrics(frame, t, lat, lon, alt, z, z, mask, lat[-1], lon[-1], {"track": 10.0})
    d = m.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["n_tracking_samples"] == int(mask.sum())
    assert all(isinstance(v, float | int | dict | type(None)) for v in d.values())
    none = compute_metrics(
        frame, t, lat, lon, alt, z, z, np.zeros_like(mask), lat[-1], lon[-1]
    ).to_dict()
    json.dumps(none, allow_nan=False)
    assert none["rmse_la_time_deg"] is None and none["cross_track_rmse_m"] is None
    assert none["n_tracking_samples"] == 0
    assert none["final_error_m"] == pytest.approx(0.2, abs=1e-4)


def test_compute_metrics_rejects_mismatched_arrays() -> None:
    frame = TrackFrame(A1, A2_TEST2)
    t = np.arange(5.0)
    with pytest.raises(ValueError, match="lat"):
        compute_metrics(
            frame, t, np.zeros(4), np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5),
            np.ones(5, bool), A1.lat_deg, A1.lon_deg,
        )  # fmt: skip


def test_rmse_of_longitudes_wraps_the_differences() -> None:
    assert rmse(np.array([179.99999]), np.array([-179.99999]), degrees=True) == pytest.approx(
        2e-5, abs=1e-12
    )
    assert rmse(np.array([-180.0, 180.0]), np.array([180.0, -180.0]), degrees=True) == 0.0
    assert rmse(np.array([10.0]), np.array([-350.0]), degrees=True) == pytest.approx(0.0, abs=1e-12)


def _metres_per_degree(lat: float) -> tuple[float, float]:
    """(metres per degree of latitude, of longitude) at ``lat`` (geographiclib)."""
    d = 1e-6
    g = Geodesic.WGS84
    return (g.Inverse(lat - d / 2, 0.0, lat + d / 2, 0.0)["s12"] / d,
            g.Inverse(lat, 0.0, lat, d)["s12"] / d)  # fmt: skip


@pytest.mark.parametrize(
    "a1, a2",
    [
        (GeoPoint(0.0, 179.9999), GeoPoint(0.00015, -179.9999)),  # north-east across 180
        (GeoPoint(-16.5, -179.99995), GeoPoint(-16.5002, 179.99993)),  # south-west across 180
        (GeoPoint(89.5, 30.0), GeoPoint(89.5002, 30.0)),  # 55 km from the north pole
        (GeoPoint(-88.0, 179.999), GeoPoint(-88.0002, -179.999)),  # far south, across 180
    ],
)
def test_metrics_anywhere_on_earth(a1: GeoPoint, a2: GeoPoint) -> None:
    """A flight 0.04 m right of the line, 0.2 m past A2: D and the orbital error as geographiclib
    says, RMSE Lo the short way round (it was ~360 deg across the antimeridian), and the metres
    columns equal to the offsets wherever the degrees mislead."""
    frame = TrackFrame(a1, a2)
    off = 0.04
    t, lat, lon, alt, mask = _synthetic_flight(frame, cross_m=off)
    z = np.zeros_like(t)
    m = compute_metrics(frame, t, lat, lon, alt, z, z, mask, lat[-1], lon[-1], speed_m_s=2.0)
    sphere = Geodesic(EARTH_RADIUS_M, 0.0)
    setting = sphere.Inverse(a1.lat_deg, a1.lon_deg, a2.lat_deg, a2.lon_deg)["s12"]
    wgs = Geodesic.WGS84.Inverse(a1.lat_deg, a1.lon_deg, a2.lat_deg, a2.lon_deg)
    assert 15.0 < wgs["s12"] < 40.0
    assert m.setting_distance_wgs84_m == pytest.approx(wgs["s12"], abs=1e-6)
    assert m.actual_distance_wgs84_m == pytest.approx(math.hypot(wgs["s12"] + 0.2, off), abs=1e-4)
    if abs(a1.lat_deg) < 80:  # eq. (4) scales longitude by cos(la1): near a pole it is not a
        # great-circle distance (the WGS84 columns are the ones that hold there)
        actual = sphere.Inverse(a1.lat_deg, a1.lon_deg, lat[-1], lon[-1])["s12"]
        assert m.setting_distance_m == pytest.approx(setting, rel=1e-6)
        assert m.orbital_error_pct == pytest.approx(100 * (actual - setting) / actual, abs=1e-4)
    # cross-track offset, split into north and east by the line's bearing
    azi = math.radians(wgs["azi1"])
    east_m, north_m = off * abs(math.cos(azi)), off * abs(math.sin(azi))
    assert m.rmse_lo_foot_m == pytest.approx(east_m, abs=1e-4)
    assert m.rmse_la_foot_m == pytest.approx(north_m, abs=1e-4)
    m_lat, m_lon = _metres_per_degree(a1.lat_deg)
    assert m.rmse_lo_foot_deg == pytest.approx(east_m / m_lon, abs=2e-4 / m_lon)
    assert m.rmse_la_foot_deg == pytest.approx(north_m / m_lat, abs=2e-4 / m_lat)
    assert m.rmse_lo_time_deg < 1e-3 and m.rmse_lo_time_m < 0.05
    assert m.cross_track_rmse_m == pytest.approx(off, abs=1e-6)
