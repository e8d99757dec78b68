"""Geofence breach actions (GF_ACTION) on the parameter limits (GF_MAX_HOR_DIST, GF_MAX_VER_DIST)
and on a fence uploaded with MAVSDK's Geofence plugin, flown with real MAVSDK against the real
fake in lockstep; and a goto outside is not applied."""

from __future__ import annotations

import math

import pytest
from mavsdk.asyncio.plugins.geofence import (
    Circle,
    FenceType,
    GeofenceAsync,
    GeofenceData,
    Point,
    Polygon,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl

M_PER_DEG_LAT = 111_320.0
FENCE_M = 10.0


def _north(drone: Drone) -> float:
    return (drone.tel.lat - drone.tel.home_lat) * M_PER_DEG_LAT


async def _airborne(params: dict[str, float], seed: int = 3) -> tuple:
    ap = launch(LaunchOptions(lockstep=True, seed=seed, params=params))
    drone = Drone(math.inf, lockstep=True)
    await drone.connect(ap.mavsdk_url)
    await drone.wait_until_ready()
    await drone.arm()
    await drone.takeoff(3.0)
    return ap, drone


async def _fly_north(drone: Drone, speed: float, until_s: float, stop) -> None:
    """Offboard velocity north, re-sent at 20 Hz of sim time, until ``stop()`` or ``until_s``."""
    await drone.set_velocity_ned(speed, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    end = drone.clock.now() + until_s
    while drone.clock.now() < end and not stop():
        await drone.set_velocity_ned(speed, 0.0, 0.0, 0.0)
        await drone.clock.sleep(0.05)


@pytest.mark.parametrize(
    ("action", "mode", "word"),
    [
        (1, FlightMode.OFFBOARD, ""),
        (2, FlightMode.HOLD, ", holding"),
        (3, FlightMode.RETURN_TO_LAUNCH, ", returning"),
        (5, FlightMode.LAND, ", landing"),
    ],
    ids=["warn", "hold", "rtl", "land"],
)
async def test_horizontal_breach_runs_gf_action(action, mode, word):
    params = {"GF_ACTION": action, "GF_MAX_HOR_DIST": FENCE_M, "RTL_RETURN_ALT": 5.0}
    ap, drone = await _airborne(params)
    t = drone.tel
    try:
        await _fly_north(drone, 3.0, 12.0, lambda: t.flight_mode != FlightMode.OFFBOARD
                         or _north(drone) > FENCE_M + 4.0)  # fmt: skip
        assert drone.saw_status(f"Geofence breached (distance){word}")
        assert t.flight_mode == mode
        if action == 1:  # warn only: it flew on
            assert _north(drone) > FENCE_M + 3.5
            return
        await drone.wait_until(lambda: math.hypot(t.vn, t.ve) < 0.2, 10.0, "stopped")
        if action == 2:  # braked just beyond the fence and holds there
            assert FENCE_M < _north(drone) < FENCE_M + 3.0
            await drone.clock.sleep(3.0)
            assert FENCE_M < _north(drone) < FENCE_M + 3.0 and t.in_air
        if action == 3:
            await drone.wait_until(lambda: not t.armed, 60.0, "RTL lands and disarms")
            assert abs(_north(drone)) < 1.0
        if action == 5:
            await drone.wait_until(lambda: not t.armed, 30.0, "lands and disarms")
            assert FENCE_M < _north(drone) < FENCE_M + 3.0
    finally:
        await drone.close()
        ap.stop()


async def test_vertical_breach_holds_below_the_ceiling_and_a_goto_outside_is_not_applied():
    ap, drone = await _airborne({"GF_ACTION": 2, "GF_MAX_VER_DIST": 6.0, "GF_MAX_HOR_DIST": 20.0})
    t = drone.tel
    try:
        # A goto beyond 20 m: not applied (PX4's navigator), the vehicle stays put in Hold.
        await drone.goto(t.home_lat + 30.0 / M_PER_DEG_LAT, t.home_lon, t.home_alt + 3.0, 0.0)
        await drone.clock.sleep(3.0)
        assert drone.saw_status("Reposition is outside geofence")
        assert abs(_north(drone)) < 0.3 and t.flight_mode == FlightMode.HOLD
        # Climb in offboard through the 6 m ceiling: Hold just above it.
        await drone.set_velocity_ned(0.0, 0.0, -1.5, 0.0)
        await drone.start_offboard()
        end = drone.clock.now() + 10.0
        while drone.clock.now() < end and t.flight_mode == FlightMode.OFFBOARD:
            await drone.set_velocity_ned(0.0, 0.0, -1.5, 0.0)
            await drone.clock.sleep(0.05)
        assert drone.saw_status("Geofence breached (altitude), holding")
        assert t.flight_mode == FlightMode.HOLD
        await drone.clock.sleep(3.0)
        assert 6.0 < t.rel_alt < 7.0, t.rel_alt
    finally:
        await drone.close()
        ap.stop()


async def test_no_limits_no_fence():
    """GF_ACTION 2 (PX4's default) with both limits 0 (off): a long flight is not touched."""
    ap, drone = await _airborne({})
    t = drone.tel
    try:
        await _fly_north(drone, 5.0, 8.0, lambda: False)
        assert _north(drone) > 30.0 and t.flight_mode == FlightMode.OFFBOARD
        assert not drone.saw_status("Geofence")
    finally:
        await drone.close()
        ap.stop()


async def test_an_uploaded_inclusion_polygon_is_the_fence_and_its_breach_holds():
    """A square of +-10 m about home and an exclusion circle far away uploaded through MAVSDK's
    Geofence plugin, GF_ACTION 2: flying north, the vehicle holds just beyond the square's north
    edge (inside one inclusion area is enough); after clear_geofence it flies on past it."""
    ap, drone = await _airborne({"GF_ACTION": 2})
    t = drone.tel
    try:
        lat0, lon0 = t.home_lat, t.home_lon
        dlat = FENCE_M / M_PER_DEG_LAT
        dlon = FENCE_M / (M_PER_DEG_LAT * math.cos(math.radians(lat0)))
        square = [
            Point(lat0 + a * dlat, lon0 + b * dlon) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        geofence = GeofenceAsync(drone.system)
        far = Circle(Point(lat0 - 50 * dlat, lon0), 5.0, FenceType.EXCLUSION)
        await geofence.upload_geofence(GeofenceData([Polygon(square, FenceType.INCLUSION)], [far]))
        await _fly_north(drone, 3.0, 12.0, lambda: t.flight_mode != FlightMode.OFFBOARD)
        assert drone.saw_status("Geofence breached (inclusion area), holding")
        assert t.flight_mode == FlightMode.HOLD
        await drone.wait_until(lambda: math.hypot(t.vn, t.ve) < 0.2, 10.0, "stopped")
        assert FENCE_M < _north(drone) < FENCE_M + 3.0
        await geofence.clear_geofence()
        await _fly_north(drone, 3.0, 4.0, lambda: t.flight_mode != FlightMode.OFFBOARD)
        assert t.flight_mode == FlightMode.OFFBOARD and _north(drone) > FENCE_M + 6.0
    finally:
        await drone.close()
        ap.stop()
