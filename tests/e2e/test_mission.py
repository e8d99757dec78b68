"""MAVSDK's Mission and MissionRaw plugins against the fake (lockstep, real process, real UDP):
upload, download, clear, set-current, and AUTO.MISSION flown item by item as PX4 does."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math

import pytest
from mavsdk.asyncio.plugins.failure import FailureType
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl
NAN = float("nan")
M_PER_DEG = 111_195.0


def _item(drone: Drone, north: float, east: float, alt: float, **kw) -> MissionItem:
    """A waypoint ``north``/``east`` metres from home at ``alt`` m above it."""
    lat = drone.tel.home_lat + north / M_PER_DEG
    lon = drone.tel.home_lon + east / (M_PER_DEG * math.cos(math.radians(drone.tel.home_lat)))
    args = dict(
        latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, speed_m_s=NAN,
        is_fly_through=True, gimbal_pitch_deg=NAN, gimbal_yaw_deg=NAN,
        camera_action=MissionItem.CameraAction.NONE, loiter_time_s=NAN,
        camera_photo_interval_s=NAN, acceptance_radius_m=NAN, yaw_deg=NAN,
        camera_photo_distance_m=NAN, vehicle_action=MissionItem.VehicleAction.NONE,
    )  # fmt: skip
    args.update(kw)
    return MissionItem(**args)


class Reached:
    """Every MISSION_ITEM_REACHED the vehicle sends (its 1 Hz repeats folded)."""

    def __init__(self, drone: Drone) -> None:
        self.seqs: list[int] = []
        self.task = asyncio.create_task(self._read(drone))

    async def _read(self, drone: Drone) -> None:
        async for m in drone.direct.subscribe_message("MISSION_ITEM_REACHED"):
            with contextlib.suppress(ValueError, KeyError):
                seq = int(json.loads(m.fields_json)["seq"])
                if not self.seqs or self.seqs[-1] != seq:
                    self.seqs.append(seq)

    def stop(self) -> None:
        self.task.cancel()


async def test_upload_download_clear_and_set_current(card, drone: Drone):
    await card.wait_until_ready()
    mission = MissionAsync(drone.system)
    items = [
        _item(drone, 10, 0, 10, speed_m_s=4.0),
        _item(drone, 10, 10, 12, camera_action=MissionItem.CameraAction.TAKE_PHOTO),
        _item(drone, 0, 10, 8, gimbal_pitch_deg=-30.0, gimbal_yaw_deg=0.0, is_fly_through=False),
    ]
    t0 = drone.clock.now()
    await mission.upload_mission(MissionPlan(items))
    plan = await mission.download_mission()
    assert drone.clock.now() == t0, "upload and download are answered while sim time stands"
    assert len(plan.mission_items) == 3
    for got, sent in zip(plan.mission_items, items, strict=True):
        assert got.latitude_deg == pytest.approx(sent.latitude_deg, abs=1e-7)
        assert got.longitude_deg == pytest.approx(sent.longitude_deg, abs=1e-7)
        assert got.relative_altitude_m == pytest.approx(sent.relative_altitude_m)
        assert got.camera_action == sent.camera_action
    assert plan.mission_items[0].speed_m_s == pytest.approx(4.0)
    assert plan.mission_items[2].gimbal_pitch_deg == pytest.approx(-30.0)
    await mission.set_current_mission_item(2)
    await drone.wait_until(lambda: True, 0.1, "a grant")
    progress = await mission.mission_progress()
    assert (progress.current, progress.total) == (2, 3)
    await mission.clear_mission()
    assert (await mission.download_mission()).mission_items == []


async def test_fly_a_four_waypoint_mission_with_pause_and_resume(card, drone: Drone):
    """With a camera and a gimbal item: takes off from the ground into the first waypoint,
    flies the lines in order (reached items in order), pauses 5 s in Hold where it is,
    resumes, finishes and holds; then RTL lands it at home and it disarms by itself."""
    await card.wait_until_ready()
    mission = MissionAsync(drone.system)
    items = [
        _item(drone, 0, 0, 8),
        _item(drone, 30, 0, 8, camera_action=MissionItem.CameraAction.TAKE_PHOTO),
        _item(drone, 30, 25, 10, gimbal_pitch_deg=-45.0, gimbal_yaw_deg=30.0),
        _item(drone, 0, 25, 10, is_fly_through=False),
    ]
    await mission.upload_mission(MissionPlan(items))
    reached = Reached(drone)
    try:
        await card.arm()
        await mission.start_mission()
        await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.MISSION, 2.0, "Mission")
        # Pause on the second line, half-way from (30, 0) to (30, 25).
        await drone.wait_until(lambda: _east(drone) > 10.0, 60.0, "half-way along the 2nd line")
        await mission.pause_mission()
        await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.HOLD, 2.0, "Hold")
        await drone.clock.sleep(4.0)  # braking (Hold stops the setpoint, the vehicle settles)
        held = (_north(drone), _east(drone))
        await drone.clock.sleep(5.0)
        assert math.dist(held, (_north(drone), _east(drone))) < 0.5, "held still while paused"
        assert not await mission.is_mission_finished()
        await mission.start_mission()
        await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.MISSION, 2.0, "resume")

        async def finished() -> bool:
            return await mission.is_mission_finished()

        done = False
        for _ in range(120):
            await drone.clock.sleep(0.5)
            if done := await finished():
                break
        assert done, "mission finished"
        await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.HOLD, 2.0, "Hold")
        await drone.clock.sleep(1.0)
        assert math.hypot(_north(drone), _east(drone) - 25.0) < 1.5
        assert abs(drone.tel.rel_alt - 10.0) < 0.8
        await drone.action.return_to_launch()
        await drone.wait_until_disarmed(90.0)  # auto-disarm after landing at home
    finally:
        reached.stop()
    # The camera and gimbal items are stepped over, and reached, in order.
    # MAVSDK makes 8 MAVLink items of the 4 waypoints (the camera and gimbal commands beside
    # them); the payload ones are stepped over, and every item is reached once, in order.
    assert reached.seqs == list(range(8)), reached.seqs
    card.assert_home_within(1.5)


async def test_mission_raw_with_jump_and_camera_then_rtl_and_disarm(card, drone: Drone):
    """MissionRaw: takeoff, two waypoints, a camera item, a DO_JUMP back once, then RTL: the
    waypoints are reached twice (the jump itself never, as in PX4), then it returns, lands
    and disarms."""
    await card.wait_until_ready()
    raw = MissionRawAsync(drone.system)
    lat0, lon0 = drone.tel.home_lat, drone.tel.home_lon
    dlat = 15.0 / M_PER_DEG

    def it(seq: int, cmd: int, frame: int, p=(0.0, 0.0, 0.0, NAN), x=0, y=0, z=0.0) -> RawItem:
        return RawItem(seq, frame, cmd, int(seq == 0), 1, *p, x, y, z, 0)

    items = [
        it(0, 22, 6, (0.0, 0.0, 0.0, NAN), round(lat0 * 1e7), round(lon0 * 1e7), 6.0),
        it(1, 16, 6, x=round((lat0 + dlat) * 1e7), y=round(lon0 * 1e7), z=6.0),
        it(2, 2000, 2, (0.0, 0.0, 1.0, 0.0)),  # IMAGE_START_CAPTURE: no camera, stepped over
        it(3, 16, 6, x=round(lat0 * 1e7), y=round(lon0 * 1e7), z=6.0),
        it(4, 177, 2, (1.0, 1.0, 0.0, 0.0)),  # DO_JUMP to 1, once
        it(5, 20, 2),  # RTL
    ]
    await raw.upload_mission(items)
    downloaded = await raw.download_mission()
    assert [(d.command, d.param1, d.x, d.z) for d in downloaded] == [
        (i.command, i.param1, i.x, i.z) for i in items
    ]
    reached = Reached(drone)
    try:
        await card.arm()
        await raw.start_mission()
        await drone.wait_until(
            lambda: drone.tel.flight_mode == FlightMode.RETURN_TO_LAUNCH, 120.0, "RTL item"
        )
        await drone.wait_until(lambda: not drone.tel.armed, 120.0, "landed and disarmed")
    finally:
        reached.stop()
    assert reached.seqs == [0, 1, 2, 3, 1, 2, 3], reached.seqs  # a DO_JUMP is never reached
    card.assert_home_within(1.5)


async def test_gps_loss_in_a_mission_runs_the_position_loss_failsafe(card, drone: Drone):
    """GPS off on a mission leg: after EKF2_NOAID_TOUT and COM_POS_FS_DELAY the existing
    failsafe (COM_POSCTL_NAVL = 1) lands it, as it does in Hold or Offboard."""
    await drone.param.set_param_int("SYS_FAILURE_EN", 1)
    await card.wait_until_ready()
    mission = MissionAsync(drone.system)
    await mission.upload_mission(MissionPlan([_item(drone, 0, 0, 8), _item(drone, 80, 0, 8)]))
    await card.arm()
    await mission.start_mission()
    await drone.wait_until(lambda: _north(drone) > 10.0, 60.0, "on the first leg")
    await drone.inject_gps_failure(FailureType.OFF)
    await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.LAND, 15.0, "failsafe")
    assert drone.saw_status("no position estimate, landing")
    await drone.wait_until(lambda: not drone.tel.armed, 60.0, "landed and disarmed")


def _north(drone: Drone) -> float:
    return (drone.tel.lat - drone.tel.home_lat) * M_PER_DEG


def _east(drone: Drone) -> float:
    return (drone.tel.lon - drone.tel.home_lon) * M_PER_DEG * math.cos(math.radians(drone.tel.lat))


@pytest.mark.parametrize("name", [f"flight_test_{k}" for k in range(1, 6)])
async def test_mission_baseline_flies_a1_a2_and_is_scored_like_the_law(tmp_path, name):
    """``mission.control = "mission"``: each paper flight's line flown by the autopilot as a
    two-waypoint mission through MAVSDK Mission, scored by the same Table I metrics."""
    import dataclasses

    from fake_autopilot import simspeed
    from sitl_harness.mission import FlightOptions, fly
    from sitl_harness.scenario import ControlMode, find_scenarios, load_scenario

    sc = load_scenario(find_scenarios()[name])
    sc = dataclasses.replace(
        sc, mission=dataclasses.replace(sc.mission, control=ControlMode.MISSION)
    )
    out = await fly(sc, FlightOptions(sim_speed=simspeed.MAX, run_dir=tmp_path))
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    m = out.truth
    assert m is not None and m.n_tracking_samples > 50
    assert m.cross_track_max_m < 0.3 and m.final_error_m < 0.5, m
