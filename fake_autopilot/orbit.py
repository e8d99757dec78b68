"""Orbit: MAV_CMD_DO_ORBIT flown as PX4's multicopter FlightTaskOrbit does (mode POSCTL.ORBIT).

DO_ORBIT (34): p1 radius (m; > 0 clockwise seen from above, < 0 counter-clockwise), p2 tangential
speed (m/s; NaN: 1 m/s, or the current one while orbiting), p3 yaw behaviour (``YawBehaviour``;
NaN or 5: ``MC_ORBIT_YAW_MOD``, or unchanged while orbiting), p4 number of orbits (ignored, as
PX4: orbit until told otherwise), x/y centre (NaN / INT32_MAX: the current centre while orbiting,
else ``radius`` south of the vehicle, which is then on the circle, as PX4), z altitude AMSL
whatever the frame (NaN: the current one).

Radius ``1 m <= |r| <= MC_ORBIT_RAD_MAX``, else "Orbit radius limit exceeded" and the task fails
(the vehicle brakes and holds where it is, still in Orbit, as PX4's failsafe task). The speed is
limited to 10 m/s and to a centripetal acceleration ``v^2/r <= 2 m/s^2``. Far from the circle the
vehicle first flies straight to its nearest point at cruise speed, then circles: a position on
the circle (the vehicle's own bearing from the centre), the tangential velocity and the
centripetal acceleration as feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any

from . import commander as cmdr
from . import modes
from .commander import Carrot
from .control import TrajectorySetpoint
from .floats import finite

if TYPE_CHECKING:
    from .commander import Commander

NAN = float("nan")
CMD_DO_ORBIT = 34
INT32_MAX = 2**31 - 1
RADIUS_MIN_M = 1.0  # FlightTaskOrbit _radius_min
VELOCITY_MAX_M_S = 10.0  # FlightTaskOrbit _velocity_max
ACCELERATION_MAX_M_S2 = 2.0  # FlightTaskOrbit _acceleration_max (centripetal)
DEFAULT_VELOCITY_M_S = 1.0  # FlightTaskOrbit's initial _orbit_velocity
APPROACH_DONE_M = 0.5  # radial distance from the circle below which the approach ends
APPROACH_DONE_M_S = 0.3  # ... once the vehicle has (nearly) stopped there
SPEED_SLEW_M_S2 = 1.0  # the tangential speed ramps up (or changes) at most this fast
RADIUS_KI = 0.5  # 1/s: the radial error of the estimate is integrated into the circle flown
RADIUS_TRIM_MAX_M = 1.0  # ... at most this much (the cascade's steady lag is ~0.2 m)


class YawBehaviour(IntEnum):
    """ORBIT_YAW_BEHAVIOUR (MAVLink): where the nose points while orbiting."""

    FRONT_TO_CENTER = 0
    INITIAL_HEADING = 1
    UNCONTROLLED = 2
    FRONT_TANGENT = 3
    RC_CONTROLLED = 4  # no RC here: as INITIAL_HEADING
    UNCHANGED = 5


@dataclass
class OrbitTask:
    """One orbit: centre (NED m), altitude (down, m), signed speed (> 0 clockwise), yaw."""

    center_n: float
    center_e: float
    d: float
    radius: float  # > 0
    velocity: float  # signed: > 0 clockwise seen from above (north -> east)
    yaw_behaviour: YawBehaviour = YawBehaviour.FRONT_TO_CENTER
    initial_yaw: float = 0.0
    failed: bool = False  # radius out of range: brake and hold (PX4's failsafe task)
    approaching: bool = True
    carrot: Carrot = field(default_factory=Carrot)
    speed_now: float = 0.0  # signed, ramping towards ``velocity``
    radius_trim: float = 0.0  # added to the radius flown (integral of the radial error)

    def start(self, n: float, e: float, d: float, vn: float, ve: float, vd: float) -> None:
        """Begin from the vehicle's estimated state."""
        self.carrot.reset(n, e, d, vn, ve, vd)
        self.speed_now = self._tangential(n, e, vn, ve)  # a re-command keeps the speed flown
        self.approaching = abs(math.hypot(n - self.center_n, e - self.center_e) - self.radius) > (
            APPROACH_DONE_M
        )

    def setpoint(self, dt: float, est: Any, cruise: float, up: float, dn: float):
        """The trajectory setpoint for one control step, from the estimate ``est``."""
        n, e = est.pn, est.pe
        c = self.carrot
        if self.failed:
            c.step(dt, c.n, c.e, c.d, cruise, up, dn, acc=3.0)
            return c.setpoint(NAN)
        rn, re = n - self.center_n, e - self.center_e
        rho = math.hypot(rn, re)
        un, ue = (rn / rho, re / rho) if rho > 1e-3 else (1.0, 0.0)
        on_n, on_e = self.center_n + self.radius * un, self.center_e + self.radius * ue
        if self.approaching:
            c.step(dt, on_n, on_e, self.d, cruise, up, dn)
            arrived = (c.n, c.e) == (on_n, on_e) or math.hypot(c.n - on_n, c.e - on_e) < 0.05
            slow = math.hypot(est.vn, est.ve) < APPROACH_DONE_M_S
            if arrived and slow and abs(rho - self.radius) < APPROACH_DONE_M:
                self.approaching = False
                self.speed_now = self._tangential(n, e, est.vn, est.ve)
            return c.setpoint(self._yaw(un, ue))
        dv = SPEED_SLEW_M_S2 * dt
        self.speed_now += max(-dv, min(dv, self.velocity - self.speed_now))
        v = self.speed_now
        trim = self.radius_trim + RADIUS_KI * (self.radius - rho) * dt
        self.radius_trim = max(-RADIUS_TRIM_MAX_M, min(RADIUS_TRIM_MAX_M, trim))
        r = self.radius + self.radius_trim
        tn, te = -ue, un  # unit tangent, clockwise seen from above (north -> east)
        a = v * v / self.radius
        return TrajectorySetpoint(
            (self.center_n + r * un, self.center_e + r * ue, self.d),
            (v * tn, v * te, NAN),
            (-a * un, -a * ue, NAN),
            self._yaw(un, ue),
            NAN,
        )

    def _tangential(self, n: float, e: float, vn: float, ve: float) -> float:
        """The velocity's component along this circle's clockwise tangent at (n, e)."""
        rn, re = n - self.center_n, e - self.center_e
        rho = math.hypot(rn, re)
        return (rn * ve - re * vn) / rho if rho > 1e-3 else 0.0

    def _yaw(self, un: float, ue: float) -> float:
        yb = self.yaw_behaviour
        if yb == YawBehaviour.FRONT_TO_CENTER:
            return math.atan2(-ue, -un)
        if yb == YawBehaviour.FRONT_TANGENT:
            s = 1.0 if self.velocity >= 0 else -1.0
            return math.atan2(s * un, -s * ue)
        if yb == YawBehaviour.UNCONTROLLED:
            return NAN
        return self.initial_yaw


def command(c: Commander, p: list[float], is_int: bool) -> int:
    """MAV_CMD_DO_ORBIT with params ``p`` (p5/p6 lat/lon, ×1e7 in COMMAND_INT; p7 AMSL): the
    MAV_RESULT. ACCEPTED switches to Orbit; TEMPORARILY_REJECTED when Orbit cannot run
    (disarmed, on the ground, no position estimate)."""
    est, origin = c.sim.est, c.sim.origin
    if not c.armed or not c.in_air or not c.local_position_ok():
        c.status(cmdr.CRITICAL, "Orbit denied: not flying with a position estimate")
        return cmdr.TEMP_REJECTED
    current = c.orbit if c.mode == modes.ORBIT else None
    r_cmd = p[0]
    radius = abs(r_cmd) if finite(r_cmd) and r_cmd != 0 else (current.radius if current else 1.0)
    direction = (
        math.copysign(1.0, r_cmd)
        if finite(r_cmd) and r_cmd != 0
        else (math.copysign(1.0, current.velocity) if current else 1.0)
    )
    speed = abs(p[1]) if finite(p[1]) else (abs(current.velocity) if current else None)
    speed = DEFAULT_VELOCITY_M_S if speed is None else speed
    speed = min(speed, VELOCITY_MAX_M_S, math.sqrt(ACCELERATION_MAX_M_S2 * max(radius, 1e-3)))
    yb_raw = p[2]
    if finite(yb_raw) and 0 <= yb_raw < 4.5:
        yaw_b = YawBehaviour(int(yb_raw + 0.5))
    elif current is not None:
        yaw_b = current.yaw_behaviour
    else:
        yaw_b = YawBehaviour(int(c.params["MC_ORBIT_YAW_MOD"]))
    lat, lon = p[4], p[5]
    if is_int:
        has_center = finite(lat) and finite(lon) and INT32_MAX not in (int(lat), int(lon))
        lat, lon = lat * 1e-7, lon * 1e-7
    else:
        has_center = finite(lat) and finite(lon)
    if has_center:
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return cmdr.DENIED
        cn, ce, _ = origin.to_ned(lat, lon, origin.alt_m)
    elif current is not None:
        cn, ce = current.center_n, current.center_e
    else:
        cn, ce = est.pn - radius, est.pe  # the vehicle is on the circle (PX4: centre r south)
    alt = p[6]
    d = origin.alt_m - alt if finite(alt) else (current.d if current else est.pd)
    task = OrbitTask(
        cn,
        ce,
        d,
        radius,
        direction * speed,
        yaw_b,
        initial_yaw=current.initial_yaw if current else c.sim.yaw_est,
        failed=not RADIUS_MIN_M <= radius <= c.params["MC_ORBIT_RAD_MAX"],
    )
    if task.failed:
        c.status(cmdr.WARNING, "Orbit radius limit exceeded")
    return c.start_orbit(task)
