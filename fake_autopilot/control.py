"""PX4-like multicopter control cascade in plain Python floats.

Structure (as PX4 ``mc_pos_control`` → ``mc_att_control`` → ``mc_rate_control``
→ mixer)::

    TrajectorySetpoint ─► PositionController (50 Hz)
        position P ─► velocity PID ─► acceleration ─► thrust vector ─► attitude
    AttitudeSetpoint ──► AttitudeController (physics rate)
        quaternion error with reduced yaw weight ─► body-rate setpoint
    RateSetpoint ──────► RateController (physics rate)
        PID (D on measurement) ─► normalized torque ─► QuadXMixer ─► 4 motor commands

Frames: NED world, FRD body, quaternion rotates body → NED.  Normalized
thrust: ``thrust · 4 · T_motor_max`` newtons.  Torques are normalized as in
:mod:`fake_autopilot.mixer` (1 = full differential on one axis).

Differences to PX4 worth knowing (all documented where implemented):

* there is no separate trajectory generator (PX4 flight tasks).  Instead the
  position controller shapes every :class:`TrajectorySetpoint` through a
  kinematic reference (speed limits, acceleration limits ``acc_hor_max`` /
  ``acc_up_max`` / ``acc_down_max``, square-root braking) that feeds PX4's
  position/velocity core with position, velocity and acceleration
  feed-forward.  Smooth setpoints pass through; a jump becomes an
  acceleration-limited manoeuvre without overshoot.  A yaw setpoint is shaped
  likewise (``yaw_rate_auto_max``, ``yaw_acc_auto_max``);
* the hover thrust is a limit (``MPC_THR_HOVER``) and not estimated online; the
  vertical velocity integrator absorbs a mismatch;
* take-off uses PX4's take-off ramp (``MPC_TKO_RAMP_T``): see
  :class:`ControlCascade`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import acos, asin, hypot
from typing import Any

from fake_autopilot.floats import isfinite
from fake_autopilot.mixer import QuadXMixer
from fake_autopilot.rotation import euler_to_quat, quat_to_euler, quat_yaw, wrap_pi
from fake_autopilot.state import VehicleState
from fake_autopilot.vehicle import GRAVITY_M_S2, QuadParams

NAN = math.nan
_G = GRAVITY_M_S2


NAN3 = (NAN, NAN, NAN)  # an axis triple with no axis controlled


# ============================================================== configuration
@dataclass(slots=True)
class ControlLimits:
    """Run-time limits (PX4 parameter names in the field docs)."""

    xy_vel_max: float = 12.0
    """MPC_XY_VEL_MAX: horizontal speed limit, m/s."""
    z_vel_max_up: float = 3.0
    """MPC_Z_VEL_MAX_UP: climb-rate limit, m/s."""
    z_vel_max_dn: float = 1.5
    """MPC_Z_VEL_MAX_DN: descent-rate limit, m/s."""
    tilt_max_rad: float = math.radians(45.0)
    """MPC_TILTMAX_AIR: tilt limit of the attitude setpoint, rad."""
    acc_hor_max: float = 5.0
    """MPC_ACC_HOR_MAX: horizontal acceleration limit (velocity-setpoint slew), m/s²."""
    acc_up_max: float = 4.0
    """MPC_ACC_UP_MAX: upward acceleration limit, m/s²."""
    acc_down_max: float = 3.0
    """MPC_ACC_DOWN_MAX: downward acceleration limit, m/s²."""
    xy_err_max: float = 2.0
    """MPC_XY_ERR_MAX: how far the shaped reference may lead the vehicle, m."""
    z_err_max: float = 1.0
    """Same for the vertical axis, m."""
    hover_thrust: float = 0.5
    """MPC_THR_HOVER: normalized collective that hovers (use :meth:`for_vehicle`)."""
    thrust_min: float = 0.12
    """MPC_THR_MIN: minimum collective in position control."""
    thrust_max: float = 1.0
    """MPC_THR_MAX: maximum collective in position control."""
    thrust_xy_margin: float = 0.3
    """MPC_THR_XY_MARG: horizontal thrust kept when vertical thrust saturates."""
    roll_rate_max: float = math.radians(220.0)
    """MC_ROLLRATE_MAX, rad/s."""
    pitch_rate_max: float = math.radians(220.0)
    """MC_PITCHRATE_MAX, rad/s."""
    yaw_rate_max: float = math.radians(200.0)
    """MC_YAWRATE_MAX, rad/s."""
    yaw_rate_auto_max: float = math.radians(45.0)
    """MPC_YAWRAUTO_MAX: rate limit of the shaped trajectory yaw setpoint, rad/s."""
    yaw_acc_auto_max: float = math.radians(60.0)
    """MPC_YAWRAUTO_ACC: yaw acceleration limit of the shaped yaw setpoint, rad/s²."""
    takeoff_speed: float = 1.5
    """MPC_TKO_SPEED: climb rate at the end of the take-off ramp, m/s."""
    takeoff_ramp_s: float = 3.0
    """MPC_TKO_RAMP_T: duration of the take-off thrust ramp, s."""

    @classmethod
    def for_vehicle(cls, params: QuadParams, **overrides: float) -> ControlLimits:
        """Limits with the vehicle's hover thrust and a reachable speed limit.

        ``xy_vel_max`` is lowered (never raised) to 90 % of the level speed the
        vehicle can reach at the tilt limit.
        """
        lim = cls(**overrides)
        lim.hover_thrust = params.hover_thrust_fraction
        if "xy_vel_max" not in overrides:
            reach = 0.9 * params.level_speed_at_tilt(lim.tilt_max_rad)
            lim.xy_vel_max = min(lim.xy_vel_max, reach)
        return lim


@dataclass(slots=True)
class ControlGains:
    """Controller gains (PX4 parameter names), tuned for the default QuadParams.

    PX4 defaults are kept for the position P gains, the vertical velocity loop
    and the attitude P gains.  Tuned for this vehicle:

    * horizontal velocity loop (P 2.5, I 1.5, D 0.3 instead of 1.8/0.4/0.2):
      this airframe's drag (≈5 m/s² at 12 m/s) must be learned quickly by the
      integrator, otherwise it lags the reference by metres on long legs and
      overshoots when braking;
    * rate loops: this airframe's torque normalization (roll demand 1 =
      2.35 N·m → 81 rad/s² about x) with a 50 ms motor lag gives a ~14 rad/s
      roll-rate crossover at P 0.3; yaw (demand 1 = 0.24 N·m → 4.4 rad/s²)
      needs P 2.5;
    * the yaw-rate integrator is kept small (0.2) because nothing but
      asymmetry needs it and a large one winds up during the torque-limited
      yaw manoeuvres.
    """

    xy_p: float = 0.95
    """MPC_XY_P: position → velocity, 1/s."""
    z_p: float = 1.0
    """MPC_Z_P: position → velocity, 1/s."""
    xy_vel_p: float = 2.5
    """MPC_XY_VEL_P_ACC: velocity error → acceleration, 1/s."""
    xy_vel_i: float = 1.5
    """MPC_XY_VEL_I_ACC, 1/s²."""
    xy_vel_d: float = 0.3
    """MPC_XY_VEL_D_ACC (on measured acceleration)."""
    z_vel_p: float = 4.0
    """MPC_Z_VEL_P_ACC, 1/s."""
    z_vel_i: float = 2.0
    """MPC_Z_VEL_I_ACC, 1/s²."""
    z_vel_d: float = 0.0
    """MPC_Z_VEL_D_ACC."""
    traj_xy_vel_p: float = 2.5
    """Velocity gain of the horizontal reference shaping (its second pole), 1/s."""
    traj_z_vel_p: float = 4.0
    """Velocity gain of the vertical reference shaping, 1/s."""
    vel_d_lp_hz: float = 5.0
    """MPC_VELD_LP: low-pass on the velocity derivative, Hz."""
    roll_p: float = 6.5
    """MC_ROLL_P, 1/s."""
    pitch_p: float = 6.5
    """MC_PITCH_P, 1/s."""
    yaw_p: float = 2.8
    """MC_YAW_P, 1/s."""
    yaw_weight: float = 0.4
    """MC_YAW_WEIGHT: yaw priority in the reduced-attitude control."""
    roll_rate_p: float = 0.3
    """MC_ROLLRATE_P (× MC_ROLLRATE_K), normalized torque per rad/s."""
    roll_rate_i: float = 0.2
    """MC_ROLLRATE_I."""
    roll_rate_d: float = 0.003
    """MC_ROLLRATE_D (on measured angular acceleration)."""
    roll_rate_ff: float = 0.0
    """MC_ROLLRATE_FF."""
    pitch_rate_p: float = 0.3
    """MC_PITCHRATE_P."""
    pitch_rate_i: float = 0.2
    """MC_PITCHRATE_I."""
    pitch_rate_d: float = 0.003
    """MC_PITCHRATE_D."""
    pitch_rate_ff: float = 0.0
    """MC_PITCHRATE_FF."""
    yaw_rate_p: float = 2.5
    """MC_YAWRATE_P."""
    yaw_rate_i: float = 0.2
    """MC_YAWRATE_I."""
    yaw_rate_d: float = 0.0
    """MC_YAWRATE_D."""
    yaw_rate_ff: float = 0.0
    """MC_YAWRATE_FF."""
    rate_int_lim_rp: float = 0.3
    """MC_RR_INT_LIM / MC_PR_INT_LIM: roll/pitch rate integrator limit."""
    rate_int_lim_yaw: float = 0.3
    """MC_YR_INT_LIM: yaw rate integrator limit."""
    dterm_cutoff_hz: float = 30.0
    """MC_DTERM_CUTOFF: low-pass on the rate derivative, Hz."""


# ============================================================ data interfaces
class Estimate(VehicleState):
    """What the controller sees (estimator output, not truth): a ``VehicleState``.

    The cascade reads any ``VehicleState`` (e.g. the truth, a ``RigidBodyState``, for
    perfect-state control); its annotations say so, as the compiled build enforces them.
    No fields of its own, so no ``@dataclass``: it keeps ``VehicleState``'s compiled
    constructor (and its dataclass ``__eq__`` and ``__repr__``).
    """

    @classmethod
    def from_state(cls, s: Any) -> Estimate:
        """Copy the matching fields of any state-like object (e.g. ``RigidBodyState``)."""
        return cls(s.pn, s.pe, s.pd, s.vn, s.ve, s.vd, s.qw, s.qx, s.qy, s.qz, s.p, s.q, s.r)

    @property
    def yaw(self) -> float:
        """Heading, rad."""
        return quat_yaw(self.qw, self.qx, self.qy, self.qz)


@dataclass(slots=True)
class TrajectorySetpoint:
    """PX4 ``trajectory_setpoint``: NaN means "not controlled" per axis.

    Position and velocity on an axis → velocity is feed-forward; velocity only →
    velocity control; acceleration is always a feed-forward (acceleration only →
    direct acceleration control).  ``yaw`` NaN holds the current heading (or
    integrates ``yaw_rate`` if that is finite).
    """

    position: tuple[float, float, float] = NAN3
    velocity: tuple[float, float, float] = NAN3
    acceleration: tuple[float, float, float] = NAN3
    yaw: float = NAN
    yaw_rate: float = NAN

    def __init__(
        self,
        position: tuple[float, float, float] = NAN3,
        velocity: tuple[float, float, float] = NAN3,
        acceleration: tuple[float, float, float] = NAN3,
        yaw: float = NAN,
        yaw_rate: float = NAN,
    ) -> None:
        # Written out (as in state.VehicleState): a C constructor when compiled.
        self.position, self.velocity, self.acceleration = position, velocity, acceleration
        self.yaw, self.yaw_rate = yaw, yaw_rate

    @classmethod
    def hold(cls, n: float, e: float, d: float, yaw: float = NAN) -> TrajectorySetpoint:
        """Position hold at (n, e, d)."""
        return cls(position=(n, e, d), yaw=yaw)


@dataclass(slots=True)
class AttitudeSetpoint:
    """Attitude (body → NED quaternion) and collective thrust (0..1)."""

    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    thrust: float = 0.0
    yaw_rate: float = NAN
    """Optional yaw-rate feed-forward about world down, rad/s."""

    def __init__(
        self,
        qw: float = 1.0,
        qx: float = 0.0,
        qy: float = 0.0,
        qz: float = 0.0,
        thrust: float = 0.0,
        yaw_rate: float = NAN,
    ) -> None:
        # Written out (as in state.VehicleState): a C constructor when compiled.
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.thrust, self.yaw_rate = thrust, yaw_rate

    @classmethod
    def from_euler(
        cls, roll: float, pitch: float, yaw: float, thrust: float, yaw_rate: float = NAN
    ) -> AttitudeSetpoint:
        """Build from ZYX Euler angles (rad)."""
        qw, qx, qy, qz = euler_to_quat(roll, pitch, yaw)
        return cls(qw, qx, qy, qz, thrust, yaw_rate)

    @property
    def tilt_rad(self) -> float:
        """Tilt of the body z axis from world down, rad."""
        c = 1.0 - 2.0 * (self.qx * self.qx + self.qy * self.qy)
        return acos(min(1.0, max(-1.0, c)))

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw), rad (for logging)."""
        return quat_to_euler(self.qw, self.qx, self.qy, self.qz)


@dataclass(slots=True)
class RateSetpoint:
    """Body rates (FRD, rad/s) and collective thrust (0..1)."""

    p: float = 0.0
    q: float = 0.0
    r: float = 0.0
    thrust: float = 0.0

    def __init__(self, p: float = 0.0, q: float = 0.0, r: float = 0.0, thrust: float = 0.0) -> None:
        # Written out (as in state.VehicleState): a C constructor when compiled.
        self.p, self.q, self.r, self.thrust = p, q, r, thrust


# ================================================================ quaternions
def _dcm_to_quat(
    r11: float,
    r12: float,
    r13: float,
    r21: float,
    r22: float,
    r23: float,
    r31: float,
    r32: float,
    r33: float,
) -> tuple[float, float, float, float]:
    """Rotation matrix → unit quaternion with qw ≥ 0 (Shepperd's method)."""
    tr = r11 + r22 + r33
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        qw, qx, qy, qz = 0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s
    elif r11 > r22 and r11 > r33:
        s = math.sqrt(1.0 + r11 - r22 - r33) * 2.0
        qw, qx, qy, qz = (r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s
    elif r22 > r33:
        s = math.sqrt(1.0 + r22 - r11 - r33) * 2.0
        qw, qx, qy, qz = (r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s
    else:
        s = math.sqrt(1.0 + r33 - r11 - r22) * 2.0
        qw, qx, qy, qz = (r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    return qw, qx, qy, qz


def bodyz_to_quat(zx: float, zy: float, zz: float, yaw: float) -> tuple[float, float, float, float]:
    """PX4 ``ControlMath::bodyzToAttitude``: desired body z axis (NED) + yaw → quaternion."""
    n2 = zx * zx + zy * zy + zz * zz
    if n2 < 1e-12:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        inv = 1.0 / math.sqrt(n2)
        zx, zy, zz = zx * inv, zy * inv, zz * inv
    # y_C = desired yaw direction rotated by 90°; body_x = y_C × body_z
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    bx = ycy * zz
    by = -ycx * zz
    bz = ycx * zy - ycy * zx
    if zz < 0.0:  # keep the nose to the front while inverted
        bx, by, bz = -bx, -by, -bz
    if abs(zz) < 1e-6:
        bx, by, bz = 0.0, 0.0, 1.0
    inv = 1.0 / math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx * inv, by * inv, bz * inv
    # body_y = body_z × body_x
    yx = zy * bz - zz * by
    yy = zz * bx - zx * bz
    yz = zx * by - zy * bx
    return _dcm_to_quat(bx, yx, zx, by, yy, zy, bz, yz, zz)


# ====================================================== position controller
class PositionController:
    """PX4 ``PositionControl``: position P → velocity PID → thrust vector → attitude.

    Call at ~50 Hz.  Two stages:

    1. *Reference shaping* (stands in for PX4's trajectory generator): a
       kinematic reference chases the setpoint with the speed limits and the
       acceleration limits (``acc_hor_max``, ``acc_up_max``, ``acc_down_max``),
       braking along a square-root law, and provides position, velocity
       feed-forward and acceleration feed-forward.  Smooth setpoints (e.g. a
       trajectory whose acceleration is within the limits) pass through
       unchanged; jumps become acceleration-limited manoeuvres.  The reference is
       kept within ``xy_err_max`` / ``z_err_max`` of the vehicle (PX4
       ``MPC_XY_ERR_MAX``).  The limits shape the *reference*; disturbance
       rejection keeps the full authority up to ``tilt_max_rad``.
    2. *PX4 core*: NaN-per-axis setpoint semantics, position P with velocity
       limits (position term has priority, ``constrainXY``), velocity PID with D on
       the measured acceleration, acceleration → thrust vector with the tilt
       limit and hover-thrust feed-forward, vertical thrust priority with a
       horizontal margin, vertical clamp and horizontal tracking anti-windup,
       thrust vector + yaw → attitude.
    """

    def __init__(self, limits: ControlLimits, gains: ControlGains) -> None:
        self.limits = limits
        self.gains = gains
        self.z_vel_up_override = NAN
        """When finite, replaces ``z_vel_max_up`` (used by the take-off ramp; may be < 0)."""
        self.reset()

    def reset(self) -> None:
        """Clear integrators, filters, the reference and the held yaw."""
        self.int_n = self.int_e = self.int_d = 0.0
        self._vdot_n = self._vdot_e = self._vdot_d = 0.0
        self._prev_v: tuple[float, float, float] | None = None
        self._yaw_sp = NAN
        self._yaw_rate_ref = 0.0
        self._reset_reference()
        self.vel_sp: tuple[float, float, float] = (NAN, NAN, NAN)
        """Last velocity setpoint of the core (for logging)."""
        self.acc_sp: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """Last acceleration setpoint (for logging)."""
        self.thrust_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """Last normalized thrust vector in NED (for logging)."""
        self.tilt_sp_rad = 0.0
        """Tilt of the last attitude setpoint."""
        self.yaw_sp = NAN
        """Last yaw setpoint (after the slew)."""

    def _reset_reference(self) -> None:
        self._rxy = False  # horizontal reference active
        self._rxy_pos = False  # ... and it tracks a position
        self._rn = self._re = self._rvn = self._rve = 0.0
        self._rz = False
        self._rz_pos = False
        self._rd = self._rvd = 0.0
        self.reference: tuple[tuple[float, float, float], ...] = ((NAN,) * 3,) * 3
        """Last (position, velocity, acceleration) reference given to the core."""

    def _shape(
        self, dt: float, est: VehicleState, sp: TrajectorySetpoint, up_max: float
    ) -> tuple[float, float, float, float, float, float, float, float, float]:
        """Reference shaping; returns (pos, vel_ff, acc_ff) per axis, NaN = not controlled.

        Per axis group (horizontal as a vector, vertical) the reference is a
        double integrator driven by ``a = k_v·(v_des − v_ref) + dv_des/dt`` with
        ``v_des = v_ff + P(p_sp − p_ref)``, saturated to the velocity and
        acceleration limits, where ``P`` is linear (gain ``xy_p`` / ``z_p``) near
        the target and the square-root braking curve ``√(2·a·(|e| − a/2P²))``
        beyond.  In the linear region this has real poles at ``xy_p`` and
        ``traj_xy_vel_p`` (resp. ``z_p``, ``traj_z_vel_p``): the ideal response of
        PX4's default P/P cascade, without overshoot.
        """
        lim = self.limits
        g = self.gains
        psn, pse, psd = sp.position
        vsn, vse, vsd = sp.velocity
        nan = NAN

        # ---------------- horizontal (as a vector)
        pos_xy = isfinite(psn) and isfinite(pse)
        vel_xy = isfinite(vsn) and isfinite(vse)
        if pos_xy or vel_xy:
            if not self._rxy or self._rxy_pos != pos_xy:
                self._rxy, self._rxy_pos = True, pos_xy
                self._rn, self._re, self._rvn, self._rve = est.pn, est.pe, est.vn, est.ve
            rvn, rve = self._rvn, self._rve
            wn = vsn if vel_xy else 0.0
            we = vse if vel_xy else 0.0
            fn = fe = 0.0  # dv_des/dt
            amax = lim.acc_hor_max
            kp = g.xy_p
            if pos_xy:
                en, ee = psn - self._rn, pse - self._re
                eh = hypot(en, ee)
                lin = amax / (kp * kp) if kp > 0.0 and amax > 0.0 else math.inf
                if eh <= lin:
                    wn += kp * en
                    we += kp * ee
                    fn, fe = kp * (wn - kp * en - rvn), kp * (we - kp * ee - rve)
                else:
                    v = math.sqrt(2.0 * amax * (eh - 0.5 * lin))
                    un, ue = en / eh, ee / eh
                    wn += v * un
                    we += v * ue
                    rate = (amax / v) * (un * (wn - v * un - rvn) + ue * (we - v * ue - rve))
                    fn, fe = rate * un, rate * ue
            wh = hypot(wn, we)
            vmax = lim.xy_vel_max
            if wh > vmax:
                wn *= vmax / wh
                we *= vmax / wh
                fn = fe = 0.0
            kv = g.traj_xy_vel_p
            an = kv * (wn - rvn) + fn
            ae = kv * (we - rve) + fe
            am = hypot(an, ae)
            if am > amax:
                an *= amax / am
                ae *= amax / am
            # output the reference at this instant, then integrate it over dt
            rpn, rpe = (self._rn, self._re) if pos_xy else (nan, nan)
            self._rvn = rvn + an * dt
            self._rve = rve + ae * dt
            if pos_xy:
                self._rn += self._rvn * dt
                self._re += self._rve * dt
                # never run away from the vehicle (PX4 MPC_XY_ERR_MAX)
                xn, xe = self._rn - est.pn, self._re - est.pe
                xh = hypot(xn, xe)
                emax = lim.xy_err_max
                if xh > emax > 0.0:
                    self._rn = est.pn + xn * emax / xh
                    self._re = est.pe + xe * emax / xh
        else:
            self._rxy = False
            rpn = rpe = rvn = rve = an = ae = nan

        # ---------------- vertical
        pos_z = isfinite(psd)
        vel_z = isfinite(vsd)
        if pos_z or vel_z:
            if not self._rz or self._rz_pos != pos_z:
                self._rz, self._rz_pos = True, pos_z
                self._rd, self._rvd = est.pd, est.vd
            rvd = self._rvd
            w = vsd if vel_z else 0.0
            f = 0.0
            kp = g.z_p
            if pos_z:
                ez = psd - self._rd
                amax = lim.acc_up_max if ez > 0.0 else lim.acc_down_max
                lin = amax / (kp * kp) if kp > 0.0 and amax > 0.0 else math.inf
                if abs(ez) <= lin:
                    f = kp * (w - rvd)
                    w += kp * ez
                else:
                    v = math.sqrt(2.0 * amax * (abs(ez) - 0.5 * lin))
                    f = (amax / v) * (w - rvd)
                    w += math.copysign(v, ez)
            up = up_max if up_max > 0.0 else 0.0
            if w > lim.z_vel_max_dn:
                w = lim.z_vel_max_dn
                f = 0.0
            elif w < -up:
                w = -up
                f = 0.0
            ad = g.traj_z_vel_p * (w - rvd) + f
            if ad > lim.acc_down_max:
                ad = lim.acc_down_max
            elif ad < -lim.acc_up_max:
                ad = -lim.acc_up_max
            rpd = self._rd if pos_z else nan
            self._rvd = rvd + ad * dt
            if pos_z:
                self._rd += self._rvd * dt
                xd = self._rd - est.pd
                emax = lim.z_err_max
                if abs(xd) > emax > 0.0:
                    self._rd = est.pd + math.copysign(emax, xd)
        else:
            self._rz = False
            rpd = rvd = ad = nan

        # user acceleration feed-forward has priority over the shaped one
        asn, ase, asd = sp.acceleration
        if isfinite(asn):
            an = asn
        if isfinite(ase):
            ae = ase
        if isfinite(asd):
            ad = asd
        self.reference = ((rpn, rpe, rpd), (rvn, rve, rvd), (an, ae, ad))
        return rpn, rpe, rpd, rvn, rve, rvd, an, ae, ad

    def update(self, dt: float, est: VehicleState, sp: TrajectorySetpoint) -> AttitudeSetpoint:
        """Run one position/velocity step and return the attitude + thrust setpoint."""
        lim = self.limits
        g = self.gains
        vn, ve, vd = est.vn, est.ve, est.vd
        up = self.z_vel_up_override
        if not isfinite(up):
            up = lim.z_vel_max_up
        psn, pse, psd, vsn, vse, vsd, asn, ase, asd = self._shape(dt, est, sp, up)

        # ---- velocity derivative for the D term (on measurement, low-passed)
        prev = self._prev_v
        if prev is not None and dt > 0.0:
            a = dt / (dt + 1.0 / (2.0 * math.pi * g.vel_d_lp_hz))
            self._vdot_n += ((vn - prev[0]) / dt - self._vdot_n) * a
            self._vdot_e += ((ve - prev[1]) / dt - self._vdot_e) * a
            self._vdot_d += ((vd - prev[2]) / dt - self._vdot_d) * a
        self._prev_v = (vn, ve, vd)

        # ---- position P + velocity feed-forward, velocity limits (PX4 _positionControl)
        pos_n = isfinite(psn)
        pos_e = isfinite(pse)
        vpn = g.xy_p * (psn - est.pn) if pos_n else 0.0
        vpe = g.xy_p * (pse - est.pe) if pos_e else 0.0
        ctrl_n = pos_n or isfinite(vsn)
        ctrl_e = pos_e or isfinite(vse)
        ffn = vsn if isfinite(vsn) else 0.0
        ffe = vse if isfinite(vse) else 0.0
        vspn, vspe = constrain_xy(vpn, vpe, ffn, ffe, lim.xy_vel_max)
        pos_d = isfinite(psd)
        ctrl_d = pos_d or isfinite(vsd)
        vspd = g.z_p * (psd - est.pd) if pos_d else 0.0
        if isfinite(vsd):
            vspd += vsd
        if vspd > lim.z_vel_max_dn:
            vspd = lim.z_vel_max_dn
        if vspd < -up:  # the upward limit wins (the take-off ramp may force a descent)
            vspd = -up

        # ---- velocity PID → acceleration setpoint
        if ctrl_n:
            errn = vspn - vn
            accn = g.xy_vel_p * errn + self.int_n - g.xy_vel_d * self._vdot_n
        else:
            errn = accn = 0.0
        if ctrl_e:
            erre = vspe - ve
            acce = g.xy_vel_p * erre + self.int_e - g.xy_vel_d * self._vdot_e
        else:
            erre = acce = 0.0
        if ctrl_d:
            errd = vspd - vd
            accd = g.z_vel_p * errd + self.int_d - g.z_vel_d * self._vdot_d
        else:
            errd = accd = 0.0
        if isfinite(asn):
            accn += asn
        if isfinite(ase):
            acce += ase
        if isfinite(asd):
            accd += asd
        self.vel_sp = (vspn if ctrl_n else NAN, vspe if ctrl_e else NAN, vspd if ctrl_d else NAN)
        self.acc_sp = (accn, acce, accd)

        # ---- acceleration → thrust vector (PX4 _accelerationControl)
        hover = lim.hover_thrust
        bx, by, bz = -accn, -acce, _G - accd
        nb = math.sqrt(bx * bx + by * by + bz * bz)
        if nb < 1e-9:
            bx, by, bz = 0.0, 0.0, 1.0
        else:
            bx, by, bz = bx / nb, by / nb, bz / nb
        tilt_max = lim.tilt_max_rad
        angle = acos(min(1.0, max(-1.0, bz)))
        if angle > tilt_max:
            rn = hypot(bx, by)
            if rn < 1e-9:
                bx, by, rn = 1.0, 0.0, 1.0
            st = math.sin(tilt_max) / rn
            bx, by, bz = bx * st, by * st, math.cos(tilt_max)
        thrust_ned_z = accd * (hover / _G) - hover
        collective = min(thrust_ned_z / bz, -lim.thrust_min) if bz > 1e-6 else -lim.thrust_min
        tn, te, td = bx * collective, by * collective, bz * collective

        # ---- vertical anti-windup, vertical priority with horizontal margin
        thr_max = lim.thrust_max
        if (td >= -lim.thrust_min and errd >= 0.0) or (td <= -thr_max and errd <= 0.0):
            errd = 0.0
        txy = hypot(tn, te)
        alloc = min(txy, lim.thrust_xy_margin)
        tz_max2 = thr_max * thr_max - alloc * alloc
        tz_max = math.sqrt(tz_max2) if tz_max2 > 0.0 else 0.0
        if td < -tz_max:
            td = -tz_max
        txy_max2 = thr_max * thr_max - td * td
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            k = txy_max / txy
            tn *= k
            te *= k
        self.thrust_ned = (tn, te, td)

        # ---- tracking anti-windup (horizontal) and integration
        kprod = _G / hover
        pn_, pe_ = tn * kprod, te * kprod
        if accn * accn + acce * acce > pn_ * pn_ + pe_ * pe_:
            arw = 2.0 / g.xy_vel_p if g.xy_vel_p > 0.0 else 0.0
            errn -= arw * (accn - pn_)
            erre -= arw * (acce - pe_)
        if ctrl_n:
            self.int_n += errn * g.xy_vel_i * dt
        if ctrl_e:
            self.int_e += erre * g.xy_vel_i * dt
        if ctrl_d:
            self.int_d = min(_G, max(-_G, self.int_d + errd * g.z_vel_i * dt))

        # ---- yaw setpoint: held / shaped towards sp.yaw / integrated from sp.yaw_rate
        ysp = self._yaw_sp
        if not isfinite(ysp):
            ysp = quat_yaw(est.qw, est.qx, est.qy, est.qz)
        rr = self._yaw_rate_ref
        if isfinite(sp.yaw):
            # rate- and acceleration-limited approach (PX4 MPC_YAWRAUTO_MAX / _ACC)
            err = wrap_pi(sp.yaw - ysp)
            racc = lim.yaw_acc_auto_max
            want = min(lim.yaw_rate_auto_max, math.sqrt(2.0 * racc * abs(err)))
            want = math.copysign(want, err)
            dr = want - rr
            if dr > racc * dt:
                dr = racc * dt
            elif dr < -racc * dt:
                dr = -racc * dt
            rr += dr
            step = rr * dt
            if abs(err) <= abs(step) or abs(err) < 1e-6:
                ysp, rr = sp.yaw, 0.0
            else:
                ysp = wrap_pi(ysp + step)
            yaw_ff = rr
        elif isfinite(sp.yaw_rate):
            rr = sp.yaw_rate
            ysp = wrap_pi(ysp + rr * dt)
            yaw_ff = rr
        else:
            rr = 0.0
            yaw_ff = NAN
        self._yaw_rate_ref = rr
        self._yaw_sp = ysp
        self.yaw_sp = ysp

        # ---- thrust vector → attitude (PX4 thrustToAttitude)
        qw, qx, qy, qz = bodyz_to_quat(-tn, -te, -td, ysp)
        thrust = math.sqrt(tn * tn + te * te + td * td)
        c = 1.0 - 2.0 * (qx * qx + qy * qy)
        self.tilt_sp_rad = acos(min(1.0, max(-1.0, c)))
        return AttitudeSetpoint(qw, qx, qy, qz, thrust, yaw_ff)


def constrain_xy(
    v0n: float, v0e: float, v1n: float, v1e: float, vmax: float
) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: limit ``v0 + v1`` to ``vmax``, ``v0`` has priority."""
    sn, se = v0n + v1n, v0e + v1e
    if hypot(sn, se) <= vmax:
        return sn, se
    n0 = hypot(v0n, v0e)
    if n0 >= vmax:
        return v0n / n0 * vmax, v0e / n0 * vmax
    if hypot(v1n - v0n, v1e - v0e) < 0.001:
        return v0n / n0 * vmax, v0e / n0 * vmax
    n1 = hypot(v1n, v1e)
    if n0 < 0.001:
        return v1n / n1 * vmax, v1e / n1 * vmax
    un, ue = v1n / n1, v1e / n1
    m = un * v0n + ue * v0e
    c = v0n * v0n + v0e * v0e - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return v0n + un * s, v0e + ue * s


# ====================================================== attitude controller
class AttitudeController:
    """PX4 ``AttitudeControl``: quaternion error, roll/pitch prioritised over yaw."""

    def __init__(self, limits: ControlLimits, gains: ControlGains) -> None:
        self.limits = limits
        self.gains = gains

    def update(self, est: VehicleState, att_sp: AttitudeSetpoint) -> tuple[float, float, float]:
        """Body-rate setpoint (p, q, r), rad/s, for the attitude setpoint."""
        g = self.gains
        lim = self.limits
        qw, qx, qy, qz = est.qw, est.qx, est.qy, est.qz
        dw, dx, dy, dz = att_sp.qw, att_sp.qx, att_sp.qy, att_sp.qz

        # body z axes (in NED) of the current and desired attitude
        ezx = 2.0 * (qw * qy + qx * qz)
        ezy = 2.0 * (qy * qz - qw * qx)
        ezz = qw * qw - qx * qx - qy * qy + qz * qz
        edx = 2.0 * (dw * dy + dx * dz)
        edy = 2.0 * (dy * dz - dw * dx)
        edz = dw * dw - dx * dx - dy * dy + dz * dz

        # shortest rotation e_z → e_z_d (PX4 Quatf(src, dst))
        cx = ezy * edz - ezz * edy
        cy = ezz * edx - ezx * edz
        cz = ezx * edy - ezy * edx
        dot = ezx * edx + ezy * edy + ezz * edz
        if cx * cx + cy * cy + cz * cz < 1e-10 and dot < 0.0:
            rw, rx, ry, rz = dw, dx, dy, dz  # opposite thrust axes: use the full setpoint
        else:
            rw = dot + 1.0
            inv = 1.0 / math.sqrt(rw * rw + cx * cx + cy * cy + cz * cz)
            rw, rx, ry, rz = rw * inv, cx * inv, cy * inv, cz * inv
            if abs(rx) > 1.0 - 1e-5 or abs(ry) > 1.0 - 1e-5:
                rw, rx, ry, rz = dw, dx, dy, dz
            else:
                # qd_red = q_red ⊗ q (world-frame reduced desired attitude)
                rw, rx, ry, rz = (
                    rw * qw - rx * qx - ry * qy - rz * qz,
                    rw * qx + rx * qw + ry * qz - rz * qy,
                    rw * qy - rx * qz + ry * qw + rz * qx,
                    rw * qz + rx * qy - ry * qx + rz * qw,
                )

        # q_mix = qd_red⁻¹ ⊗ qd (pure yaw rotation), canonical
        mw = rw * dw + rx * dx + ry * dy + rz * dz
        mz = rw * dz - rz * dw - rx * dy + ry * dx
        if mw < 0.0:
            mw, mz = -mw, -mz
        mw = min(1.0, max(-1.0, mw))
        mz = min(1.0, max(-1.0, mz))
        yw = min(1.0, max(0.0, g.yaw_weight))
        cw = math.cos(yw * acos(mw))
        sz = math.sin(yw * asin(mz))
        # qd = qd_red ⊗ (cw, 0, 0, sz)
        dw, dx, dy, dz = (
            rw * cw - rz * sz,
            rx * cw + ry * sz,
            ry * cw - rx * sz,
            rz * cw + rw * sz,
        )

        # qe = q⁻¹ ⊗ qd, attitude error = 2·sign(qe_w)·imag(qe)
        ew = qw * dw + qx * dx + qy * dy + qz * dz
        ex = qw * dx - qx * dw - qy * dz + qz * dy
        ey = qw * dy + qx * dz - qy * dw - qz * dx
        ez = qw * dz - qx * dy + qy * dx - qz * dw
        k = 2.0 if ew >= 0.0 else -2.0
        yaw_gain = g.yaw_p / yw if yw > 1e-4 else g.yaw_p
        p_sp = k * ex * g.roll_p
        q_sp = k * ey * g.pitch_p
        r_sp = k * ez * yaw_gain

        # yaw-rate feed-forward about world down, expressed in body
        yr = att_sp.yaw_rate
        if isfinite(yr):
            p_sp += 2.0 * (qx * qz - qw * qy) * yr
            q_sp += 2.0 * (qy * qz + qw * qx) * yr
            r_sp += (qw * qw - qx * qx - qy * qy + qz * qz) * yr

        rm = lim.roll_rate_max
        pm = lim.pitch_rate_max
        ym = lim.yaw_rate_max
        p_sp = rm if p_sp > rm else (-rm if p_sp < -rm else p_sp)
        q_sp = pm if q_sp > pm else (-pm if q_sp < -pm else q_sp)
        r_sp = ym if r_sp > ym else (-ym if r_sp < -ym else r_sp)
        return p_sp, q_sp, r_sp


# ========================================================== rate controller
class RateController:
    """PX4 ``RateControl``: PID + FF on body rates, D on the measured rate derivative.

    The integrator is frozen in the direction the mixer reports saturated
    (:attr:`sat_pos` / :attr:`sat_neg`, shared with the mixer by the cascade),
    uses PX4's I-term attenuation for large errors, is clamped to the integrator
    limits, and is reset while landed.
    """

    _I_FACTOR_RATE = math.radians(400.0)

    def __init__(self, gains: ControlGains) -> None:
        self.gains = gains
        self.sat_pos: list[bool] = [False, False, False]
        self.sat_neg: list[bool] = [False, False, False]
        self._dt = -1.0
        self._alpha = 1.0
        self.reset()

    def reset(self) -> None:
        """Zero integrators and the derivative filter."""
        self.int_p = self.int_q = self.int_r = 0.0
        self._prev: tuple[float, float, float] | None = None
        self._dp = self._dq = self._dr = 0.0

    def update(
        self, dt: float, est: VehicleState, rate_sp: RateSetpoint, landed: bool = False
    ) -> tuple[float, float, float]:
        """Normalized (roll, pitch, yaw) torque demand for the rate setpoint."""
        g = self.gains
        p, q, r = est.p, est.q, est.r
        if dt != self._dt:
            self._dt = dt
            self._alpha = dt / (dt + 1.0 / (2.0 * math.pi * g.dterm_cutoff_hz)) if dt > 0 else 1.0
        prev = self._prev
        if prev is not None and dt > 0.0:
            a = self._alpha
            inv = 1.0 / dt
            self._dp += ((p - prev[0]) * inv - self._dp) * a
            self._dq += ((q - prev[1]) * inv - self._dq) * a
            self._dr += ((r - prev[2]) * inv - self._dr) * a
        self._prev = (p, q, r)
        sp_p, sp_q, sp_r = rate_sp.p, rate_sp.q, rate_sp.r
        e_p = sp_p - p
        e_q = sp_q - q
        e_r = sp_r - r
        tx = g.roll_rate_p * e_p + self.int_p - g.roll_rate_d * self._dp + g.roll_rate_ff * sp_p
        ty = g.pitch_rate_p * e_q + self.int_q - g.pitch_rate_d * self._dq + g.pitch_rate_ff * sp_q
        tz = g.yaw_rate_p * e_r + self.int_r - g.yaw_rate_d * self._dr + g.yaw_rate_ff * sp_r
        if landed:
            self.int_p = self.int_q = self.int_r = 0.0
        else:
            self.int_p = self._integrate(0, self.int_p, e_p, g.roll_rate_i, g.rate_int_lim_rp, dt)
            self.int_q = self._integrate(1, self.int_q, e_q, g.pitch_rate_i, g.rate_int_lim_rp, dt)
            self.int_r = self._integrate(2, self.int_r, e_r, g.yaw_rate_i, g.rate_int_lim_yaw, dt)
        return tx, ty, tz

    def _integrate(self, i: int, acc: float, err: float, ki: float, lim: float, dt: float) -> float:
        if (self.sat_pos[i] and err > 0.0) or (self.sat_neg[i] and err < 0.0):
            err = 0.0  # do not integrate further into the mixer's saturation
        f = err / self._I_FACTOR_RATE
        f = 1.0 - f * f
        if f < 0.0:
            f = 0.0
        acc += f * ki * err * dt
        return lim if acc > lim else (-lim if acc < -lim else acc)


# ================================================================== cascade
class ControlCascade:
    """Multi-rate PX4-like cascade ending in the quad-X mixer.

    Call :meth:`update` every physics step (e.g. 250 Hz).  The position loop
    runs at :attr:`position_rate_hz` (50 Hz), attitude and rate loops every call.
    ``setpoint`` may be a :class:`TrajectorySetpoint` (full cascade), an
    :class:`AttitudeSetpoint` or a :class:`RateSetpoint` (the cascade is entered
    at that level).

    Ground handling with a :class:`TrajectorySetpoint` (pass the land detector's
    verdict as ``landed``):

    * landed and the setpoint does not ask to climb (position > 0.2 m above,
      upward velocity > 0.3 m/s or upward acceleration) → motors at idle,
      every integrator reset (PX4 "ready for take-off");
    * landed and a climb is requested → PX4's take-off ramp: the upward
      velocity limit ramps from ``−g / z_vel_p`` (zero thrust) to
      ``takeoff_speed`` over ``takeoff_ramp_s``, then normal flight;
    * in flight and ``landed`` becomes true → back to idle on the ground.

    With ``landed`` always False (the default) the cascade simply flies.
    Attitude and rate setpoints are passed through on the ground (the user owns
    the thrust).  While ``landed`` every integrator (velocity and rate) is held
    at zero.
    """

    position_rate_hz: float = 50.0

    def __init__(
        self,
        params: QuadParams,
        limits: ControlLimits | None = None,
        gains: ControlGains | None = None,
    ) -> None:
        self.params = params
        self._limits = limits if limits is not None else ControlLimits.for_vehicle(params)
        self.gains = gains if gains is not None else ControlGains()
        self.position = PositionController(self._limits, self.gains)
        self.attitude = AttitudeController(self._limits, self.gains)
        self.rate = RateController(self.gains)
        self.mixer = QuadXMixer(idle=params.idle_command)
        # the rate integrators see the mixer's saturation of the previous step
        self.rate.sat_pos = self.mixer.sat_pos
        self.rate.sat_neg = self.mixer.sat_neg
        self.reset()

    # ------------------------------------------------------------ settings
    @property
    def limits(self) -> ControlLimits:
        """Current limits (the same object the controllers use)."""
        return self._limits

    @limits.setter
    def limits(self, limits: ControlLimits) -> None:
        self.set_limits(limits)

    def set_limits(self, limits: ControlLimits) -> None:
        """Replace the limits at run time (takes effect on the next update)."""
        self._limits = limits
        self.position.limits = limits
        self.attitude.limits = limits

    # ------------------------------------------------------------- state
    def reset(self) -> None:
        """Reset every controller state (integrators, filters, held yaw, take-off)."""
        self.position.reset()
        self.position.z_vel_up_override = NAN
        self.rate.reset()
        self._pos_accum = 0.0
        self._mode = ""
        self._takeoff = "init"
        self._ramp_v = 0.0
        idle = self.mixer.idle
        self.last_attitude_setpoint = AttitudeSetpoint()
        """Attitude setpoint in use (from the position loop or the user)."""
        self.last_rate_setpoint = RateSetpoint()
        """Body-rate setpoint in use."""
        self.last_torque: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """Normalized (roll, pitch, yaw) torque demand of the last update."""
        self.last_motor_cmd: list[float] = [idle, idle, idle, idle]
        """Motor commands of the last update."""

    @property
    def mode(self) -> str:
        """Entry level of the last update: 'trajectory', 'attitude', 'rate' or 'idle'."""
        return self._mode

    @property
    def takeoff_state(self) -> str:
        """'ground', 'rampup' or 'flight' ('init' until the first trajectory update)."""
        return self._takeoff

    @property
    def tilt_sp_rad(self) -> float:
        """Tilt of the attitude setpoint in use, rad."""
        return self.last_attitude_setpoint.tilt_rad

    def idle(self) -> list[float]:
        """Armed on the ground: all motors at idle; controllers are reset."""
        self.position.reset()
        self.rate.reset()
        self._pos_accum = 0.0
        self._mode = "idle"
        i = self.mixer.idle
        self.last_rate_setpoint = RateSetpoint()
        self.last_torque = (0.0, 0.0, 0.0)
        self.last_motor_cmd = [i, i, i, i]
        return self.last_motor_cmd

    # ------------------------------------------------------------ update
    @staticmethod
    def _wants_takeoff(est: VehicleState, sp: TrajectorySetpoint) -> bool:
        z = sp.position[2]
        if isfinite(z) and z < est.pd - 0.2:
            return True
        vz = sp.velocity[2]
        if isfinite(vz) and vz < -0.3:
            return True
        az = sp.acceleration[2]
        return isfinite(az) and az < -0.5

    def update(
        self,
        dt: float,
        est: VehicleState,
        setpoint: TrajectorySetpoint | AttitudeSetpoint | RateSetpoint,
        landed: bool = False,
    ) -> list[float]:
        """One control step; returns the 4 motor commands (PX4 order)."""
        if isinstance(setpoint, TrajectorySetpoint):
            if self._takeoff == "init":
                self._takeoff = "ground" if landed else "flight"
            if landed:
                want = self._wants_takeoff(est, setpoint)
                if self._takeoff == "flight" and not want:
                    self._takeoff = "ground"
                if self._takeoff == "ground":
                    if not want:
                        return self.idle()
                    self._takeoff = "rampup"
                    zp = self.gains.z_vel_p
                    self._ramp_v = -_G / zp if zp > 0.0 else 0.0
                    self.position.reset()
                    self._pos_accum = math.inf  # run the position loop now
            if self._takeoff == "rampup":
                lim = self._limits
                v0 = -_G / self.gains.z_vel_p if self.gains.z_vel_p > 0.0 else 0.0
                ramp_t = lim.takeoff_ramp_s
                if ramp_t > 0.0:
                    self._ramp_v += (lim.takeoff_speed - v0) * dt / ramp_t
                else:
                    self._ramp_v = lim.takeoff_speed
                if self._ramp_v >= lim.takeoff_speed:
                    self._takeoff = "flight"
                    self.position.z_vel_up_override = NAN
                else:
                    self.position.z_vel_up_override = min(self._ramp_v, lim.z_vel_max_up)
            if self._mode != "trajectory":
                if self._mode in ("attitude", "rate"):
                    self.position.reset()
                self._pos_accum = math.inf
                self._mode = "trajectory"
            self._pos_accum += dt
            if self._pos_accum >= 1.0 / self.position_rate_hz - 1e-9:
                pdt = min(self._pos_accum, 1.0 / self.position_rate_hz)
                self.last_attitude_setpoint = self.position.update(pdt, est, setpoint)
                self._pos_accum = 0.0
                if landed:  # the ground reaction makes integration meaningless
                    pc = self.position
                    pc.int_n = pc.int_e = pc.int_d = 0.0
            att = self.last_attitude_setpoint
            p_sp, q_sp, r_sp = self.attitude.update(est, att)
            rsp = RateSetpoint(p_sp, q_sp, r_sp, att.thrust)
        elif isinstance(setpoint, AttitudeSetpoint):
            self._mode = "attitude"
            self.last_attitude_setpoint = setpoint
            p_sp, q_sp, r_sp = self.attitude.update(est, setpoint)
            rsp = RateSetpoint(p_sp, q_sp, r_sp, setpoint.thrust)
        elif isinstance(setpoint, RateSetpoint):
            self._mode = "rate"
            rsp = setpoint
        else:
            raise TypeError(f"unsupported setpoint type {type(setpoint).__name__}")
        self.last_rate_setpoint = rsp
        tx, ty, tz = self.rate.update(dt, est, rsp, landed)
        self.last_torque = (tx, ty, tz)
        cmd = self.mixer.mix(tx, ty, tz, rsp.thrust)
        self.last_motor_cmd = cmd
        return cmd
