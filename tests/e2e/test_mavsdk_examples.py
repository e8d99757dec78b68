"""MAVSDK users' view: programs written as MAVSDK-Python's examples are (its own plugins on a
``System``, streams read with ``async for``, nothing of the harness inside), run against the
real fake-autopilot process over real UDP in lockstep. The harness only grants sim time around
the program (``drone.wait_until`` on the program's task: every bound is in sim seconds)."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import (
    Circle,
    FenceType,
    GeofenceAsync,
    GeofenceData,
    Point,
    Polygon,
)
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl
NAN = float("nan")
M_PER_DEG = 111_195.0


def _offset(lat0: float, lon0: float, north: float, east: float) -> tuple[float, float]:
    return lat0 + north / M_PER_DEG, lon0 + east / (M_PER_DEG * math.cos(math.radians(lat0)))


def make_mission_item(lat: float, lon: float, alt: float, speed: float, fly_through: bool):
    """As MAVSDK-Python's examples/mission.py builds one (field by field)."""
    item = MissionItem()
    item.latitude_deg = lat
    item.longitude_deg = lon
    item.relative_altitude_m = alt
    item.speed_m_s = speed
    item.is_fly_through = fly_through
    item.gimbal_pitch_deg = NAN
    item.gimbal_yaw_deg = NAN
    item.camera_action = MissionItem.CameraAction.NONE
    item.loiter_time_s = NAN
    item.camera_photo_interval_s = NAN
    item.acceptance_radius_m = NAN
    item.yaw_deg = NAN
    item.camera_photo_distance_m = NAN
    item.vehicle_action = MissionItem.VehicleAction.NONE
    return item


@dataclass
class Seen:
    """What the example program printed, kept for the assertions."""

    progress: list[tuple[int, int]] = field(default_factory=list)
    modes: list[Any] = field(default_factory=list)
    finished: bool = False
    disarmed: bool = False


async def mission_example(system: Any, seen: Seen) -> None:
    """A mission program the way MAVSDK's example writes it: wait for health, upload with
    return-to-launch after the mission, arm, start, follow mission_progress to its end, then
    let the vehicle return, land and disarm."""
    action, mission, telemetry = ActionAsync(system), MissionAsync(system), TelemetryAsync(system)
    async for health in telemetry.subscribe_health():
        if health.is_global_position_ok and health.is_home_position_ok:
            break
    home = await telemetry.home()
    lat0, lon0 = home.latitude_deg, home.longitude_deg
    items = [
        make_mission_item(*_offset(lat0, lon0, 15.0, 0.0), 8.0, 4.0, True),
        make_mission_item(*_offset(lat0, lon0, 15.0, 15.0), 8.0, 4.0, True),
        make_mission_item(*_offset(lat0, lon0, 0.0, 15.0), 8.0, 4.0, False),
    ]
    await mission.set_return_to_launch_after_mission(True)
    await mission.upload_mission(MissionPlan(items))

    async def watch_modes() -> None:
        async for mode in telemetry.subscribe_flight_mode():
            if not seen.modes or seen.modes[-1] != mode:
                seen.modes.append(mode)

    modes = asyncio.create_task(watch_modes())
    try:
        await action.arm()
        await mission.start_mission()
        async for progress in mission.subscribe_mission_progress():
            seen.progress.append((progress.current, progress.total))
            if progress.current == progress.total:
                break
        seen.finished = await mission.is_mission_finished()
        async for armed in telemetry.subscribe_armed():
            if not armed:
                seen.disarmed = True
                break
    finally:
        modes.cancel()


async def _run(drone: Drone, program: Any, sim_s: float, what: str) -> None:
    """Run ``program`` with sim time flowing, bounded by ``sim_s`` sim seconds."""
    task = asyncio.create_task(program)
    try:
        await drone.wait_until(task.done, sim_s, what)
    finally:
        if not task.done():
            task.cancel()
    task.result()  # its exception, if it raised


async def test_mission_example_with_rtl_after_mission_flies_returns_and_disarms(card, drone):
    await card.wait_until_ready()
    seen = Seen()
    await _run(drone, mission_example(drone.system, seen), 240.0, "the mission example")
    assert seen.finished and seen.disarmed
    assert seen.progress[-1] == (3, 3), seen.progress
    currents = [c for c, _ in seen.progress]
    assert currents == sorted(currents) and {0, 1, 2} <= set(currents), seen.progress
    assert FlightMode.MISSION in seen.modes, seen.modes
    # The return came from the plan's own RTL item (nobody commanded it): Mission, then Return.
    i = seen.modes.index(FlightMode.MISSION)
    assert FlightMode.RETURN_TO_LAUNCH in seen.modes[i:], seen.modes
    # The example read MAVSDK's own stream; the harness's view follows within a period.
    await drone.wait_until(lambda: not drone.tel.armed, 0.2, "disarmed, as the harness sees it")
    card.assert_home_within(1.5)


async def geofence_example(system: Any, lat0: float, lon0: float) -> tuple[Any, Any]:
    """As MAVSDK's geofence example (which writes its coordinates in): an inclusion polygon
    about (lat0, lon0) and an exclusion circle in it, uploaded; what the vehicle holds then,
    and after clear_geofence."""
    geofence = GeofenceAsync(system)
    corners = [(-50.0, -50.0), (-50.0, 50.0), (50.0, 50.0), (50.0, -50.0)]
    polygon = Polygon([Point(*_offset(lat0, lon0, n, e)) for n, e in corners], FenceType.INCLUSION)
    circle = Circle(Point(*_offset(lat0, lon0, 30.0, 30.0)), 8.0, FenceType.EXCLUSION)
    await geofence.upload_geofence(GeofenceData([polygon], [circle]))
    held = await geofence.download_geofence()
    await geofence.clear_geofence()
    cleared = await geofence.download_geofence()
    return (polygon, circle, held), cleared


async def test_geofence_upload_download_and_clear(card, drone):
    await card.wait_until_ready()
    t0 = drone.clock.now()
    # Awaited by this participant itself, so time stands throughout: the fake answers every
    # transfer message at once, as PX4 does, and needs no sim time for it.
    program = geofence_example(drone.system, drone.tel.home_lat, drone.tel.home_lon)
    (polygon, circle, held), cleared = await asyncio.wait_for(program, 30.0)
    assert drone.clock.now() == t0, "the fence transfers took sim time"
    (p,) = held.polygons
    (c,) = held.circles
    assert p.fence_type == FenceType.INCLUSION and len(p.points) == 4
    for got, sent in zip(p.points, polygon.points, strict=True):
        assert got.latitude_deg == pytest.approx(sent.latitude_deg, abs=1e-7)
        assert got.longitude_deg == pytest.approx(sent.longitude_deg, abs=1e-7)
    assert c.fence_type == FenceType.EXCLUSION and c.radius == pytest.approx(8.0)
    assert c.point.latitude_deg == pytest.approx(circle.point.latitude_deg, abs=1e-7)
    assert cleared.polygons == [] and cleared.circles == []
