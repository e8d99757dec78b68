"""Closed-loop tests of the PX4-like cascade on the 6-DOF dynamics (perfect state, no noise)."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import pytest

from fake_autopilot.control import (
    NAN,
    AttitudeSetpoint,
    ControlCascade,
    ControlGains,
    ControlLimits,
    Estimate,
    PositionController,
    RateController,
    RateSetpoint,
    TrajectorySetpoint,
    bodyz_to_quat,
    constrain_xy,
    quat_to_euler,
)
from fake_autopilot.dynamics import QuadrotorDynamics
from fake_autopilot.noise import Gaussian
from fake_autopilot.vehicle import QuadParams
from fake_autopilot.wind import WindConfig, WindModel

DT = 0.004
P = QuadParams()


@dataclass
class Log:
    t: list[float] = field(default_factory=list)
    s: list = field(default_factory=list)
    tilt_sp: list[float] = field(default_factory=list)
    cmd: list[list[float]] = field(default_factory=list)

    def series(self, fn):
        return [fn(s) for s in self.s]

    def after(self, t0: float, fn):
        return [fn(s) for t, s in zip(self.t, self.s, strict=True) if t >= t0]


def fly(
    setpoint,
    seconds: float,
    *,
    start=(0.0, 0.0, -10.0),
    yaw0: float = 0.0,
    limits: ControlLimits | None = None,
    gains: ControlGains | None = None,
    wind=None,
    cascade: ControlCascade | None = None,
    dyn: QuadrotorDynamics | None = None,
    landed_from_truth: bool = False,
) -> tuple[Log, ControlCascade, QuadrotorDynamics]:
    """Closed loop: ``setpoint`` is a setpoint or ``f(t, state) -> setpoint``."""
    if dyn is None:
        dyn = QuadrotorDynamics(P)
        dyn.reset(start[0], start[1], start[2], yaw0)
        if not dyn.state.on_ground:  # start in a steady hover
            w = P.motor_omega_max * math.sqrt(P.hover_thrust_fraction)
            dyn.state.motor_omega[:] = [w, w, w, w]
    if cascade is None:
        cascade = ControlCascade(P, limits or ControlLimits.for_vehicle(P), gains)
    sp_fn = setpoint if callable(setpoint) else (lambda t, s: setpoint)
    log = Log()
    s = dyn.state
    for i in range(round(seconds / DT)):
        t = i * DT
        landed = dyn.landed if landed_from_truth else False
        cmd = cascade.update(DT, s, sp_fn(t, s), landed)
        w = wind.step(DT) if wind is not None else (0.0, 0.0, 0.0)
        dyn.step(DT, cmd, w)
        log.t.append(t + DT)
        log.s.append(s.copy())
        log.tilt_sp.append(cascade.tilt_sp_rad)
        log.cmd.append(list(cmd))
    return log, cascade, dyn


def settle_time(log: Log, fn, target: float, tol: float) -> float:
    """Last time the signal was outside ``target ± tol``."""
    for t, s in zip(reversed(log.t), reversed(log.s), strict=True):
        if abs(fn(s) - target) > tol:
            return t
    return 0.0


# ============================================================ position / velocity
def test_position_hold_from_2m_offset():
    # the target is 2 m away diagonally (north-east): settles fast, without overshoot
    tn, te = 1.2, 1.6
    log, _, _ = fly(TrajectorySetpoint.hold(tn, te, -10.0), 8.0)

    def along(s):  # progress along the offset direction
        return (s.pn * tn + s.pe * te) / 2.0

    def dist(s):
        return math.hypot(s.pn - tn, s.pe - te)

    assert max(log.series(along)) - 2.0 < 0.05  # overshoot < 2.5 %
    assert settle_time(log, dist, 0.0, 0.1) < 4.5
    assert settle_time(log, dist, 0.0, 0.02) < 6.0
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.05
    assert max(log.series(lambda s: s.tilt_rad)) < math.radians(25.0)
    assert dist(log.s[-1]) < 0.01


def test_position_hold_large_jump_bounded_overshoot_and_limits():
    lim = ControlLimits.for_vehicle(P)
    log, _, _ = fly(TrajectorySetpoint.hold(100.0, 0.0, -10.0), 16.0, limits=lim)
    assert max(log.series(lambda s: s.pn)) - 100.0 < 0.15
    assert abs(log.s[-1].pn - 100.0) < 0.05
    assert max(log.series(lambda s: math.hypot(s.vn, s.ve))) <= lim.xy_vel_max * 1.01
    assert max(log.tilt_sp) <= lim.tilt_max_rad + 1e-9
    assert max(log.series(lambda s: s.tilt_rad)) <= lim.tilt_max_rad
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.1


def test_velocity_setpoint_4ms_north_tracked():
    log, _, _ = fly(TrajectorySetpoint(velocity=(4.0, 0.0, 0.0)), 14.0)
    vn = log.after(8.0, lambda s: s.vn)
    assert max(abs(v - 4.0) for v in vn) < 0.1  # steady state (drag taken by the I term)
    assert max(log.series(lambda s: s.vn)) < 4.2  # no significant overshoot
    assert max(log.after(8.0, lambda s: abs(s.ve))) < 0.02
    # velocity-only on every axis: the vertical velocity is held at zero (the thrust step
    # while pitching over lifts it a little: PX4 does not hold the altitude here either)
    assert max(log.series(lambda s: abs(s.vd))) < 0.2
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.1


def test_velocity_is_feed_forward_with_a_moving_position_setpoint():
    v = 5.0

    def sp(t, s):  # a target moving east at 5 m/s, position and velocity consistent
        return TrajectorySetpoint(position=(0.0, v * t, -10.0), velocity=(0.0, v, 0.0))

    log, _, _ = fly(sp, 20.0)
    lag = [v * t - s.pe for t, s in zip(log.t, log.s, strict=True) if t > 12.0]
    assert max(abs(x) for x in lag) < 0.1
    assert max(log.after(12.0, lambda s: abs(s.ve - v))) < 0.05


def test_acceleration_only_setpoint_is_direct():
    sp = TrajectorySetpoint(
        position=(NAN, NAN, -10.0), velocity=(NAN, NAN, NAN), acceleration=(1.0, 0.0, NAN)
    )
    log, cas, _ = fly(sp, 3.0)
    # ≈ 1 m/s² north minus drag (no velocity feedback on north)
    assert cas.position.acc_sp[0] == pytest.approx(1.0)
    assert 2.0 < log.s[-1].vn < 3.0
    assert abs(log.s[-1].pd + 10.0) < 0.05


def test_climb_and_descent_speed_limits():
    lim = ControlLimits.for_vehicle(P)
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -40.0), 16.0, limits=lim)
    climb = max(log.series(lambda s: -s.vd))
    assert lim.z_vel_max_up * 0.97 < climb <= lim.z_vel_max_up * 1.01
    assert abs(log.s[-1].pd + 40.0) < 0.05
    assert max(log.series(lambda s: -s.pd)) - 40.0 < 0.1
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -20.0), 16.0, start=(0, 0, -40.0))
    descent = max(log.series(lambda s: s.vd))
    assert lim.z_vel_max_dn * 0.97 < descent <= lim.z_vel_max_dn * 1.01
    assert abs(log.s[-1].pd + 20.0) < 0.05
    # a velocity setpoint beyond the limit is clamped
    log, _, _ = fly(TrajectorySetpoint(velocity=(0.0, 0.0, -10.0)), 6.0)
    assert max(log.series(lambda s: -s.vd)) <= lim.z_vel_max_up * 1.01


def test_tilt_never_above_tilt_max():
    lim = ControlLimits.for_vehicle(P, tilt_max_rad=math.radians(20.0), xy_vel_max=12.0)
    log, _, _ = fly(TrajectorySetpoint(velocity=(12.0, 0.0, 0.0)), 12.0, limits=lim)
    assert max(log.tilt_sp) == pytest.approx(lim.tilt_max_rad, abs=1e-6)  # limit is active
    assert max(log.series(lambda s: s.tilt_rad)) <= lim.tilt_max_rad + math.radians(0.5)
    # tilt-limited top speed is the analytic level speed at 20°
    assert log.s[-1].vn == pytest.approx(P.level_speed_at_tilt(lim.tilt_max_rad), rel=0.03)
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.1


def test_limits_settable_at_run_time():
    lim = ControlLimits.for_vehicle(P)
    cas = ControlCascade(P, lim)
    log, cas, dyn = fly(TrajectorySetpoint(velocity=(10.0, 0.0, 0.0)), 10.0, cascade=cas)
    assert log.s[-1].vn == pytest.approx(10.0, abs=0.15)
    cas.set_limits(ControlLimits.for_vehicle(P, xy_vel_max=5.0))
    log, _, _ = fly(TrajectorySetpoint(velocity=(10.0, 0.0, 0.0)), 8.0, cascade=cas, dyn=dyn)
    assert log.s[-1].vn == pytest.approx(5.0, abs=0.1)
    assert cas.position.limits.xy_vel_max == 5.0


def test_position_hold_in_wind_and_gusts():
    wind = WindModel(
        WindConfig(6.0, -3.0, 0.0, gust_std_m_s=1.0, gust_tau_s=2.0), Gaussian(random.Random(3))
    )
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -10.0), 40.0, wind=wind)
    err = log.after(10.0, lambda s: math.hypot(s.pn, s.pe))
    assert max(err) < 0.5
    assert sum(err) / len(err) < 0.2
    assert max(log.after(10.0, lambda s: abs(s.pd + 10.0))) < 0.3


# ==================================================================== attitude
@pytest.mark.parametrize("axis", [0, 1])
def test_attitude_setpoint_10deg_tracked(axis):
    target = math.radians(10.0)
    angles = [0.0, 0.0, 0.0]
    angles[axis] = target
    sp = AttitudeSetpoint.from_euler(*angles, thrust=P.hover_thrust_fraction)
    log, cas, _ = fly(sp, 2.0)
    series = log.series(lambda s: s.euler()[axis])
    assert max(series) < target + math.radians(1.0)  # < 10 % overshoot
    t90 = next(t for t, a in zip(log.t, series, strict=True) if a > 0.9 * target)
    assert t90 < 0.35
    assert all(abs(a - target) < math.radians(0.5) for a in series[round(0.6 / DT) :])
    other = 1 - axis
    assert max(abs(s.euler()[other]) for s in log.s) < math.radians(0.1)
    assert cas.mode == "attitude"


def test_yaw_setpoint_tracked():
    target = math.radians(90.0)
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -10.0, yaw=target), 6.0)
    yaw = log.series(lambda s: s.yaw)
    assert max(yaw) < target + math.radians(4.0)
    assert settle_time(log, lambda s: s.yaw, target, math.radians(1.0)) < 4.0
    assert max(log.series(lambda s: math.hypot(s.pn, s.pe))) < 0.05
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.05
    # an attitude setpoint with a yaw step is tracked too (yaw-torque limited)
    sp = AttitudeSetpoint.from_euler(0.0, 0.0, target, P.hover_thrust_fraction)
    log, _, _ = fly(sp, 3.0)
    assert settle_time(log, lambda s: s.yaw, target, math.radians(1.0)) < 2.0


def test_yaw_nan_holds_heading_and_yaw_rate_integrates():
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -10.0), 3.0, yaw0=1.0)
    assert max(abs(y - 1.0) for y in log.series(lambda s: s.yaw)) < 1e-3
    sp = TrajectorySetpoint(position=(0.0, 0.0, -10.0), yaw_rate=0.5)
    log, _, _ = fly(sp, 6.0)
    assert log.s[-1].r == pytest.approx(0.5, abs=0.02)
    assert math.remainder(log.s[-1].yaw - 0.5 * 6.0, math.tau) == pytest.approx(0.0, abs=0.15)


def test_rate_setpoint_tracked():
    log, cas, _ = fly(RateSetpoint(1.0, 0.0, 0.0, P.hover_thrust_fraction), 0.6)
    late = log.after(0.25, lambda s: s.p)
    assert sum(abs(p - 1.0) for p in late) / len(late) < 0.05
    assert max(log.series(lambda s: s.p)) < 1.2
    assert max(log.series(lambda s: abs(s.q) + abs(s.r))) < 0.05
    log, cas, _ = fly(RateSetpoint(0.0, 0.0, 0.5, P.hover_thrust_fraction), 1.5)
    late = log.after(0.6, lambda s: s.r)
    assert sum(abs(r - 0.5) for r in late) / len(late) < 0.025
    assert cas.mode == "rate"


# ============================================================ ground / take-off
def test_takeoff_hover_and_landing_with_land_detector():
    dyn = QuadrotorDynamics(P)
    dyn.reset(0.0, 0.0, None, 0.3)
    cas = ControlCascade(P)

    def sp(t, s):
        if t < 1.0:
            return TrajectorySetpoint.hold(0.0, 0.0, 0.0)
        if t < 14.0:
            return TrajectorySetpoint.hold(0.0, 0.0, -5.0)
        return TrajectorySetpoint(position=(0.0, 0.0, NAN), velocity=(0.0, 0.0, 0.7))

    log, cas, dyn = fly(sp, 24.0, cascade=cas, dyn=dyn, landed_from_truth=True)
    idle = P.idle_command
    i1 = round(1.0 / DT) - 1
    assert all(c == [idle] * 4 for c in log.cmd[:i1])  # armed on the ground: idle
    assert all(s.pd == 0.0 for s in log.s[:i1])
    # take-off ramp, then the 5 m hold without overshoot
    hover = [s for t, s in zip(log.t, log.s, strict=True) if 9.0 < t < 14.0]
    assert max(abs(s.pd + 5.0) for s in hover) < 0.1  # at 5 m within 8 s of the request
    assert min(log.series(lambda s: s.pd)) > -5.1  # no overshoot
    hover = [s for t, s in zip(log.t, log.s, strict=True) if 10.0 < t < 14.0]
    assert max(abs(s.pd + 5.0) for s in hover) < 0.05
    assert max(math.hypot(s.pn, s.pe) for s in hover) < 0.05
    assert max(abs(s.yaw - 0.3) for s in log.s) < 0.01
    # lands at the commanded descent rate, then goes back to idle
    assert max(log.series(lambda s: s.vd)) < 0.75
    assert log.s[-1].on_ground and dyn.landed
    assert log.cmd[-1] == [idle] * 4
    assert cas.takeoff_state == "ground"
    assert cas.rate.int_p == cas.rate.int_q == cas.rate.int_r == 0.0


def test_takeoff_with_velocity_setpoint_and_ramp_starts_at_low_thrust():
    dyn = QuadrotorDynamics(P)
    dyn.reset()
    cas = ControlCascade(P)
    log, cas, dyn = fly(
        TrajectorySetpoint(velocity=(0.0, 0.0, -1.0)),
        6.0,
        cascade=cas,
        dyn=dyn,
        landed_from_truth=True,
    )
    assert cas.takeoff_state == "flight"
    assert log.cmd[0] == pytest.approx([cas.limits.thrust_min] * 4)  # ramp starts low
    assert log.s[-1].vd == pytest.approx(-1.0, abs=0.05)
    assert max(log.series(lambda s: -s.vd)) < 1.1


def test_rate_integrators_reset_while_landed():
    rc = RateController(ControlGains())
    est = Estimate()
    rc.update(DT, est, RateSetpoint(1.0, 1.0, 1.0, 0.5))
    assert rc.int_p > 0.0 and rc.int_r > 0.0
    rc.update(DT, est, RateSetpoint(1.0, 1.0, 1.0, 0.5), landed=True)
    assert rc.int_p == rc.int_q == rc.int_r == 0.0


def test_rate_integrator_limits_and_saturation_freeze():
    g = ControlGains()
    rc = RateController(g)
    est = Estimate()
    for _ in range(10_000):
        rc.update(DT, est, RateSetpoint(2.0, -2.0, 2.0, 0.5))
    assert rc.int_p == pytest.approx(g.rate_int_lim_rp)
    assert rc.int_q == pytest.approx(-g.rate_int_lim_rp)
    rc.reset()
    rc.sat_pos[0] = True  # mixer says positive roll is saturated
    rc.update(DT, est, RateSetpoint(1.0, 0.0, 0.0, 0.5))
    assert rc.int_p == 0.0
    rc.update(DT, est, RateSetpoint(-1.0, 0.0, 0.0, 0.5))
    assert rc.int_p < 0.0


def test_idle_and_reset():
    cas = ControlCascade(P)
    assert cas.idle() == [P.idle_command] * 4
    assert cas.mode == "idle"
    fly(TrajectorySetpoint.hold(5.0, 0.0, -10.0), 1.0, cascade=cas)
    assert cas.mode == "trajectory" and cas.position.int_n != 0.0
    cas.reset()
    assert cas.position.int_n == 0.0 and cas.rate.int_p == 0.0


# ============================================================== building blocks
def test_thrust_vector_to_attitude_conventions():
    # body z pointing down-and-back (thrust up and forward) with yaw 0: nose down
    qw, qx, qy, qz = bodyz_to_quat(-0.2, 0.0, 1.0, 0.0)
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    assert pitch == pytest.approx(-math.atan(0.2)) and roll == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(0.0, abs=1e-12)
    # thrust to the east → right side down (+roll), yaw kept
    qw, qx, qy, qz = bodyz_to_quat(0.0, -0.3, 1.0, 1.2)
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    assert yaw == pytest.approx(1.2)
    assert math.cos(roll) * math.cos(pitch) == pytest.approx(1.0 / math.hypot(1.0, 0.3))


def test_position_controller_accelerates_towards_the_target():
    pc = PositionController(ControlLimits.for_vehicle(P), ControlGains())
    att = pc.update(0.02, Estimate(), TrajectorySetpoint.hold(10.0, 0.0, 0.0))
    roll, pitch, _ = quat_to_euler(att.qw, att.qx, att.qy, att.qz)
    assert pitch < -0.05 and abs(roll) < 1e-9  # nose down to go north
    assert att.thrust == pytest.approx(P.hover_thrust_fraction / math.cos(pitch), rel=0.02)
    att = pc.update(0.02, Estimate(), TrajectorySetpoint.hold(0.0, 0.0, -5.0))
    assert att.thrust > P.hover_thrust_fraction  # climb


def test_constrain_xy_priority():
    assert constrain_xy(1.0, 0.0, 0.0, 1.0, 10.0) == pytest.approx((1.0, 1.0))
    vn, ve = constrain_xy(3.0, 0.0, 0.0, 10.0, 5.0)
    assert vn == pytest.approx(3.0) and math.hypot(vn, ve) == pytest.approx(5.0)
    assert constrain_xy(8.0, 0.0, 0.0, 1.0, 5.0) == pytest.approx((5.0, 0.0))


def test_hover_thrust_mismatch_is_absorbed_by_the_integrator():
    lim = ControlLimits.for_vehicle(P)
    lim.hover_thrust = 0.42  # 15 % wrong
    log, _, _ = fly(TrajectorySetpoint.hold(0.0, 0.0, -10.0), 10.0, limits=lim)
    assert abs(log.s[-1].pd + 10.0) < 0.02
    assert max(log.series(lambda s: abs(s.pd + 10.0))) < 0.6
