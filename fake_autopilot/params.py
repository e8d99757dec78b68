"""The parameter table: PX4-named parameters plus the simulation's own knobs (``SIM_*``).

Types follow PX4 (MAVSDK checks them): floats are REAL32, integers INT32 and travel bytewise in
PARAM_VALUE's float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

INT32 = 6  # MAV_PARAM_TYPE_INT32
REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamDef:
    name: str
    type: int
    default: float
    minimum: float
    maximum: float
    doc: str


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamDef:
    return ParamDef(name, REAL32, float(default), lo, hi, doc)


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamDef:
    return ParamDef(name, INT32, int(default), lo, hi, doc)


PARAM_DEFS: tuple[ParamDef, ...] = (
    # Mission / commander (PX4 names and defaults)
    _f("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "Takeoff altitude above home, m"),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "Offboard setpoint-loss timeout, s"),
    _i("COM_OBL_RC_ACT", 5, 0, 7, "Offboard-loss action: 0 position(=hold), 4 land, 5 hold"),
    _i("SYS_FAILURE_EN", 0, 0, 1, "Enable failure injection (MAV_CMD_INJECT_FAILURE)"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "Auto-disarm delay after landing, s (<0 off)"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "Auto-disarm if armed but no takeoff, s (<0 off)"),
    _i("COM_POSCTL_NAVL", 1, 0, 2, "Position-loss action: 0 hold altitude, 1 land, 2 descend"),
    _f("COM_LOW_BAT_ACT", 0.0, 0.0, 3.0, "Low-battery action (0 warn only)"),
    _i("EKF2_NOAID_TOUT", 5_000_000, 500_000, 1_000_000_000, "Dead-reckoning limit, us"),
    _f("RTL_RETURN_ALT", 30.0, 0.0, 150.0, "Return altitude above home, m"),
    _f("NAV_ACC_RAD", 1.0, 0.05, 200.0, "Acceptance radius for goto/RTL, m"),
    # Mission (navigator.py)
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "Mission altitude acceptance radius, m"),
    _f("MIS_DIST_1WP", 900.0, 0.0, 10000.0, "Max first-waypoint distance from home, m (0 off)"),
    _f("MIS_YAW_ERR", 12.0, 0.0, 90.0, "Mission heading acceptance, deg"),
    _f("MIS_YAW_TMT", -1.0, -1.0, 20.0, "Mission heading timeout, s (<0 none)"),
    # Multicopter position control
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "Max horizontal speed, m/s"),
    _f("MPC_XY_CRUISE", 5.0, 0.0, 20.0, "Cruise speed in auto modes, m/s"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "Max climb rate, m/s"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "Max descent rate, m/s"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "Max tilt in air, deg"),
    _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "Takeoff climb rate, m/s"),
    _f("MPC_LAND_SPEED", 0.7, 0.6, 3.0, "Landing descent rate, m/s"),
    _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "Hover thrust (normalised collective)"),
    # Battery
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "Low battery threshold (fraction)"),
    # Simulation knobs
    _f("SIM_WIND_N", 0.0, -30.0, 30.0, "Constant wind towards north, m/s"),
    _f("SIM_WIND_E", 0.0, -30.0, 30.0, "Constant wind towards east, m/s"),
    _f("SIM_WIND_D", 0.0, -10.0, 10.0, "Constant wind downwards, m/s"),
    _f("SIM_GUST_STD", 0.0, 0.0, 10.0, "Gust 1-sigma (Gauss-Markov), m/s"),
    _f("SIM_GUST_TAU", 2.0, 0.1, 60.0, "Gust correlation time, s"),
    _f("SIM_GPS_NOISE", 0.05, 0.0, 20.0, "GPS horizontal 1-sigma (Gauss-Markov), m"),
    _f("SIM_GPS_TAU", 30.0, 0.1, 600.0, "GPS error correlation time, s"),
    _f("SIM_GPS_RATE", 10.0, 1.0, 20.0, "GPS output rate, Hz"),
    _f("SIM_GPS_LAT", 0.1, 0.0, 2.0, "GPS latency, s"),
    _i("SIM_GPS_SATS", 16, 0, 40, "Satellites visible in good conditions"),
    _f("SIM_GPS_JUMP", 5.0, 0.0, 1000.0, "Position step of a GPS 'wrong'/jump fault, m"),
    _f("SIM_GPS_DRIFT", 0.0, 0.0, 20.0, "If > 0, 'wrong' walks off at this rate, m/s"),
    _f("SIM_ATT_NOISE", 0.1, 0.0, 5.0, "Attitude estimate 1-sigma, deg"),
    _f("SIM_ACC_BIAS", 0.02, 0.0, 1.0, "Accel bias random walk, m/s^2 per sqrt(s)"),
    _f("SIM_LINK_LOSS", 0.0, 0.0, 100.0, "Link packet loss, percent (both ways)"),
    _f("SIM_LINK_LAT", 0.0, 0.0, 5.0, "Link added latency, s (both ways)"),
    _f("SIM_LINK_JIT", 0.0, 0.0, 5.0, "Link latency jitter (uniform +-), s"),
    _f("SIM_LINK_ULOSS", 0.0, 0.0, 100.0, "Extra uplink (GCS->vehicle) loss, percent"),
    # GPS fault knobs read by MAV_CMD_INJECT_FAILURE (unit GPS), and link outage windows
    _f("SIM_GPS_BEAR", 90.0, -360.0, 360.0, "Bearing of a GPS jump/drift fault, deg from north"),
    _f("SIM_GPS_EPH_RT", 1.0, 0.0, 100.0, "GPS 'garbage' (degraded): eph growth, m/s"),
    _f("SIM_GPS_PERIOD", 2.0, 0.05, 600.0, "GPS 'intermittent': on/off period, s"),
    _f("SIM_GPS_DUTY", 0.5, 0.0, 1.0, "GPS 'intermittent': fraction of the period on"),
    _f("SIM_GPS_SLOW_HZ", 1.0, 0.05, 20.0, "GPS 'slow': output rate, Hz"),
    _f("SIM_GPS_DELAY", 1.0, 0.0, 10.0, "GPS 'delayed': extra latency, s"),
    _f("SIM_LINK_OUT_AT", -1.0, -1.0, 1e6, "Link outage start, sim s (<0 none)"),
    _f("SIM_LINK_OUT_S", 0.0, 0.0, 3600.0, "Link outage duration, s (from SIM_LINK_OUT_AT)"),
    _i("COM_POS_FS_DELAY", 1, 0, 100, "Position-loss failsafe delay after invalid, s"),
    # Orbit (DO_ORBIT, PX4 FlightTaskOrbit)
    _f("MC_ORBIT_RAD_MAX", 1000.0, 1.0, 10000.0, "Maximum orbit radius, m"),
    _i("MC_ORBIT_YAW_MOD", 0, 0, 4, "Orbit yaw: 0 to centre, 1 initial, 2 free, 3 tangent, 4 RC"),
    # Geofence (PX4 geofence_params.c; uploaded areas: geofence.Geofence.areas)
    _i("GF_ACTION", 2, 0, 5, "Geofence breach: 0 none, 1 warn, 2 hold, 3 RTL, 4 terminate, 5 land"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "Max horizontal distance from home, m (0 off)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "Max height above home, m (0 off)"),
)


class ParamError(ValueError):
    """A parameter name, value or file is not acceptable."""


class ParamTable:
    """Values by name, in the fixed order of ``PARAM_DEFS`` (that order is the index)."""

    def __init__(self) -> None:
        self.defs = {d.name: d for d in PARAM_DEFS}
        self.names = [d.name for d in PARAM_DEFS]
        self.values: dict[str, float] = {d.name: d.default for d in PARAM_DEFS}
        self._listeners: list[Callable[[str, float], None]] = []

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def index(self, name: str) -> int:
        return self.names.index(name)

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def set(self, name: str, value: float) -> float:
        """Validate and store ``value``; return what was stored. Raises ParamError."""
        d = self.defs.get(name)
        if d is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if d.type == INT32:
            if value != int(value):
                raise ParamError(f"{name}: integer parameter, got {value}")
            value = int(value)
        if not d.minimum <= value <= d.maximum:
            raise ParamError(f"{name}: {value} outside [{d.minimum}, {d.maximum}]")
        old = self.values[name]
        self.values[name] = value
        if value != old:
            for listener in self._listeners:
                listener(name, value)
        return value

    def load_file(self, path: Path) -> None:
        """Load ``NAME VALUE`` lines (``#`` comments) or QGroundControl ``.params`` rows."""
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ParamError(f"{path}: cannot read params file: {e.strerror}") from None
        except UnicodeDecodeError as e:
            raise ParamError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
        if "\x00" in text:
            raise ParamError(f"{path}: not a text file (it holds NUL bytes)")
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.replace(",", " ").replace("=", " ").split()
            if len(fields) == 5:  # QGC: sysid compid name value type
                fields = fields[2:4]
            if len(fields) != 2:
                shown = raw if len(raw) <= 60 else raw[:57] + "..."
                raise ParamError(f"{path}:{lineno}: expected 'NAME VALUE', got {shown!r}")
            name, text_value = fields
            try:
                value = float(text_value)
            except ValueError:
                raise ParamError(f"{path}:{lineno}: {name}: not a number: {text_value!r}") from None
            try:
                self.set(name, value)
            except ParamError as e:
                raise ParamError(f"{path}:{lineno}: {e}") from None

    def wire_value(self, name: str) -> float:
        """The float that goes in PARAM_VALUE.param_value (ints bytewise-encoded)."""
        value = self.values[name]
        if self.defs[name].type == INT32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def from_wire(self, name: str, wire: float, wire_type: int) -> float:
        """Decode PARAM_SET.param_value sent as ``wire_type``."""
        if wire_type in (1, 2, 3, 4, 5, 6):  # int types, bytewise
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)
