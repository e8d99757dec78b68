"""The offboard setpoint interfaces the runner tracks with: one small class each.

The tracking loop (``MissionRunner._track``) computes the law, the course and the speed
reference and hands them over as a :class:`TrackState`; an interface's ``step`` turns that into
the setpoint to send (and log). A third interface (position, acceleration, a mission baseline)
is one more class with ``lead_s``, ``hold`` and ``step``, and a case in :func:`interface_for`.

* :class:`VelocityInterface` — NED velocity along the commanded course, altitude by down
  velocity; PX4's own velocity loop (on its estimate) does the rest.
* :class:`AttitudeInterface` — the paper's: roll = the law's ``Delta``, yaw along the course,
  pitch for speed and thrust for altitude, those loops closed here (:class:`AttitudeLoops`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from .gpswatch import AirModel, G, GpsWatch
from .guidance import GuidanceOutput
from .scenario import ControlMode


@dataclass(frozen=True)
class TrackState:
    """One control period's inputs: the vehicle's telemetry, what to fly on (``watch``: the
    reported position while trusted, else dead reckoning), the law's output, the commanded
    course (rad) and speed reference (m/s, its rate ``a_ref`` m/s^2), the altitude error (m,
    0 when stale), whether the GPS-loss policy holds the vehicle still, and the period (s)."""

    tel: Any
    watch: GpsWatch
    law: GuidanceOutput
    chi_cmd: float
    v_cmd: float
    a_ref: float
    alt_err: float
    hover: bool
    dt: float


@dataclass(frozen=True)
class VelocitySetpoint:
    vn: float
    ve: float
    vd: float
    yaw_deg: float

    def log(self) -> dict[str, float]:
        return {"sp_vn": self.vn, "sp_ve": self.ve, "sp_vd": self.vd, "sp_yaw": self.yaw_deg}

    async def send(self, drone: Any) -> None:
        await drone.set_velocity_ned(self.vn, self.ve, self.vd, self.yaw_deg)


@dataclass(frozen=True)
class AttitudeSetpoint:
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust: float

    def log(self) -> dict[str, float]:
        return {"sp_roll": self.roll_deg, "sp_pitch": self.pitch_deg, "sp_yaw": self.yaw_deg,
                "sp_thrust": self.thrust}  # fmt: skip

    async def send(self, drone: Any) -> None:
        await drone.set_attitude(self.roll_deg, self.pitch_deg, self.yaw_deg, self.thrust)


class Setpoint(Protocol):
    def log(self) -> dict[str, float]: ...

    async def send(self, drone: Any) -> None: ...


class SetpointInterface(Protocol):
    lead_s: float  # the vehicle's course-response time constant under this interface

    def hold(self, yaw_deg: float) -> Setpoint:
        """Hover facing ``yaw_deg`` (streamed before and while offboard starts)."""
        ...

    def step(self, s: TrackState) -> Setpoint:
        """The setpoint for this control period."""
        ...


class VelocityInterface:
    lead_s = 0.55  # PX4's velocity loop: 1 / MPC_XY_VEL_P_ACC

    def hold(self, yaw_deg: float) -> VelocitySetpoint:
        return VelocitySetpoint(0.0, 0.0, 0.0, yaw_deg)

    def step(self, s: TrackState) -> VelocitySetpoint:
        vn, ve = s.v_cmd * math.cos(s.chi_cmd), s.v_cmd * math.sin(s.chi_cmd)
        w = s.watch
        if w.lost and w.frozen:  # PX4 flies its (misled) estimate: offset by its error
            vn, ve = vn + s.tel.vn - w.vn, ve + s.tel.ve - w.ve
        vd = max(-1.0, min(1.0, -s.alt_err))
        return VelocitySetpoint(vn, ve, vd, math.degrees(s.chi_cmd))


@dataclass
class AttitudeLoops:
    """The loops the attitude interface closes on the runner: speed by pitch, height by
    thrust (PI-D, plain floats)."""

    hover_thrust: float
    kp_v: float = 2.0
    ki_v: float = 1.0
    kp_z: float = 1.5
    kd_z: float = 1.8
    ki_z: float = 0.4
    i_v: float = 0.0
    i_z: float = 0.0

    def pitch(self, v_ref: float, a_ref: float, v_fwd: float, dt: float, limit: float) -> float:
        """Pitch (rad, nose down negative) for forward speed ``v_ref`` with feed-forward
        acceleration ``a_ref`` and the rotor drag at ``v_ref``; the integrator holds the rest
        of the drag (it may reach the whole tilt limit, and stops while the pitch is saturated
        the way it would push: no wind-up)."""
        err = v_ref - v_fwd
        acc_max = G * math.tan(limit)
        ff = a_ref + AirModel.drag_per_s * v_ref
        i_v = self.i_v + err * dt
        acc = ff + self.kp_v * err + self.ki_v * i_v
        if abs(acc) <= acc_max or (acc > 0) != (err > 0):
            self.i_v = max(-acc_max / self.ki_v, min(acc_max / self.ki_v, i_v))
        acc = ff + self.kp_v * err + self.ki_v * self.i_v
        return -max(-limit, min(limit, math.atan2(acc, G)))

    def thrust(self, alt_err: float, climb: float, roll: float, pitch: float, dt: float) -> float:
        self.i_z = max(-2.0, min(2.0, self.i_z + alt_err * dt))
        acc = self.kp_z * alt_err - self.kd_z * climb + self.ki_z * self.i_z
        tilt = max(0.5, math.cos(roll) * math.cos(pitch))
        return max(0.05, min(1.0, self.hover_thrust * (1.0 + acc / G) / tilt))


class AttitudeInterface:
    lead_s = 0.25  # the yaw/attitude loop

    def __init__(self, hover_thrust: float, tilt_max_rad: float) -> None:
        self.loops = AttitudeLoops(hover_thrust)
        self.tilt_max_rad = tilt_max_rad
        self.i_lat = 0.0  # hovering: integral of the lateral velocity
        self.hover_roll = 0.0  # hovering: the roll that last held the vehicle against the wind

    def hold(self, yaw_deg: float) -> AttitudeSetpoint:
        return AttitudeSetpoint(0.0, 0.0, yaw_deg, self.loops.hover_thrust)

    def step(self, s: TrackState) -> AttitudeSetpoint:
        w, loops, lim = s.watch, self.loops, self.tilt_max_rad
        heading = math.radians(s.tel.yaw_deg)
        v_fwd = w.vn * math.cos(heading) + w.ve * math.sin(heading) if w.fresh else s.v_cmd
        roll = 0.0 if s.hover else s.law.tilt_rad
        if s.hover and w.fresh:
            # Hold still sideways too (a crosswind would carry a level vehicle away): the
            # pitch loop's PI on the lateral velocity, rolled into.
            v_lat = -w.vn * math.sin(heading) + w.ve * math.cos(heading)
            self.i_lat = max(-3.0, min(3.0, self.i_lat + v_lat * s.dt))
            a_lat = -(loops.kp_v * v_lat + loops.ki_v * self.i_lat)
            roll = self.hover_roll = max(-lim, min(lim, math.atan2(a_lat, G)))
        elif s.hover:  # no velocity any more: keep the roll that held it against the wind
            roll = self.hover_roll
        pitch = loops.pitch(s.v_cmd, s.a_ref, v_fwd, s.dt, lim)
        climb = -s.tel.vd if w.fresh else 0.0
        thrust = loops.thrust(s.alt_err, climb, roll, pitch, s.dt)
        return AttitudeSetpoint(
            math.degrees(roll), math.degrees(pitch), math.degrees(s.chi_cmd), thrust
        )


def interface_for(
    control: ControlMode, hover_thrust: float, tilt_max_rad: float
) -> SetpointInterface:
    if control == ControlMode.ATTITUDE:
        return AttitudeInterface(hover_thrust, tilt_max_rad)
    return VelocityInterface()
