"""Rigid-body 6-DOF quadrotor dynamics in plain Python floats.

Frames
    World: NED (north, east, down), origin at the home point, flat earth.
    Body: FRD (forward, right, down).  The attitude quaternion (qw, qx, qy, qz)
    rotates body vectors into NED: ``v_ned = q ⊗ v_body ⊗ q*``.

Model (per :meth:`QuadrotorDynamics.step`)
    * Motors: normalized command ``u ∈ [0, 1]`` → commanded speed
      ``ω_cmd = ω_max·√u`` (so steady thrust ``k_thrust·ω² = T_max·u`` is *linear*
      in the command), raised to the idle speed ``ω_min`` for any ``u > 0``; ``u ≤ 0``
      stops the motor (disarmed).  First-order lag ``dω/dt = (ω_cmd − ω)/τ``,
      discretised exactly (``1 − e^(−dt/τ)``) so the step response is exact at
      every sample.
    * Forces: thrust ``Σ k_thrust·ω_i²`` along −z body; gravity; drag on the
      air-relative velocity (wind pushes the vehicle): horizontal
      ``−(c1_xy + c2_xy·|v_h|)·v_h`` and vertical ``−(c1_z + c2_z·|v_d|)·v_d`` in
      the world frame (PX4-SIH-style lumped drag).
    * Torques: PX4 quad X geometry, roll ``d·(−T1 + T2 + T3 − T4)``, pitch
      ``d·(T1 − T2 + T3 − T4)`` with ``d = arm·cos 45°``; yaw from the props'
      drag torque ``k_torque·(ω1² + ω2² − ω3² − ω4²)``: motors 1/2 spin CCW seen
      from above, so their aerodynamic drag torque on the airframe is CW seen from
      above, which is +yaw in FRD/NED (nose right).  Gyroscopic coupling
      ``−ω × Iω`` and linear rotational damping are included; rotor gyroscopic
      and rotor-inertia reaction torques are not.
    * Integration: semi-implicit (symplectic) Euler — velocities and body rates
      are updated first, then position and attitude use the *new* values; the
      quaternion is renormalised every step.  At the 250 Hz physics rate the
      fastest mode (motor lag, 50 ms) is resolved 12× and the scheme is stable
      and accurate to well under 1 % for the closed-loop bandwidths involved;
      RK4 would cost 4× for no visible benefit.
    * Ground: a flat plane at ``pd = ground_down_m``.  The vehicle never sinks
      below it; while in contact and pushed onto it (net force downward) the
      normal force cancels the vertical force, Coulomb friction (static/kinetic)
      acts on horizontal motion and yaw, and the landing gear keeps the airframe
      level (roll/pitch rates zeroed, yaw preserved) — it cannot tip through the
      ground.  Contact ends as soon as the net force points up (lift-off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import atan2

from fake_autopilot.rotation import quat_tilt, quat_to_euler
from fake_autopilot.state import VehicleState
from fake_autopilot.vehicle import GRAVITY_M_S2, QuadParams

_G = GRAVITY_M_S2


def _zero4() -> list[float]:
    return [0.0, 0.0, 0.0, 0.0]


@dataclass(slots=True)
class RigidBodyState(VehicleState):
    """True vehicle state: the ``VehicleState`` plus rotor speeds and ground contact."""

    motor_omega: list[float] = field(default_factory=_zero4)
    """Rotor speeds, rad/s, PX4 motor order 1..4."""
    on_ground: bool = True
    """In contact with (and resting on) the ground plane this step."""

    def __init__(self, motor_omega: list[float] | None = None, on_ground: bool = True) -> None:
        """At rest at the origin (``VehicleState``'s defaults), rotors as given. Written out:
        mypyc cannot chain a generated dataclass ``__init__`` to ``VehicleState``'s."""
        VehicleState.__init__(self)
        self.motor_omega = _zero4() if motor_omega is None else motor_omega
        self.on_ground = on_ground

    def copy(self) -> RigidBodyState:
        """Independent copy (the motor list is copied too)."""
        c = RigidBodyState(list(self.motor_omega), self.on_ground)
        c.pn, c.pe, c.pd, c.vn, c.ve, c.vd = self.pn, self.pe, self.pd, self.vn, self.ve, self.vd
        c.qw, c.qx, c.qy, c.qz = self.qw, self.qx, self.qy, self.qz
        c.p, c.q, c.r = self.p, self.q, self.r
        return c

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in radians, ZYX convention."""
        return quat_to_euler(self.qw, self.qx, self.qy, self.qz)

    @property
    def yaw(self) -> float:
        """Heading, rad, (−π, π]."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        return atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    @property
    def tilt_rad(self) -> float:
        """Angle between body z and world down, rad."""
        return quat_tilt(self.qx, self.qy)


class QuadrotorDynamics:
    """6-DOF quadrotor with motor lag, drag, wind and ground contact.

    ``step(dt, motor_cmd, wind_ned)`` advances :attr:`state` in place.
    """

    def __init__(self, params: QuadParams, ground_down_m: float = 0.0) -> None:
        self.params = params
        self.ground_down_m = ground_down_m
        self.state = RigidBodyState()
        p = params
        self._m = p.mass_kg
        self._inv_m = 1.0 / p.mass_kg
        self._inv_ixx = 1.0 / p.ixx
        self._inv_iyy = 1.0 / p.iyy
        self._inv_izz = 1.0 / p.izz
        self._izz_m_iyy = p.izz - p.iyy
        self._ixx_m_izz = p.ixx - p.izz
        self._iyy_m_ixx = p.iyy - p.ixx
        self._kt = p.k_thrust
        self._kq = p.k_torque
        self._d = p.motor_offset_m
        self._wmin = p.motor_omega_min
        self._wmax = p.motor_omega_max
        self._c1xy = p.drag_linear_xy
        self._c2xy = p.drag_quadratic_xy
        self._c1z = p.drag_linear_z
        self._c2z = p.drag_quadratic_z
        self._crp = p.drag_rotational_rp
        self._cy = p.drag_rotational_yaw
        self._mu_s = p.ground_friction_static
        self._mu_k = p.ground_friction_kinetic
        self._rc = p.ground_contact_radius_m
        self._dt_cached = -1.0
        self._alpha = 0.0
        self._thrust = 0.0
        self._normal = 0.0
        self._an = 0.0
        self._ae = 0.0
        self._ad = 0.0
        self._contact_time = 0.0
        self.landed_dwell_s = 0.25
        """Continuous ground contact needed before :attr:`landed` is true."""
        self.reset()

    # ------------------------------------------------------------------ setup
    def reset(
        self, pn: float = 0.0, pe: float = 0.0, pd: float | None = None, yaw: float = 0.0
    ) -> None:
        """Place the vehicle at rest, level, motors stopped.

        ``pd=None`` (default) puts it on the ground plane; a ``pd`` above the
        ground (smaller value) starts it in the air, at rest.
        """
        ground = self.ground_down_m
        if pd is None or pd >= ground:
            pd = ground
        on_ground = pd >= ground
        s = self.state
        s.pn, s.pe, s.pd = float(pn), float(pe), float(pd)
        s.vn = s.ve = s.vd = 0.0
        s.qw, s.qx, s.qy, s.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        s.p = s.q = s.r = 0.0
        s.motor_omega[:] = (0.0, 0.0, 0.0, 0.0)
        s.on_ground = on_ground
        self._thrust = 0.0
        self._normal = self._m * _G if on_ground else 0.0
        self._an = self._ae = self._ad = 0.0
        self._contact_time = math.inf if on_ground else 0.0

    # -------------------------------------------------------------- accessors
    @property
    def total_thrust_n(self) -> float:
        """Total rotor thrust at the end of the last step, N."""
        return self._thrust

    def motor_thrusts_n(self) -> tuple[float, float, float, float]:
        """Per-motor thrust from the current rotor speeds, N."""
        kt = self._kt
        w = self.state.motor_omega
        return (kt * w[0] * w[0], kt * w[1] * w[1], kt * w[2] * w[2], kt * w[3] * w[3])

    @property
    def ground_normal_force_n(self) -> float:
        """Force the ground pushes up with during the last step (0 when airborne), N."""
        return self._normal

    @property
    def landed(self) -> bool:
        """Resting on the ground for at least :attr:`landed_dwell_s` (land-detector truth)."""
        return self.state.on_ground and self._contact_time >= self.landed_dwell_s

    @property
    def acceleration_ned(self) -> tuple[float, float, float]:
        """Kinematic acceleration over the last step, NED, m/s²."""
        return (self._an, self._ae, self._ad)

    def specific_force_body(self) -> tuple[float, float, float]:
        """What an ideal accelerometer reads (body FRD, m/s²): R^T·(a − g).

        At rest on the ground (or hovering) this is (0, 0, −g).
        """
        s = self.state
        qw, qx, qy, qz = s.qw, s.qx, s.qy, s.qz
        fn, fe, fd = self._an, self._ae, self._ad - _G
        r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r12 = 2.0 * (qx * qy - qw * qz)
        r13 = 2.0 * (qx * qz + qw * qy)
        r21 = 2.0 * (qx * qy + qw * qz)
        r22 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r23 = 2.0 * (qy * qz - qw * qx)
        r31 = 2.0 * (qx * qz - qw * qy)
        r32 = 2.0 * (qy * qz + qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        return (
            r11 * fn + r21 * fe + r31 * fd,
            r12 * fn + r22 * fe + r32 * fd,
            r13 * fn + r23 * fe + r33 * fd,
        )

    # ------------------------------------------------------------------- step
    def step(
        self,
        dt: float,
        motor_cmd: Sequence[float],
        wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance the state by ``dt`` seconds.

        ``motor_cmd``: 4 normalized commands (PX4 order), clipped to [0, 1];
        ``wind_ned``: wind velocity in NED, m/s (the air moves, not the vehicle).
        """
        s = self.state
        if dt != self._dt_cached:
            self._alpha = 1.0 - math.exp(-dt / self.params.motor_tau_s)
            self._dt_cached = dt
        alpha = self._alpha
        wmax = self._wmax
        wmin = self._wmin

        # --- motors: command -> speed setpoint -> first-order lag
        u0, u1, u2, u3 = motor_cmd
        c0 = (wmax if u0 >= 1.0 else max(wmax * math.sqrt(u0), wmin)) if u0 > 0.0 else 0.0
        c1 = (wmax if u1 >= 1.0 else max(wmax * math.sqrt(u1), wmin)) if u1 > 0.0 else 0.0
        c2 = (wmax if u2 >= 1.0 else max(wmax * math.sqrt(u2), wmin)) if u2 > 0.0 else 0.0
        c3 = (wmax if u3 >= 1.0 else max(wmax * math.sqrt(u3), wmin)) if u3 > 0.0 else 0.0
        om = s.motor_omega
        w0 = om[0]
        w1 = om[1]
        w2 = om[2]
        w3 = om[3]
        w0 += (c0 - w0) * alpha
        w1 += (c1 - w1) * alpha
        w2 += (c2 - w2) * alpha
        w3 += (c3 - w3) * alpha
        om[0] = w0
        om[1] = w1
        om[2] = w2
        om[3] = w3
        s0 = w0 * w0
        s1 = w1 * w1
        s2 = w2 * w2
        s3 = w3 * w3
        kt = self._kt
        thrust = kt * (s0 + s1 + s2 + s3)
        self._thrust = thrust
        kd = kt * self._d
        tau_x = kd * (s1 + s2 - s0 - s3)
        tau_y = kd * (s0 + s2 - s1 - s3)
        tau_z = self._kq * (s0 + s1 - s2 - s3)

        # --- translational forces (NED)
        qw = s.qw
        qx = s.qx
        qy = s.qy
        qz = s.qz
        fn = -thrust * 2.0 * (qx * qz + qw * qy)
        fe = -thrust * 2.0 * (qy * qz - qw * qx)
        fd = -thrust * (1.0 - 2.0 * (qx * qx + qy * qy))
        vn0 = s.vn
        ve0 = s.ve
        vd0 = s.vd
        wn, we, wd = wind_ned
        an = vn0 - wn
        ae = ve0 - we
        ad = vd0 - wd
        ch = self._c1xy + self._c2xy * math.sqrt(an * an + ae * ae)
        fn -= ch * an
        fe -= ch * ae
        fd -= (self._c1z + self._c2z * abs(ad)) * ad
        inv_m = self._inv_m
        acc_n = fn * inv_m
        acc_e = fe * inv_m
        acc_d = fd * inv_m + _G

        p = s.p
        q = s.q
        r = s.r
        ground = self.ground_down_m

        if s.on_ground and acc_d >= 0.0:
            # ---------------- resting on the ground: normal force cancels acc_d
            normal = acc_d * self._m
            self._normal = normal
            self._contact_time += dt
            self._step_ground(dt, fn, fe, acc_n, acc_e, normal, tau_z)
            s.vd = 0.0
            s.pd = ground
        else:
            # ---------------- free flight
            self._normal = 0.0
            vn = vn0 + acc_n * dt
            ve = ve0 + acc_e * dt
            vd = vd0 + acc_d * dt
            crp = self._crp
            p += (tau_x - self._izz_m_iyy * q * r - crp * p) * self._inv_ixx * dt
            q += (tau_y - self._ixx_m_izz * p * r - crp * q) * self._inv_iyy * dt
            r += (tau_z - self._iyy_m_ixx * p * q - self._cy * r) * self._inv_izz * dt
            hp = 0.5 * dt * p
            hq = 0.5 * dt * q
            hr = 0.5 * dt * r
            nw = qw - hp * qx - hq * qy - hr * qz
            nx = qx + hp * qw + hr * qy - hq * qz
            ny = qy + hq * qw - hr * qx + hp * qz
            nz = qz + hr * qw + hq * qx - hp * qy
            inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            pd = s.pd + vd * dt
            s.pn += vn * dt
            s.pe += ve * dt
            s.vn = vn
            s.ve = ve
            if pd >= ground:
                # touchdown: inelastic, gear levels the airframe (yaw kept)
                pd = ground
                if vd > 0.0:
                    vd = 0.0
                self._rest_level(nw * inv, nz * inv, r)
                self._contact_time = 0.0
            else:
                s.qw = nw * inv
                s.qx = nx * inv
                s.qy = ny * inv
                s.qz = nz * inv
                s.p = p
                s.q = q
                s.r = r
                s.on_ground = False
                self._contact_time = 0.0
            s.pd = pd
            s.vd = vd

        inv_dt = 1.0 / dt
        self._an = (s.vn - vn0) * inv_dt
        self._ae = (s.ve - ve0) * inv_dt
        self._ad = (s.vd - vd0) * inv_dt

    def _step_ground(
        self,
        dt: float,
        fn: float,
        fe: float,
        acc_n: float,
        acc_e: float,
        normal: float,
        tau_z: float,
    ) -> None:
        """Contact step: Coulomb friction on horizontal motion and yaw, level attitude."""
        s = self.state
        vn = s.vn
        ve = s.ve
        sp2 = vn * vn + ve * ve
        mu_k_n = self._mu_k * normal
        if sp2 < 1e-8:
            # at rest: stick unless the applied force beats static friction
            fh = math.sqrt(fn * fn + fe * fe)
            if fh <= self._mu_s * normal:
                vn = ve = 0.0
            else:
                k = (fh - mu_k_n) / fh
                vn += acc_n * k * dt
                ve += acc_e * k * dt
        else:
            spd = math.sqrt(sp2)
            dec = mu_k_n * self._inv_m / spd
            nvn = vn + (acc_n - dec * vn) * dt
            nve = ve + (acc_e - dec * ve) * dt
            # friction cannot reverse the motion: stop instead
            if nvn * vn + nve * ve <= 0.0:
                nvn = nve = 0.0
            vn, ve = nvn, nve
        s.vn = vn
        s.ve = ve
        s.pn += vn * dt
        s.pe += ve * dt

        # yaw with Coulomb friction torque of the gear feet
        r = s.r
        t_lim = normal * self._rc
        if abs(r) < 1e-4:
            if abs(tau_z) <= self._mu_s * t_lim:
                r = 0.0
            else:
                r += (tau_z - math.copysign(self._mu_k * t_lim, tau_z)) * self._inv_izz * dt
        else:
            nr = r + (tau_z - math.copysign(self._mu_k * t_lim, r) - self._cy * r) * (
                self._inv_izz * dt
            )
            r = 0.0 if nr * r <= 0.0 else nr
        # level attitude (keep the twist about z), rotate by r·dt about z
        qw = s.qw
        qz = s.qz
        h = 0.5 * dt * r
        self._rest_level(qw - h * qz, qz + h * qw, r)

    def _rest_level(self, qw: float, qz: float, r: float) -> None:
        """On the ground the gear levels the airframe: the attitude keeps only its twist about
        z (``qw``, ``qz`` renormalised), roll and pitch rates stop, the yaw rate is ``r``."""
        s = self.state
        inv = 1.0 / math.sqrt(qw * qw + qz * qz)
        s.qw = qw * inv
        s.qx = 0.0
        s.qy = 0.0
        s.qz = qz * inv
        s.p = 0.0
        s.q = 0.0
        s.r = r
        s.on_ground = True
