"""Commander: arming, flight modes, the land detector, auto modes and failsafes.

It owns no socket. ``handle_command`` answers MAVLink commands with a MAV_RESULT; ``update``
runs once per control step and returns the setpoint the control cascade should follow (or None
for motors off). Status texts and "send a heartbeat now" go out through callbacks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from math import hypot
from typing import Any, Literal, Protocol

from . import modes
from .battery import Battery
from .control import AttitudeSetpoint, RateSetpoint, TrajectorySetpoint
from .dynamics import RigidBodyState
from .estimator import Estimator
from .floats import finite
from .geodesy import GeoOrigin
from .modes import (
    ALTCTL,
    HOLD,
    LAND,
    MISSION,
    OFFBOARD,
    ORBIT,
    POSCTL,
    RTL,
    TAKEOFF,
    Main,
    Mode,
    Sub,
)
from .navigator import Navigator
from .params import ParamTable
from .sensors import GpsSensor

NAN = float("nan")

# MAV_RESULT
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5

# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4

# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO = 0, 1, 2, 3, 4, 5, 6

FORCE_MAGIC = 21196

#: What ``Commander.update`` returns: a setpoint to fly, "idle" (armed on the ground, motors
#: at idle) or None (disarmed, motors off). ``Simulation.step`` takes the same.
Command = TrajectorySetpoint | AttitudeSetpoint | RateSetpoint | Literal["idle"] | None


class VehicleView(Protocol):
    """What the commander reads of the vehicle: ``fake_autopilot.simulation.Simulation``."""

    @property
    def t(self) -> float: ...  # sim time, s
    @property
    def yaw_est(self) -> float: ...  # estimated yaw, rad
    @property
    def origin(self) -> GeoOrigin: ...
    @property
    def truth(self) -> RigidBodyState: ...  # for the land detector's ground contact
    @property
    def est(self) -> Estimator: ...
    @property
    def gps(self) -> GpsSensor: ...
    @property
    def battery(self) -> Battery: ...


@dataclass
class OffboardSetpoint:
    """The last offboard setpoint: a control setpoint plus the sim time it arrived."""

    setpoint: TrajectorySetpoint | AttitudeSetpoint | RateSetpoint
    kind: str  # position, velocity, acceleration, attitude, rate, ...
    t: float
    body_velocity: tuple[float, float, float] | None = None  # frame BODY_NED: rotate by yaw
    body_yaw_rate: float = NAN


@dataclass
class Carrot:
    """A point moving towards a target at bounded speed and acceleration (auto-mode setpoint)."""

    n: float = 0.0
    e: float = 0.0
    d: float = 0.0
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0

    def reset(
        self, n: float, e: float, d: float, vn: float = 0.0, ve: float = 0.0, vd: float = 0.0
    ) -> None:
        self.n, self.e, self.d, self.vn, self.ve, self.vd = n, e, d, vn, ve, vd

    def step(
        self,
        dt: float,
        tn: float,
        te: float,
        td: float,
        v_xy: float,
        v_up: float,
        v_dn: float,
        acc: float = 2.0,
    ) -> None:
        """Move ``dt`` s towards (tn, te, td) m NED at most v_xy / v_up / v_dn m/s, acc m/s²."""
        dn, de = tn - self.n, te - self.e
        dist = hypot(dn, de)
        speed = min(v_xy, math.sqrt(2.0 * acc * 0.8 * dist)) if dist > 1e-6 else 0.0
        wn, we = (speed * dn / dist, speed * de / dist) if dist > 1e-6 else (0.0, 0.0)
        dd = td - self.d
        vz_lim = v_dn if dd > 0 else v_up
        wd = math.copysign(min(vz_lim, math.sqrt(2.0 * acc * 0.8 * abs(dd))), dd)
        dv = acc * dt
        self.vn += max(-dv, min(dv, wn - self.vn))
        self.ve += max(-dv, min(dv, we - self.ve))
        self.vd += max(-dv, min(dv, wd - self.vd))
        self.n += self.vn * dt
        self.e += self.ve * dt
        self.d += self.vd * dt
        # Never overshoot the target.
        if (tn - self.n) * dn + (te - self.e) * de < 0:
            self.n, self.e, self.vn, self.ve = tn, te, 0.0, 0.0
        if (td - self.d) * dd < 0:
            self.d, self.vd = td, 0.0

    def setpoint(self, yaw: float) -> TrajectorySetpoint:
        return TrajectorySetpoint(
            (self.n, self.e, self.d), (self.vn, self.ve, self.vd), (NAN, NAN, NAN), yaw, NAN
        )


@dataclass
class Commander:
    params: ParamTable
    sim: VehicleView
    status: Callable[[int, str], None]
    mode_changed: Callable[[], None]
    armed: bool = False
    mode: Mode = HOLD
    in_air: bool = False
    landed_state: int = ON_GROUND
    failsafe: bool = False
    offboard: OffboardSetpoint | None = None
    home_ned: tuple[float, float, float] | None = None
    home_set_count: int = 0
    cruise_speed: float = NAN
    target: tuple[float, float, float] | None = None
    target_yaw: float = NAN
    carrot: Carrot = field(default_factory=Carrot)
    blind: bool = False  # descending without a position estimate
    orbit: Any = None  # orbit.OrbitTask flown in ORBIT (DO_ORBIT)
    geofence: Any = None  # geofence.Geofence: checked every step (GF_ACTION)
    _hold_from_ground: bool = False  # a reposition while armed on the ground: climb first
    armed_at: float = 0.0
    _ground_since: float | None = None
    _air_since: float | None = None
    _rtl_phase: str = ""
    _offboard_lost: bool = False
    _pos_lost: bool = False
    _descend_only: bool = False  # COM_POSCTL_NAVL = 2: stay blind until on the ground
    _pos_invalid_since: float | None = None  # for COM_POS_FS_DELAY
    _bat_warned: bool = False
    _takeoff_started: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)
    navigator: Navigator = field(init=False)  # AUTO.MISSION (navigator.py)

    def __post_init__(self) -> None:
        self.navigator = Navigator(self.params, self.sim, self.status)

    # -- helpers -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.sim.t

    def _log(self, text: str) -> None:
        self.events.append((self.t, text))

    def failsafe_to(self, mode: Mode, restart: bool = False) -> None:
        """A failsafe's switch to ``mode`` (the geofence's GF_ACTION): none of ``set_mode``'s
        checks. ``restart``: in ``mode`` already, enter it again (Hold brakes and holds where
        the vehicle is, also out of a Hold flying to a target)."""
        if restart and mode == self.mode:
            self._enter(mode)
        else:
            self._set_mode(mode)

    def _set_mode(self, mode: Mode) -> None:
        if mode != self.mode:
            self._log(f"mode {modes.name(self.mode)} -> {modes.name(mode)}")
            self.mode = mode
            self.blind = False
            self._hold_from_ground = False
            self._enter(mode)
            self.mode_changed()

    def _enter(self, mode: Mode) -> None:
        est = self.sim.est
        if mode in (HOLD, POSCTL, LAND, RTL, TAKEOFF):
            self.carrot.reset(est.pn, est.pe, est.pd, est.vn, est.ve, est.vd)
            self.target = None
            self.target_yaw = self.sim.yaw_est
        if mode == RTL:
            self._rtl_phase = "climb"
        if mode == MISSION:
            self.navigator.start(self.in_air)
        if mode == TAKEOFF:
            self._takeoff_started = self.t
            home_d = self.home_ned[2] if self.home_ned else est.pd
            self.target = (est.pn, est.pe, home_d - self.params["MIS_TAKEOFF_ALT"])

    @property
    def _mission_landing(self) -> bool:
        return self.mode == MISSION and self.navigator.landing

    @property
    def _rtl_landing(self) -> bool:
        return self.mode == RTL and self._rtl_phase == "land"

    def set_home_here(self) -> None:
        est = self.sim.est
        self.home_ned = (est.pn, est.pe, est.pd)
        self.home_set_count += 1
        self._log("home set")

    def local_position_ok(self) -> bool:
        return self.sim.est.global_valid(self.t)

    def offboard_fresh(self) -> bool:
        return (
            self.offboard is not None
            and self.t - self.offboard.t <= self.params.values["COM_OF_LOSS_T"]
        )

    def prearm_failure(self) -> str | None:
        """The first failing pre-arm check, as PX4 words it, or None."""
        gps = self.sim.gps.last_output
        if gps is None or gps.fix_type < 3:
            return "GPS fix too low"
        if not self.sim.est.global_valid(self.t):
            return "global position required"
        if self.home_ned is None:
            return "home position not set"
        if self.sim.battery.remaining_pct < 100.0 * self.params["BAT_LOW_THR"]:
            return "low battery"
        if self.mode == OFFBOARD and not self.offboard_fresh():
            return "offboard signal lost"
        if self.mode == MISSION and self.navigator.check(self.home_ned) is not None:
            return "no valid mission"
        return None

    # -- commands ------------------------------------------------------------------------------
    def arm(self, forced: bool) -> int:
        if self.armed:
            return ACCEPTED
        reason = self.prearm_failure()
        if reason is not None:
            self.status(CRITICAL, f"Arming denied: {reason}")
            return TEMP_REJECTED
        self.armed = True
        self.armed_at = self.t
        self.in_air = False
        self.set_home_here()
        self.status(INFO, "Armed by external command")
        self.mode_changed()
        return ACCEPTED

    def disarm(self, forced: bool, reason: str = "external command") -> int:
        if not self.armed:
            return ACCEPTED
        if self.in_air and not forced:
            self.status(CRITICAL, "Disarming denied: not landed")
            return TEMP_REJECTED
        self.armed = False
        self.in_air = False
        self._hold_from_ground = False
        self.landed_state = ON_GROUND
        self.status(INFO, f"Disarmed by {reason}")
        if self.mode in (LAND, TAKEOFF, RTL):
            self._set_mode(HOLD)
        self.mode_changed()
        return ACCEPTED

    def takeoff(self, alt_amsl: float) -> int:
        if not self.armed:
            self.status(CRITICAL, "Takeoff denied: disarmed")
            return TEMP_REJECTED
        if not self.local_position_ok():
            self.status(CRITICAL, "Takeoff denied: no position estimate")
            return TEMP_REJECTED
        self._set_mode(TAKEOFF)
        if finite(alt_amsl):  # a finite p7 is AMSL (PX4 FlightTaskTakeoff)
            est = self.sim.est
            home_d = self.home_ned[2] if self.home_ned else 0.0  # set on arming
            home_amsl = self.sim.origin.alt_m - home_d
            self.target = (est.pn, est.pe, home_d - (alt_amsl - home_amsl))
        return ACCEPTED

    def land(self) -> int:
        self._set_mode(LAND)  # PX4 always allows LAND
        return ACCEPTED

    def set_mode(self, main: int, sub: int) -> int:
        try:
            mode: Mode = (Main(main), Sub(sub) if main == Main.AUTO else Sub.NONE)
        except ValueError:
            return UNSUPPORTED
        if mode == (Main.AUTO, Sub.NONE):
            mode = MISSION
        if mode == self.mode:
            return ACCEPTED
        needs_pos = mode in (HOLD, RTL, TAKEOFF, POSCTL, MISSION)
        if mode == OFFBOARD:
            ob = self.offboard
            if ob is None or not self.offboard_fresh():
                self.status(CRITICAL, "Switching to Offboard denied: no offboard signal")
                return TEMP_REJECTED
            if ob.kind in ("position", "velocity") and not self.local_position_ok():
                self.status(CRITICAL, "Switching to Offboard denied: no local position")
                return TEMP_REJECTED
        elif mode == MISSION and (why := self.navigator.check(self.home_ned)):
            self.status(CRITICAL, f"Switching to Mission denied: {why}")
            return TEMP_REJECTED
        elif mode == TAKEOFF:
            return self.takeoff(NAN)
        elif mode not in modes.NAMES:
            return UNSUPPORTED
        if needs_pos and not self.local_position_ok():
            self.status(CRITICAL, f"Switching to {modes.name(mode)} denied: no position")
            return TEMP_REJECTED
        self._offboard_lost = False
        self._set_mode(mode)
        return ACCEPTED

    def reposition(self, n: float, e: float, d: float, yaw: float) -> int:
        """DO_REPOSITION as PX4: Hold at (n, e, d) while armed, from any mode (also out of
        Takeoff and Land); armed on the ground it climbs to the target first."""
        if not self.armed:
            return TEMP_REJECTED
        if not self.local_position_ok():
            return TEMP_REJECTED
        self._set_mode(HOLD)
        self.target = (n, e, d)
        self.target_yaw = yaw if finite(yaw) else self.sim.yaw_est
        self._hold_from_ground = not self.in_air
        return ACCEPTED

    def start_orbit(self, task: Any) -> int:
        """Fly ``task`` (an ``orbit.OrbitTask``) in Orbit (PX4's POSCTL.ORBIT)."""
        est = self.sim.est
        task.start(est.pn, est.pe, est.pd, est.vn, est.ve, est.vd)
        self.orbit = task
        self._set_mode(ORBIT)
        return ACCEPTED

    def change_speed(self, speed: float) -> int:
        if not finite(speed) or speed <= 0:
            self.cruise_speed = NAN
        else:
            self.cruise_speed = min(speed, self.params["MPC_XY_VEL_MAX"])
        return ACCEPTED

    def set_offboard(self, sp: OffboardSetpoint) -> None:
        self.offboard = sp

    # -- periodic ------------------------------------------------------------------------------
    def update(self, dt: float) -> Command:
        """One control step: land detector, failsafes, and the setpoint to fly."""
        if self.home_ned is None and not self.armed and self.sim.est.global_valid(self.t):
            self.set_home_here()  # PX4 sets home once the position estimate is valid
        self._land_detector()
        self._failsafes()
        if self.geofence is not None:
            self.geofence.check(self)
        if not self.armed:
            return None
        flying_mission = self.mode == MISSION and not self.navigator.finished
        grounded = not self.in_air and self.mode not in (TAKEOFF, OFFBOARD)
        if grounded and not self._hold_from_ground and not flying_mission:
            return "idle"
        return self._setpoint(dt)

    # -- what the navigator asks of the commander -----------------------------------------------
    def cruise(self) -> float:
        return self._cruise()

    def home_d(self) -> float:
        return self.home_ned[2] if self.home_ned else self.sim.est.pd

    def mission_loaded(self, items: list, current: int) -> None:
        """A mission was stored (or cleared): the navigator starts over on it and, home known,
        the feasibility check speaks now (PX4 checks after each upload)."""
        self.navigator.load(items, current)
        if items and self.home_ned is not None:
            self.navigator.check(self.home_ned)

    def mission_rtl(self) -> None:
        self._set_mode(RTL)

    def mission_finished(self) -> None:
        """Finished: hold in the air; landed (a mission ending in a land), stay and disarm."""
        if self.in_air:
            self._set_mode(HOLD)

    def mission_state(self) -> int:
        valid = self.navigator.feasibility(self.home_ned) is None
        return self.navigator.mission_state(self.mode == MISSION, self.mode == HOLD, valid)

    def _cruise(self) -> float:
        v = self.cruise_speed if finite(self.cruise_speed) else self.params["MPC_XY_CRUISE"]
        return min(v, self.params["MPC_XY_VEL_MAX"])

    def _setpoint(self, dt: float) -> Command:
        p, est, c = self.params.values, self.sim.est, self.carrot  # a dict: read each step
        yaw = self.target_yaw if finite(self.target_yaw) else self.sim.yaw_est
        up, dn = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        if self.blind or (self.mode == ALTCTL):
            # No horizontal position: level flight; hold or descend on the barometer.
            if self.mode == ALTCTL:
                return TrajectorySetpoint(
                    (NAN, NAN, c.d), (NAN, NAN, 0.0), (0.0, 0.0, NAN), yaw, NAN
                )
            return TrajectorySetpoint(
                (NAN, NAN, NAN), (NAN, NAN, p["MPC_LAND_SPEED"]), (0.0, 0.0, NAN), yaw, NAN
            )
        if self.mode == TAKEOFF:
            assert self.target is not None  # set on entering TAKEOFF
            tn, te, td = self.target
            c.step(dt, tn, te, td, 1.0, p["MPC_TKO_SPEED"], dn)
            if abs(est.pd - td) < 0.1 and abs(est.vd) < 0.3:
                self.status(INFO, "Takeoff complete, holding")
                self._set_mode(HOLD)
                self.target = (tn, te, td)
            return c.setpoint(yaw)
        if self._hold_from_ground:  # a reposition from the ground: climb, then go
            if self.in_air or self.target is None:
                self._hold_from_ground = False
            else:
                c.step(dt, c.n, c.e, self.target[2], 1.0, p["MPC_TKO_SPEED"], dn)
                return c.setpoint(yaw)
        if self.mode == ORBIT and self.orbit is not None:
            return self.orbit.setpoint(dt, est, self._cruise(), up, dn)
        if self.mode in (HOLD, POSCTL):
            if self.target is None:
                # Brake to a stop and hold there.
                c.step(dt, c.n, c.e, c.d, self._cruise(), up, dn, acc=3.0)
                if abs(c.vn) + abs(c.ve) + abs(c.vd) < 1e-3:
                    self.target = (c.n, c.e, c.d)
            else:
                c.step(dt, *self.target, self._cruise(), up, dn)
            return c.setpoint(yaw)
        if self.mode == LAND:
            c.step(dt, c.n, c.e, c.d + 100.0, 0.0, up, p["MPC_LAND_SPEED"], acc=1.5)
            sp = c.setpoint(yaw)
            # Below the carrot the ground stops us: command the descent rate, not a position.
            return TrajectorySetpoint(
                (c.n, c.e, NAN), (0.0, 0.0, p["MPC_LAND_SPEED"]), (NAN, NAN, NAN), sp.yaw, NAN
            )
        if self.mode == RTL:
            home = self.home_ned or (0.0, 0.0, 0.0)
            rtl_d = min(home[2] - p["RTL_RETURN_ALT"], est.pd)
            if self._rtl_phase == "climb":
                c.step(dt, c.n, c.e, rtl_d, self._cruise(), up, dn)
                if abs(est.pd - rtl_d) < 0.3:
                    self._rtl_phase = "return"
            elif self._rtl_phase == "return":
                c.step(dt, home[0], home[1], c.d, self._cruise(), up, dn)
                at_home = (c.n, c.e) == (home[0], home[1])
                if at_home and hypot(est.pn - home[0], est.pe - home[1]) < 0.2:
                    self._rtl_phase = "land"
                    self.status(INFO, "RTL: landing at home")
            elif self._rtl_phase == "land":
                # Like PX4, RTL descends onto home itself (mode stays Return until landed).
                return TrajectorySetpoint(
                    (home[0], home[1], NAN), (0.0, 0.0, p["MPC_LAND_SPEED"]), (NAN,) * 3, yaw, NAN
                )
            return c.setpoint(yaw)
        if self.mode == MISSION:
            return self.navigator.setpoint(dt, self)
        if self.mode == OFFBOARD and self.offboard is not None:
            return self._offboard_setpoint(self.offboard)
        return c.setpoint(yaw)

    def _offboard_setpoint(
        self, ob: OffboardSetpoint
    ) -> TrajectorySetpoint | AttitudeSetpoint | RateSetpoint:
        sp = ob.setpoint
        # A body-frame velocity comes only with a trajectory setpoint (SET_POSITION_TARGET_*).
        if ob.body_velocity is not None and isinstance(sp, TrajectorySetpoint):
            f, r, dwn = ob.body_velocity
            yaw = self.sim.yaw_est
            cy, sy = math.cos(yaw), math.sin(yaw)
            return TrajectorySetpoint(
                sp.position,
                (f * cy - r * sy, f * sy + r * cy, dwn),
                sp.acceleration,
                NAN,
                ob.body_yaw_rate,
            )
        return ob.setpoint

    def _land_detector(self) -> None:
        t, truth, est = self.t, self.sim.truth, self.sim.est
        if not self.armed:
            self.in_air = False
            self.landed_state = ON_GROUND
            self._ground_since = None
            return
        if not self.in_air:
            if not truth.on_ground and self.home_ned and est.pd < self.home_ned[2] - 0.2:
                self.in_air = True
                self._air_since = t
                self.status(INFO, "Takeoff detected")
                self.mode_changed()
        else:
            descending_cmd = (
                self.mode == LAND or self.blind or self._rtl_landing or self._mission_landing
            )
            settled = truth.on_ground and abs(truth.vd) < 0.3
            if settled and (descending_cmd or self.mode in (HOLD, OFFBOARD)):
                if self._ground_since is None:
                    self._ground_since = t
                elif t - self._ground_since > 0.5:
                    self.in_air = False
                    self.status(INFO, "Landing detected")
                    self.mode_changed()
            else:
                self._ground_since = None
        if self.in_air:
            landing = self.mode == LAND or self.blind or self._rtl_landing or self._mission_landing
            self.landed_state = (
                LANDING if landing else (TAKING_OFF if self.mode == TAKEOFF else IN_AIR)
            )
        else:
            self.landed_state = TAKING_OFF if self.mode == TAKEOFF else ON_GROUND
        # Auto-disarm after landing, or armed on the ground without taking off.
        p = self.params.values
        if not self.in_air and self._ground_since is not None and p["COM_DISARM_LAND"] >= 0:
            if t - self._ground_since > 0.5 + p["COM_DISARM_LAND"]:
                self.disarm(True, "auto disarm after landing")
                self._ground_since = None
        elif (
            not self.in_air
            and self._air_since is None
            and self.mode != TAKEOFF
            and p["COM_DISARM_PRFLT"] >= 0
            and t - self.armed_at > p["COM_DISARM_PRFLT"]
        ):
            self.disarm(True, "auto preflight disarming")

    def _failsafes(self) -> None:
        if not self.armed:
            self._pos_lost = self._descend_only = self.failsafe = False
            self._pos_invalid_since = None
            return
        p, t = self.params.values, self.t
        # Offboard setpoint loss.
        if self.mode == OFFBOARD and not self.offboard_fresh():
            act = int(p["COM_OBL_RC_ACT"])
            self._offboard_lost = True
            if act == 4 or not self.local_position_ok():
                self.status(CRITICAL, "Failsafe: offboard signal lost, landing")
                self._set_mode(LAND)
                if not self.local_position_ok():  # no position to land on: descend level
                    self.blind = True
                    self._pos_lost = True
            else:
                self.status(CRITICAL, "Failsafe: offboard signal lost, holding")
                self._set_mode(HOLD)
        # Position loss (the estimator's dead-reckoning timeout, EKF2_NOAID_TOUT), after
        # COM_POS_FS_DELAY (PX4 <= 1.13), then as PX4's COM_POSCTL_NAVL: 0 hold altitude
        # (Altitude mode, level, on the barometer), 1 land (descend level until the position
        # is back, then land on it), 2 descend (level, to the ground, whatever happens).
        pos_ok = self.local_position_ok()
        needs_pos = (
            self.mode in (HOLD, RTL, POSCTL, TAKEOFF, MISSION, ORBIT)
            or (
                self.mode == OFFBOARD
                and self.offboard is not None
                and self.offboard.kind in ("position", "velocity")
            )
            or (self.mode == LAND and not self.blind)
        )
        if pos_ok:
            self._pos_invalid_since = None
        elif self._pos_invalid_since is None:
            self._pos_invalid_since = t
        delayed = (
            self._pos_invalid_since is not None
            and t - self._pos_invalid_since >= p["COM_POS_FS_DELAY"]
        )
        if not pos_ok and delayed and not self._pos_lost and self.in_air and needs_pos:
            self._pos_lost = True
            self.failsafe = True
            act = int(p["COM_POSCTL_NAVL"])
            if act == 0:
                self.status(CRITICAL, "Failsafe: no position estimate, holding altitude")
                self.carrot.reset(self.carrot.n, self.carrot.e, self.sim.est.pd)
                self._set_mode(ALTCTL)
            else:
                word = "landing" if act == 1 else "descending"
                self.status(CRITICAL, f"Failsafe: no position estimate, {word}")
                self._set_mode(LAND)
                self.blind = True
                self._descend_only = act == 2
        elif pos_ok and self._pos_lost:
            self._pos_lost = False
            self.failsafe = False
            self.status(INFO, "Position estimate recovered")
            if self.mode == LAND and self.blind and not self._descend_only:
                self.blind = False
                self._enter(LAND)
        # Battery.
        if not self._bat_warned and self.sim.battery.remaining_pct < 100 * p["BAT_LOW_THR"]:
            self._bat_warned = True
            self.status(WARNING, "Low battery level")
        del t
