"""The fake autopilot on the wire, with pymavlink as the client (as MAVProxy or any GCS)."""

from __future__ import annotations

import itertools
import math
import struct
import time

import pytest
from pymavlink_gcs import NAN, connected, mav

from fake_autopilot.launcher import LaunchOptions

SPEED = 10.0


@pytest.fixture
def gcs():
    with connected(LaunchOptions(sim_speed=SPEED, seed=3)) as g:
        yield g


def test_heartbeat_identity(gcs):
    hb = gcs.recv(2.0, "HEARTBEAT")[-1]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == 0x03040000  # AUTO.LOITER (Hold)
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD, "MAVLink 2 framing"


def test_ack_rules_nan_params_and_idempotent_duplicates(gcs):
    gcs.recv(3.0, "GPS_RAW_INT", lambda m: m.fix_type >= 3)
    gcs.recv(3.0, "HOME_POSITION")
    for _ in range(2):  # MAVSDK's retries are byte-identical: both must be ACCEPTED
        ack = gcs.command(400, 1.0)  # arm, p2..p7 NaN
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (245, 190)
        assert ack.get_srcComponent() == 1
    hb = gcs.recv(1.0, "HEARTBEAT", lambda m: m.base_mode & 128)[-1]
    assert hb.system_status == mav.MAV_STATE_ACTIVE
    assert gcs.command(22).result == mav.MAV_RESULT_ACCEPTED  # takeoff, all NaN
    assert gcs.command(22).result == mav.MAV_RESULT_ACCEPTED  # duplicate
    hb = gcs.recv(2.0, "HEARTBEAT", lambda m: m.custom_mode == 0x02040000)[-1]
    assert hb.custom_mode == 0x02040000  # AUTO.TAKEOFF, announced at once
    assert gcs.command(400, NAN).result == mav.MAV_RESULT_DENIED  # NaN where a value is needed
    assert gcs.command(31337).result == mav.MAV_RESULT_UNSUPPORTED


def test_request_message_and_interval_in_sim_time(gcs):
    ack_seen = gcs.command(512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION
    assert ack_seen.result == mav.MAV_RESULT_ACCEPTED
    av = gcs.recv(1.0, "AUTOPILOT_VERSION")[-1]
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av.get_srcComponent() == 1
    assert gcs.command(512, 9999).result == mav.MAV_RESULT_UNSUPPORTED
    # ATTITUDE at 25 Hz of sim time: 40 ms apart in time_boot_ms, whatever the speed factor.
    assert gcs.command(511, mav.MAVLINK_MSG_ID_ATTITUDE, 40_000).result == 0
    gcs.recv(0.3)
    stamps = [m.time_boot_ms for m in gcs.recv(1.0) if m.get_type() == "ATTITUDE"]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert len(gaps) > 10
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(40, abs=4)
    assert gcs.command(511, mav.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0  # off
    gcs.recv(0.2)
    assert not [m for m in gcs.recv(0.5) if m.get_type() == "ATTITUDE"]


def test_param_protocol(gcs):
    gcs.send(mav.MAVLink_param_request_list_message(1, 1))
    values = [m for m in gcs.recv(2.0) if m.get_type() == "PARAM_VALUE"]
    count = values[0].param_count
    assert len({v.param_index for v in values}) == count >= 30
    # INT32 set: bytewise encoding, echoed bit-identical, and re-broadcast once more.
    wire = struct.unpack("<f", struct.pack("<i", 1))[0]
    gcs.send(mav.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", wire, mav.MAV_PARAM_TYPE_INT32))
    echoes = [
        m for m in gcs.recv(1.0) if m.get_type() == "PARAM_VALUE" and m.param_id == "SYS_FAILURE_EN"
    ]
    assert len(echoes) >= 2, "PX4 re-broadcasts a changed parameter"
    for e in echoes:
        assert e.param_type == mav.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", e.param_value))[0] == 1
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"NOT_A_PARAM", -1))
    err = gcs.recv(1.0, "PARAM_ERROR")[-1]
    assert err.error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST
    gcs.send(
        mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 3.5, mav.MAV_PARAM_TYPE_REAL32)
    )
    v = gcs.recv(1.0, "PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")[-1]
    assert v.param_value == pytest.approx(3.5) and v.param_type == mav.MAV_PARAM_TYPE_REAL32


def test_global_position_and_sim_timestamps(gcs):
    first = [m for m in gcs.recv(0.3) if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    t0 = time.monotonic()
    time.sleep(0.5)
    later = [m for m in gcs.recv(0.2) if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    wall = time.monotonic() - t0
    assert abs(first.lat * 1e-7 - 47.397742) < 1e-5
    sim_s = (later.time_boot_ms - first.time_boot_ms) / 1000.0
    assert sim_s / wall == pytest.approx(SPEED, rel=0.25), "time_boot_ms must run in sim time"
    assert math.isfinite(later.relative_alt)


def test_repeated_failure_injection_leaves_the_fault_in_force(gcs):
    """A re-sent MAV_CMD_INJECT_FAILURE (MAVSDK's or the harness's retry) is acknowledged but
    does not restart the fault (a drift would jump back to 0 m); a different one replaces it."""
    wire = struct.unpack("<f", struct.pack("<i", 1))[0]
    gcs.send(mav.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", wire, mav.MAV_PARAM_TYPE_INT32))
    gcs.recv(1.0, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN")

    def inject(ftype: int) -> list[str]:
        """Send (GPS, ftype); every 'GPS fault' status text within 0.5 s wall after the ACK."""
        gcs.send(mav.MAVLink_command_long_message(1, 1, 420, 0, 4, ftype, *[NAN] * 5))
        msgs = gcs.recv(2.0, "COMMAND_ACK", lambda m: m.command == 420)
        assert msgs[-1].result == mav.MAV_RESULT_ACCEPTED
        msgs += gcs.recv(0.5)
        return [m.text for m in msgs if m.get_type() == "STATUSTEXT" and "GPS fault" in m.text]

    assert inject(1) == ["GPS fault injected: off (MAV_CMD_INJECT_FAILURE)"]
    assert inject(1) == []  # the same again: in force already
    assert inject(2) == ["GPS fault injected: stuck (MAV_CMD_INJECT_FAILURE)"]


def test_set_home_at_the_poles(gcs):
    """DO_SET_HOME at either pole is a place like any other (it used to kill the process)."""
    gcs.recv(3.0, "HOME_POSITION")
    for lat in (-90.0, 90.0):
        ack = gcs.command(179, 0.0, 0.0, 0.0, 0.0, lat, 0.0, 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        home = gcs.recv(2.0, "HOME_POSITION", lambda m, lat=lat: m.latitude == lat * 1e7)[-1]
        assert home.altitude == pytest.approx(1000, abs=2)  # mm AMSL
    ack = gcs.command(179, 0.0, 0.0, 0.0, 0.0, -90.0001, 0.0, 1.0)
    assert ack.result == mav.MAV_RESULT_DENIED


def test_a_global_setpoint_off_the_earth_is_ignored(gcs):
    """SET_POSITION_TARGET_GLOBAL_INT at latitude 214.7 deg (int32 max) is no setpoint: the
    switch to Offboard that needs a fresh one is refused; a valid one lets it through."""
    gcs.recv(3.0, "GLOBAL_POSITION_INT")

    def setpoint(lat_int: int):
        return mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mav.MAV_FRAME_GLOBAL_INT, 0b110111111000, lat_int, 85455940, 500.0,
            *[0.0] * 8,
        )  # fmt: skip

    gcs.send(setpoint(2**31 - 1))
    assert gcs.command(176, 1.0, 6.0).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.send(setpoint(473977420))
    assert gcs.command(176, 1.0, 6.0).result == mav.MAV_RESULT_ACCEPTED
