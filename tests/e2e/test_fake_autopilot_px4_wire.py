"""SET_MODE, HIGHRES_IMU and DO_ORBIT on the wire, with pymavlink as the GCS (MAVProxy, older
ground stations): what the fake autopilot answers as PX4 does."""

from __future__ import annotations

import itertools

import pytest
from pymavlink_gcs import Gcs, mav

from fake_autopilot.launcher import LaunchOptions, launch

HOLD, POSCTL, ORBIT = 0x03040000, 0x00030000, 0x01030000


@pytest.fixture
def gcs():
    with launch(LaunchOptions(sim_speed=10.0, seed=3)) as ap:
        g = Gcs(ap.port)
        g.heartbeat()
        g.recv(3.0, "HEARTBEAT")
        yield g
        g.close()


def _set_mode(gcs: Gcs, custom_mode: int, base_mode: int = 1) -> None:
    gcs.send(mav.MAVLink_set_mode_message(1, base_mode, custom_mode))


def test_set_mode_message_switches_mode_and_the_heartbeat_shows_it(gcs):
    gcs.recv(5.0, "GLOBAL_POSITION_INT")  # a position estimate: Position mode may run
    _set_mode(gcs, POSCTL)
    out = gcs.recv(2.0, "HEARTBEAT", lambda m: m.custom_mode == POSCTL)
    assert not [m for m in out if m.get_type() == "COMMAND_ACK"], "SET_MODE is not ACKed"
    _set_mode(gcs, HOLD)
    gcs.recv(2.0, "HEARTBEAT", lambda m: m.custom_mode == HOLD)
    # Without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED it is ignored (PX4 would read base_mode flags).
    _set_mode(gcs, POSCTL, base_mode=0)
    for m in gcs.recv(1.5):
        if m.get_type() == "HEARTBEAT":
            assert m.custom_mode == HOLD
    # A mode PX4 cannot enter here (Mission without a mission) leaves the mode as it was.
    _set_mode(gcs, 0x04040000)
    beats = [m.custom_mode for m in gcs.recv(1.5) if m.get_type() == "HEARTBEAT"]
    assert beats and set(beats) == {HOLD}


def test_highres_imu_by_set_message_interval(gcs):
    assert gcs.command(511, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 20_000).result == 0
    gcs.recv(0.3)
    imu = [m for m in gcs.recv(1.0) if m.get_type() == "HIGHRES_IMU"]
    gaps = [b.time_usec - a.time_usec for a, b in itertools.pairwise(imu)]
    assert len(gaps) > 20
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(20_000, abs=2_000)  # 50 Hz, sim time
    m = imu[-1]
    assert m.zacc == pytest.approx(-9.81, abs=0.2) and abs(m.xacc) + abs(m.yacc) < 0.2  # at rest
    assert abs(m.xgyro) + abs(m.ygyro) + abs(m.zgyro) < 0.05
    assert 900 < m.abs_pressure < 1013.25  # ISA at PX4 SITL's 488 m AMSL: 955 hPa
    assert m.pressure_alt == pytest.approx(488.0, abs=1.0)
    assert m.fields_updated == 0x1FFF
    assert gcs.command(512, mav.MAVLINK_MSG_ID_HIGHRES_IMU).result == 0  # REQUEST_MESSAGE
    assert gcs.command(511, mav.MAVLINK_MSG_ID_HIGHRES_IMU, -1).result == 0  # off again
    gcs.recv(0.3)
    assert not [m for m in gcs.recv(0.5) if m.get_type() == "HIGHRES_IMU"]


def test_orbit_command_int_and_its_custom_mode(gcs):
    gcs.recv(5.0, "GPS_RAW_INT", lambda m: m.fix_type >= 3)
    gcs.recv(3.0, "HOME_POSITION")
    assert gcs.command(400, 1.0).result == 0
    assert gcs.command(22).result == 0  # takeoff to MIS_TAKEOFF_ALT
    gcs.recv(30.0, "HEARTBEAT", lambda m: m.custom_mode == HOLD and m.base_mode & 128)
    pos = gcs.recv(2.0, "GLOBAL_POSITION_INT")[-1]
    nan = float("nan")
    orbit = mav.MAVLink_command_int_message(
        1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 34, 0, 0, 5.0, 1.0, 0.0, nan,
        pos.lat, pos.lon, pos.alt / 1000.0,
    )  # fmt: skip
    gcs.send(orbit)
    ack = gcs.recv(2.0, "COMMAND_ACK", lambda m: m.command == 34)[-1]
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    gcs.recv(2.0, "HEARTBEAT", lambda m: m.custom_mode == ORBIT)
    # A radius beyond MC_ORBIT_RAD_MAX: accepted (the mode switch), then PX4's text.
    gcs.send(mav.MAVLink_command_int_message(
        1, 1, 3, 34, 0, 0, 5000.0, 1.0, 0.0, nan, pos.lat, pos.lon, pos.alt / 1000.0
    ))  # fmt: skip
    out = gcs.recv(2.0, "COMMAND_ACK", lambda m: m.command == 34)
    assert out[-1].result == mav.MAV_RESULT_ACCEPTED
    assert any(m.get_type() == "STATUSTEXT" and "radius limit exceeded" in m.text for m in out)
    # DO_REPOSITION without MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: UNSUPPORTED, as PX4.
    assert gcs.command(192, nan, 0.0, nan, nan, nan, nan, nan).result == 3
    assert gcs.command(192, nan, 1.0, nan, nan, nan, nan, nan).result == 0  # here, in Hold
    gcs.recv(2.0, "HEARTBEAT", lambda m: m.custom_mode == HOLD)
