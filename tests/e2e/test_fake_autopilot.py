"""The fake autopilot, end to end: the real process, real UDP, real MAVSDK (no mocks).

Each test reads like a flight card; the mechanics live in ``Drone`` / ``FlightCard``.
"""

from __future__ import annotations

import math

import pytest
from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.failure import FailureType
from mavsdk.asyncio.plugins.offboard import OffboardError, OffboardResult
from mavsdk.asyncio.plugins.param import ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode, LandedState

from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl


async def test_discovery_health_and_identity(drone: Drone):
    t0 = drone.clock.now()
    await drone.wait_until_ready(timeout_s=15.0)
    assert drone.clock.now() - t0 < 15.0
    tel = drone.tel
    assert tel.gps_fix >= int(FixType.FIX_3D) and tel.gps_sats >= 6
    assert tel.home_ok and math.isfinite(tel.home_lat)
    assert abs(tel.home_lat - 47.397742) < 1e-5 and abs(tel.home_lon - 8.545594) < 1e-5
    assert tel.flight_mode == FlightMode.HOLD and not tel.armed
    # EXTENDED_SYS_STATE streams at 2 Hz of sim time; the first one may still be on its way.
    await drone.wait_until(lambda: tel.landed_state is not None, 2.0, "first EXTENDED_SYS_STATE")
    assert tel.landed_state == LandedState.ON_GROUND
    version = await drone.system_info()
    assert version.flight_sw_major == 1
    # Timestamps are sim time: the attitude stamp is the time the lockstep grants reached.
    await drone.clock.sleep(0.5)
    assert abs(drone.tel.attitude_t - drone.clock.now()) <= 0.1, (
        drone.tel.attitude_t,
        drone.clock.now(),
    )


async def test_arm_takeoff_hold_land_disarm(card, drone: Drone):
    await card.wait_until_ready()
    await drone.set_takeoff_altitude(3.0)
    await card.arm()
    assert drone.tel.armed
    await card.takeoff()
    assert drone.tel.in_air
    assert abs(drone.tel.rel_alt - 3.0) <= 0.3
    await drone.clock.sleep(3.0)
    assert abs(drone.tel.rel_alt - 3.0) <= 0.3, "hold must keep the takeoff altitude"
    assert drone.tel.flight_mode == FlightMode.HOLD
    await card.land()
    assert drone.tel.landed_state == LandedState.ON_GROUND
    await card.wait_until_disarmed()
    card.assert_home_within(2.0)


async def _airborne(card, drone: Drone, alt: float = 3.0) -> None:
    await card.wait_until_ready()
    await drone.set_takeoff_altitude(alt)
    await card.arm()
    await card.takeoff()


async def test_offboard_velocity_moves_as_commanded(card, drone: Drone):
    await _airborne(card, drone)
    n0 = await drone.local_north_east()
    await drone.set_velocity_ned(2.0, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    # MAVSDK re-sends the setpoint at 20 Hz of wall time; stream it at sim rate too.
    t_end = drone.clock.now() + 4.0
    while drone.clock.now() < t_end:
        await drone.set_velocity_ned(2.0, 0.0, 0.0, 0.0)
        await drone.clock.sleep(0.05)
    assert abs(drone.tel.vn - 2.0) < 0.25 and abs(drone.tel.ve) < 0.25
    n1 = await drone.local_north_east()
    assert 5.0 < n1[0] - n0[0] < 9.0, f"moved {n1[0] - n0[0]:.2f} m north in 4 s at 2 m/s"
    assert abs(n1[1] - n0[1]) < 0.5
    assert abs(drone.tel.rel_alt - 3.0) < 0.5
    await drone.stop_offboard()
    await card.land()


async def test_offboard_attitude_moves_as_commanded(card, drone: Drone):
    await _airborne(card, drone)
    hover = await drone.hover_thrust()
    e0 = (await drone.local_north_east())[1]
    await drone.set_attitude(10.0, 0.0, 0.0, hover)
    await drone.start_offboard()
    t_end = drone.clock.now() + 2.0
    while drone.clock.now() < t_end:
        await drone.set_attitude(10.0, 0.0, 0.0, hover / math.cos(math.radians(10)))
        await drone.clock.sleep(0.05)
    assert abs(drone.tel.roll_deg - 10.0) < 2.0
    assert abs(drone.tel.pitch_deg) < 2.0
    assert drone.tel.ve > 1.0, "rolling right must accelerate the vehicle east (yaw 0)"
    assert (await drone.local_north_east())[1] - e0 > 1.0
    await drone.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
    await drone.stop_offboard()
    await card.land()


async def test_offboard_needs_a_setpoint_first(card, drone: Drone):
    await card.wait_until_ready()
    with pytest.raises(OffboardError) as err:
        await drone.offboard.start()
    assert err.value.result == OffboardResult.NO_SETPOINT_SET


async def test_setpoint_loss_triggers_failsafe(card, drone: Drone):
    await _airborne(card, drone)
    await drone.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    t_lost = drone.clock.now()
    # Cut the uplink: setpoints stop arriving, telemetry keeps flowing.
    await drone.param.set_param_float("SIM_LINK_ULOSS", 100.0)
    await drone.wait_until(
        lambda: drone.tel.flight_mode == FlightMode.HOLD, 5.0, "offboard-loss failsafe"
    )
    dt = drone.clock.now() - t_lost
    assert 0.9 <= dt <= 3.0, f"failsafe after {dt:.2f} s, COM_OF_LOSS_T is 1 s"
    await drone.wait_until(
        lambda: drone.saw_status("offboard signal lost", since=t_lost), 2.0, "failsafe text"
    )
    assert drone.tel.in_air


async def test_params_round_trip_and_refusals(drone: Drone):
    p = drone.param
    await p.set_param_float("MIS_TAKEOFF_ALT", 4.25)
    assert await p.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.25)
    await p.set_param_int("COM_OBL_RC_ACT", 4)
    assert await p.get_param_int("COM_OBL_RC_ACT") == 4
    await p.set_param_int("EKF2_NOAID_TOUT", 7_000_000)
    assert await p.get_param_int("EKF2_NOAID_TOUT") == 7_000_000
    with pytest.raises(ParamError) as err:
        await p.get_param_float("NO_SUCH_PARAM")
    assert err.value.result == ParamResult.DOES_NOT_EXIST
    with pytest.raises(ParamError) as err:
        await p.get_param_int("MIS_TAKEOFF_ALT")  # a REAL32 read as int
    assert err.value.result == ParamResult.WRONG_TYPE
    with pytest.raises(ParamError):
        await p.set_param_float("MPC_TILTMAX_AIR", 120.0)  # out of range
    assert await p.get_param_float("MPC_TILTMAX_AIR") == pytest.approx(45.0)
    all_params = await p.get_all_params()
    names = {x.name for x in all_params.float_params} | {x.name for x in all_params.int_params}
    for required in ("COM_OF_LOSS_T", "SYS_FAILURE_EN", "MPC_XY_VEL_MAX", "COM_DISARM_LAND"):
        assert required in names


@pytest.mark.sitl_destructive
async def test_gps_failure_injection_is_visible(card, drone: Drone):
    await card.wait_until_ready()
    # SYS_FAILURE_EN gates injection as in PX4 (0 by default).
    with pytest.raises(Exception, match=r"DENIED|DISABLED"):
        await drone.inject_gps_failure(FailureType.OFF)
    await drone.param.set_param_int("SYS_FAILURE_EN", 1)
    await drone.clock.sleep(0.5)
    await drone.inject_gps_failure(FailureType.OFF)
    await drone.wait_until(
        lambda: drone.tel.gps_fix <= int(FixType.NO_FIX) and drone.tel.gps_sats == 0,
        3.0, "GPS_RAW_INT shows no fix",
    )  # fmt: skip
    await drone.wait_until(
        lambda: not drone.tel.global_position_ok and not drone.tel.health_all_ok, 3.0,
        "SYS_STATUS GPS health cleared",
    )  # fmt: skip
    assert drone.saw_status("GPS fault injected")
    # Arming is refused without GPS, with PX4's wording.
    with pytest.raises(ActionError) as err:
        await drone.action.arm()
    assert err.value.result == ActionResult.COMMAND_DENIED
    await drone.wait_until(lambda: drone.saw_status("Arming denied"), 2.0, "refusal text")
    await drone.inject_gps_failure(FailureType.OK)
    await drone.wait_until_ready(timeout_s=15.0)


@pytest.mark.sitl_destructive
async def test_wrong_commands_are_refused(card, drone: Drone):
    await card.wait_until_ready()
    with pytest.raises(ActionError) as err:
        await drone.action.takeoff()  # disarmed
    assert err.value.result == ActionResult.COMMAND_DENIED
    await drone.wait_until(lambda: drone.saw_status("Takeoff denied"), 2.0, "refusal text")
    await _airborne(card, drone)
    with pytest.raises(ActionError) as err:
        await drone.action.disarm()  # in the air
    assert err.value.result == ActionResult.COMMAND_DENIED
    assert drone.tel.armed
    await card.land()
    await card.wait_until_disarmed()
