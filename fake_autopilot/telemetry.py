"""Telemetry: which messages go out, how often (sim seconds), and how each is built.

Rates follow PX4's defaults scaled to what MAVSDK's Python layer can take at high speed
factors; SET_MESSAGE_INTERVAL changes them, REQUEST_MESSAGE sends one now. All timestamps are
sim time: ``time_boot_ms`` is sim milliseconds, unix times are the run's start epoch plus sim
seconds, so MAVSDK's ``get_speed_factor`` sees the speed factor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from math import atan2, hypot
from typing import Any

from . import imu, modes
from .commander import Commander
from .floats import isfinite
from .frames import Frame
from .mavlink import mav
from .simulation import Simulation

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR)
GYRO, ACCEL, MAG, BARO, GPS_BIT, RC = 0x1, 0x2, 0x4, 0x8, 0x20, 0x10000
AHRS, MOTORS, LOGGING, BATTERY, PREARM = 0x200000, 0x8000, 0x1000000, 0x2000000, 0x10000000
PRESENT = GYRO | ACCEL | MAG | BARO | GPS_BIT | AHRS | MOTORS | BATTERY | PREARM

# Default intervals in sim seconds (0 = off until requested).
DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_ODOMETRY: 5.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: 0.0,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.0,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 0.0,
}
HEARTBEAT_HZ = 2.0
HEARTBEAT_MIN_WALL_HZ = 2.0  # keeps MAVSDK's 3 s wall-clock heartbeat timeout happy at low speed


def _i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, round(x)))


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


class Telemetry:
    """Builds messages from the autopilot's state and schedules the periodic ones."""

    def __init__(
        self, sim: Simulation, commander: Commander, epoch_s: Callable[[float], float]
    ) -> None:
        """``epoch_s(t_sim)``: the unix time of a sim time (the run's start epoch plus it)."""
        self.sim = sim
        self.commander = commander
        self.epoch_s = epoch_s
        self._imu = imu.ImuPublisher()
        self.interval: dict[int, float] = {
            k: (1.0 / v if v > 0 else 0.0) for k, v in DEFAULT_RATES_HZ.items()
        }
        self.next_due: dict[int, float] = dict.fromkeys(self.interval, 0.0)
        self.builders: dict[int, Callable[[], Any]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mav.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            mav.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            mav.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: self.hil_state_quaternion,
            mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION: self.flight_information,
            mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
            mav.MAVLINK_MSG_ID_HIGHRES_IMU: lambda: self._imu.build(self.sim),
        }
        self._next_heartbeat = 0.0
        self.last_heartbeat_wall = 0.0
        self._next_any = 0.0  # the earliest next_due of an enabled stream (0: look now)

    # -- scheduling ----------------------------------------------------------------------------
    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else µs (sim)."""
        if msg_id not in self.builders or msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT
        if interval_us < 0:
            self.interval[msg_id] = 0.0
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(msg_id, 0.0)
            self.interval[msg_id] = 1.0 / hz if hz > 0 else 0.0
        else:
            self.interval[msg_id] = max(interval_us * 1e-6, 0.002)
        self.next_due[msg_id] = self.sim.t
        self._next_any = 0.0
        return True

    def due(self, t: float, wall: float) -> list[Any]:
        out = []
        if (
            t >= self._next_heartbeat
            or wall - self.last_heartbeat_wall > 1.0 / HEARTBEAT_MIN_WALL_HZ
        ):
            self._next_heartbeat = t + 1.0 / HEARTBEAT_HZ
            out.append(self.heartbeat_now(wall))
        if t + 1e-9 < self._next_any:
            return out  # most steps: no stream is due
        next_due, nearest = self.next_due, math.inf
        for msg_id, interval in self.interval.items():
            if interval <= 0:
                continue
            if t + 1e-9 >= next_due[msg_id]:
                next_due[msg_id] = max(next_due[msg_id] + interval, t)
                msg = self.builders[msg_id]()
                if msg is not None:
                    out.append(msg)
            nearest = min(nearest, next_due[msg_id])
        self._next_any = nearest
        return out

    def heartbeat_now(self, wall: float) -> Any:
        """A HEARTBEAT, noting when it went out (the wall-clock floor counts from it)."""
        self.last_heartbeat_wall = wall
        return self.heartbeat()

    def build(self, msg_id: int) -> Any | None:
        b = self.builders.get(msg_id)
        return b() if b else None

    # -- builders ------------------------------------------------------------------------------
    @property
    def _ms(self) -> int:
        return int(self.sim.t * 1000.0) & 0xFFFFFFFF

    @property
    def _us(self) -> int:
        return int(self.sim.t * 1e6)

    def heartbeat(self) -> Any:
        c = self.commander
        base = 1  # CUSTOM_MODE_ENABLED
        if c.armed:
            base |= 128
        if c.mode[0] in (modes.Main.AUTO,):
            base |= 4 | 8 | 16
        elif c.mode[0] in (modes.Main.OFFBOARD, modes.Main.POSCTL, modes.Main.ALTCTL):
            base |= 16
        status = 3 if not c.armed else (5 if c.failsafe or c.blind else 4)
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR,
            mav.MAV_AUTOPILOT_PX4,
            base,
            modes.custom_mode(c.mode),
            status,
            3,
        )

    def health_bits(self) -> int:
        health = PRESENT & ~GPS_BIT & ~PREARM
        gps = self.sim.gps.last_output
        if gps is not None and gps.fix_type >= 3 and self.sim.est.gps_ok(self.sim.t):
            health |= GPS_BIT
        if self.commander.armed or self.commander.prearm_failure() is None:
            health |= PREARM
        return health

    def sys_status(self) -> Any:
        b = self.sim.battery
        return mav.MAVLink_sys_status_message(
            PRESENT, PRESENT, self.health_bits(), 250,
            int(b.voltage_v * 1000), int(b.current_a * 100), int(b.remaining_pct),
            0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def extended_sys_state(self) -> Any:
        return mav.MAVLink_extended_sys_state_message(0, self.commander.landed_state)

    def global_position_int(self) -> Any | None:
        est = self.sim.est
        if not est.global_valid(self.sim.t):
            return None  # PX4 sends GLOBAL_POSITION_INT only while the global position is valid
        lat, lon, alt = self.sim.origin.to_geodetic(est.pn, est.pe, est.pd)
        home_d = self.commander.home_ned[2] if self.commander.home_ned else 0.0
        hdg = math.degrees(self.sim.yaw_est) % 360.0
        return Frame.of(
            mav.MAVLink_global_position_int_message,
            self._ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
            _i32((home_d - est.pd) * 1000),
            _i16(est.vn * 100), _i16(est.ve * 100), _i16(est.vd * 100), int(hdg * 100) % 36000,
        )  # fmt: skip

    def local_position_ned(self) -> Any | None:
        est = self.sim.est
        if not est.global_valid(self.sim.t):
            return None  # MAVSDK marks local position OK on every LOCAL_POSITION_NED
        return mav.MAVLink_local_position_ned_message(
            self._ms, est.pn, est.pe, est.pd, est.vn, est.ve, est.vd
        )

    def attitude(self) -> Any:
        s = self.sim
        r, p, y = s.est_euler
        t = s.truth
        return Frame.of(mav.MAVLink_attitude_message, self._ms, r, p, y, t.p, t.q, t.r)

    def attitude_quaternion(self) -> Any:
        s = self.sim
        q, t = s.est_q, s.truth
        return mav.MAVLink_attitude_quaternion_message(
            self._ms, q[0], q[1], q[2], q[3], t.p, t.q, t.r, [0.0, 0.0, 0.0, 0.0]
        )

    def odometry(self) -> Any | None:
        s = self.sim
        est, q, t = s.est, s.est_q, s.truth
        if not est.global_valid(s.t):
            return None
        cov = [float("nan")] * 21
        return mav.MAVLink_odometry_message(
            self._us, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD,
            est.pn, est.pe, est.pd, list(q), est.vn, est.ve, est.vd, t.p, t.q, t.r,
            cov, cov, est.resets & 0xFF, mav.MAV_ESTIMATOR_TYPE_GPS_INS, 100,
        )  # fmt: skip

    def gps_raw_int(self) -> Any:
        s = self.sim
        fix = s.gps.last_output
        if fix is None:
            return mav.MAVLink_gps_raw_int_message(
                self._us, 1 if s.gps.fault else 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0,
                0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        lat, lon, alt = s.origin.to_geodetic(fix.n, fix.e, fix.d)
        vel = hypot(fix.vn, fix.ve)
        cog = (math.degrees(atan2(fix.ve, fix.vn)) % 360.0) if vel > 0.2 else 0.0
        stamp = int(fix.t_received * 1e6) if isfinite(fix.t_received) else self._us
        return mav.MAVLink_gps_raw_int_message(
            stamp, fix.fix_type, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
            min(65534, int(fix.eph_m * 100)), min(65534, int(fix.epv_m * 100)),
            min(65534, int(vel * 100)), int(cog * 100) % 36000, fix.satellites,
            _i32(alt * 1000), int(fix.eph_m * 1000), int(fix.epv_m * 1000), 50, 0, 0,
        )  # fmt: skip

    def battery_status(self) -> Any:
        b = self.sim.battery
        n_cells = b.params.battery_cells
        cells = [65535] * 10
        per_cell = int(b.voltage_v * 1000 / n_cells)
        for i in range(n_cells):
            cells[i] = per_cell
        usable = b.params.battery_capacity_mah * b.params.battery_usable_fraction
        left_mah = max(0.0, usable * b.remaining_pct / 100.0)
        time_left = left_mah / 1000.0 / b.current_a * 3600.0 if b.current_a > 0.5 else 0.0
        return mav.MAVLink_battery_status_message(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            int(b.current_a * 100), int(b.consumed_mah), -1, int(b.remaining_pct),
            int(time_left), 1, [0, 0, 0, 0], 0, 0,
        )  # fmt: skip

    def home_position(self) -> Any | None:
        home = self.commander.home_ned
        if home is None:
            return None
        lat, lon, alt = self.sim.origin.to_geodetic(*home)
        return mav.MAVLink_home_position_message(
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000), home[0], home[1], home[2],
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us,
        )  # fmt: skip

    def gps_global_origin(self) -> Any:
        o = self.sim.origin
        return mav.MAVLink_gps_global_origin_message(
            _i32(o.lat_deg * 1e7), _i32(o.lon_deg * 1e7), _i32(o.alt_m * 1000), self._us
        )

    def system_time(self) -> Any:
        return mav.MAVLink_system_time_message(int(self.epoch_s(self.sim.t) * 1e6), self._ms)

    def vfr_hud(self) -> Any:
        s = self.sim
        est = s.est
        gs = hypot(est.vn, est.ve)
        hdg = int(math.degrees(s.yaw_est) % 360.0)
        thr = int(100 * sum(s.motor_cmd, 0.0) / 4.0)  # a float sum, also compiled
        alt = s.origin.alt_m - est.pd
        return mav.MAVLink_vfr_hud_message(gs, gs, hdg, thr, alt, -est.vd)

    def hil_state_quaternion(self) -> Any:
        """Ground truth (MAVSDK Telemetry.ground_truth)."""
        s = self.sim
        t = s.truth
        lat, lon, alt = s.origin.to_geodetic(t.pn, t.pe, t.pd)
        return mav.MAVLink_hil_state_quaternion_message(
            self._us, [t.qw, t.qx, t.qy, t.qz], t.p, t.q, t.r,
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
            _i16(t.vn * 100), _i16(t.ve * 100), _i16(t.vd * 100), 0, 0,
            _i16(s.acc_ned[0] * 1000 / 9.81), _i16(s.acc_ned[1] * 1000 / 9.81),
            _i16((s.acc_ned[2] - 9.81) * 1000 / 9.81),
        )  # fmt: skip

    def estimator_status(self) -> Any:
        s = self.sim
        est = s.est
        flags = 1 | 2 | 4 | 8 | 16 if est.global_valid(s.t) else 1 | 4 | 32
        return mav.MAVLink_estimator_status_message(
            self._us, flags, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, est.eph, est.epv
        )

    def autopilot_version(self) -> Any:
        caps = (
            mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        )
        version = (1 << 24) | (15 << 16) | (4 << 8) | 255
        return mav.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0, 0, 0, 0x73, 0x69, 0x74, 0x6C, 0x68], [0] * 8, [0] * 8,
            0x1209, 0x5150, 0x5349544C, [0] * 18,
        )  # fmt: skip

    def flight_information(self) -> Any:
        c = self.commander
        arm_us = int(self.epoch_s(c.armed_at) * 1e6) if c.armed else 0
        return mav.MAVLink_flight_information_message(self._ms, arm_us, 0, 0, 0)
