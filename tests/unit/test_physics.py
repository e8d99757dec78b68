"""Unit tests of the vehicle physics: parameters, dynamics, mixer, wind, battery."""

from __future__ import annotations

import math
import random

import pytest

from fake_autopilot.battery import Battery
from fake_autopilot.dynamics import QuadrotorDynamics, RigidBodyState
from fake_autopilot.mixer import QuadXMixer
from fake_autopilot.noise import Gaussian
from fake_autopilot.rotation import euler_to_quat
from fake_autopilot.vehicle import GRAVITY_M_S2, QuadParams
from fake_autopilot.wind import WindConfig, WindModel

G = GRAVITY_M_S2
DT = 0.004
P = QuadParams()


def airborne(pd: float = -50.0, cmd: float | None = None) -> QuadrotorDynamics:
    """Dynamics at rest in the air; rotors spun up to the steady speed of ``cmd``."""
    dyn = QuadrotorDynamics(P)
    dyn.reset(0.0, 0.0, pd, 0.0)
    if cmd is not None:
        w = P.motor_omega_max * math.sqrt(cmd)
        dyn.state.motor_omega[:] = [w, w, w, w]
    return dyn


def run(dyn: QuadrotorDynamics, cmd, seconds: float, wind=(0.0, 0.0, 0.0), dt: float = DT):
    for _ in range(round(seconds / dt)):
        dyn.step(dt, cmd, wind)


# ----------------------------------------------------------------- parameters
def test_params_match_the_airframe_class():
    assert P.mass_kg == pytest.approx(1.5)
    assert 2 * P.arm_length_m == pytest.approx(0.45)
    assert 1.8 < P.thrust_to_weight < 2.2
    assert 0.45 < P.hover_thrust_fraction < 0.55
    assert P.hover_thrust_fraction == pytest.approx(1.0 / P.thrust_to_weight)
    # the paper's vehicle flies faster than 4 m/s: reachable well inside the tilt limit
    assert P.level_speed_at_tilt(math.radians(10.0)) > 4.0
    assert P.level_speed_at_tilt(math.radians(45.0)) > 12.0


# -------------------------------------------------------------------- hover
def test_hover_command_gives_weight_and_zero_acceleration():
    h = P.hover_thrust_fraction
    dyn = airborne(cmd=h)
    run(dyn, [h] * 4, 2.0)
    s = dyn.state
    assert dyn.total_thrust_n == pytest.approx(P.mass_kg * G, rel=1e-9)
    assert abs(s.vd) < 1e-9 and abs(s.pd + 50.0) < 1e-9
    assert abs(s.vn) + abs(s.ve) < 1e-12
    assert s.euler() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    fx, fy, fz = dyn.specific_force_body()
    assert (fx, fy) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert fz == pytest.approx(-G, abs=1e-6)


def test_command_to_thrust_is_linear_with_idle_floor():
    dyn = airborne()
    tmax = P.max_thrust_per_motor_n
    for u in (0.1, 0.3, 0.5, 0.9, 1.0):
        dyn.state.motor_omega[:] = [0.0] * 4
        run(dyn, [u] * 4, 1.0)  # 20 motor time constants
        assert dyn.motor_thrusts_n()[0] == pytest.approx(u * tmax, rel=1e-6)
    # any positive command below idle spins at idle, zero stops the motor
    dyn.state.motor_omega[:] = [0.0] * 4
    run(dyn, [1e-6, 0.0, 2.0, -1.0], 1.0)
    w = dyn.state.motor_omega
    assert w[0] == pytest.approx(P.motor_omega_min, rel=1e-6)
    assert w[1] == 0.0 and w[3] == 0.0
    assert w[2] == pytest.approx(P.motor_omega_max, rel=1e-6)  # clipped at 1


# ---------------------------------------------------------------- motor lag
def test_motor_lag_time_constant():
    dt = 0.0005
    dyn = airborne(cmd=0.25)
    w0 = dyn.state.motor_omega[0]
    w1 = P.motor_omega_max * math.sqrt(0.75)
    t = 0.0
    while dyn.state.motor_omega[0] < w0 + 0.632 * (w1 - w0):
        dyn.step(dt, [0.75] * 4, (0.0, 0.0, 0.0))
        t += dt
        assert t < 1.0
    assert t == pytest.approx(P.motor_tau_s, rel=0.05)


# ---------------------------------------------------------------- free fall
def _reference_speed(accel, v0: float, seconds: float, h: float = 1e-4) -> float:
    """Fine-step RK4 solution of v̇ = accel(v) as an independent reference."""
    v = v0
    for _ in range(round(seconds / h)):
        k1 = accel(v)
        k2 = accel(v + 0.5 * h * k1)
        k3 = accel(v + 0.5 * h * k2)
        k4 = accel(v + h * k3)
        v += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
    return v


def test_free_fall_accelerates_at_g_then_rests_on_the_ground():
    dyn = airborne(pd=-30.0)
    dyn.step(DT, [0.0] * 4, (0.0, 0.0, 0.0))
    assert dyn.acceleration_ned[2] == pytest.approx(G, rel=1e-9)  # no drag at rest
    assert dyn.specific_force_body() == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    run(dyn, [0.0] * 4, 1.0 - DT)
    # m·v̇ = m·g − c1·v − c2·v²
    c1, c2, m = P.drag_linear_z, P.drag_quadratic_z, P.mass_kg
    v_ref = _reference_speed(lambda v: G - (c1 * v + c2 * v * v) / m, 0.0, 1.0)
    assert dyn.state.vd == pytest.approx(v_ref, rel=0.005)
    assert not dyn.state.on_ground
    min_pd = -30.0
    for _ in range(round(6.0 / DT)):
        dyn.step(DT, [0.0] * 4, (0.0, 0.0, 0.0))
        min_pd = max(min_pd, dyn.state.pd)
        assert dyn.state.pd <= 0.0  # never sinks below the ground
    s = dyn.state
    assert s.on_ground and s.pd == 0.0 and s.vd == 0.0
    assert dyn.landed
    assert dyn.ground_normal_force_n == pytest.approx(P.mass_kg * G, rel=1e-9)
    assert dyn.specific_force_body() == pytest.approx((0.0, 0.0, -G), abs=1e-9)


def test_vertical_terminal_velocity_matches_drag_coefficients():
    dyn = airborne(pd=-5000.0)
    run(dyn, [0.0] * 4, 30.0)
    # m·g = c1·v + c2·v²
    v_expected = P.vertical_terminal_speed()
    c1, c2 = P.drag_linear_z, P.drag_quadratic_z
    assert c1 * v_expected + c2 * v_expected**2 == pytest.approx(P.weight_n, rel=1e-9)
    assert dyn.state.vd == pytest.approx(v_expected, rel=0.02)


# ------------------------------------------------------------ drag / wind
def test_horizontal_terminal_velocity_at_constant_tilt():
    """Pitched forward 20° with thrust = m·g/cos(20°): level flight at the analytic speed."""
    tilt = math.radians(20.0)
    u = P.weight_n / math.cos(tilt) / P.max_total_thrust_n
    dyn = airborne(pd=-100.0, cmd=u)
    s = dyn.state
    s.qw, s.qx, s.qy, s.qz = euler_to_quat(0.0, -tilt, 0.0)  # nose down → accelerate north
    run(dyn, [u] * 4, 40.0)
    force = P.weight_n * math.tan(tilt)
    c1, c2 = P.drag_linear_xy, P.drag_quadratic_xy
    v_expected = (-c1 + math.sqrt(c1 * c1 + 4.0 * c2 * force)) / (2.0 * c2)
    assert v_expected == pytest.approx(P.level_speed_at_tilt(tilt))
    assert s.vn == pytest.approx(v_expected, rel=0.02)
    assert abs(s.ve) < 1e-6 and abs(s.vd) < 0.01
    assert math.degrees(s.tilt_rad) == pytest.approx(20.0, abs=1e-6)  # attitude untouched


def test_wind_pushes_a_level_hovering_vehicle_to_the_wind_speed():
    h = P.hover_thrust_fraction
    dyn = airborne(cmd=h)
    run(dyn, [h] * 4, 60.0, wind=(3.0, -4.0, 0.0))
    s = dyn.state
    assert s.vn == pytest.approx(3.0, abs=0.01)
    assert s.ve == pytest.approx(-4.0, abs=0.01)
    assert abs(s.vd) < 1e-6  # horizontal wind does not change the vertical balance


# ------------------------------------------------------------------ torques
@pytest.mark.parametrize(
    "motor,roll_sign,pitch_sign", [(0, -1, +1), (1, +1, -1), (2, +1, +1), (3, -1, -1)]
)
def test_x_geometry_torque_signs(motor, roll_sign, pitch_sign):
    """PX4 quad X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right."""
    h = P.hover_thrust_fraction
    dyn = airborne(cmd=h)
    cmd = [h] * 4
    cmd[motor] += 0.05
    run(dyn, cmd, 0.2)
    s = dyn.state
    # extra thrust on the right side rolls left (p < 0); in front pitches up (q > 0)
    assert math.copysign(1.0, s.p) == roll_sign and abs(s.p) > 0.05
    assert math.copysign(1.0, s.q) == pitch_sign and abs(s.q) > 0.05


def test_yaw_torque_sign_ccw_pair_yaws_nose_right():
    """Speeding up the CCW pair (motors 1, 2) yaws the body clockwise seen from above.

    A prop spinning CCW (seen from above) drags the air CCW, so the air's reaction
    torque on the airframe is CW seen from above: nose to the right, i.e. a positive
    yaw rate r about the FRD z (down) axis and an increasing NED heading.
    """
    h = P.hover_thrust_fraction
    dyn = airborne(cmd=h)
    run(dyn, [h + 0.05, h + 0.05, h - 0.05, h - 0.05], 0.5)
    s = dyn.state
    assert s.r > 0.1 and s.yaw > 0.01
    assert abs(s.p) < 1e-9 and abs(s.q) < 1e-9  # pure yaw: roll/pitch torques cancel
    dyn = airborne(cmd=h)
    run(dyn, [h - 0.05, h - 0.05, h + 0.05, h + 0.05], 0.5)
    assert dyn.state.r < -0.1


def test_rotational_damping_and_gyroscopic_coupling():
    dyn = airborne(cmd=P.hover_thrust_fraction)
    s = dyn.state
    s.p, s.r = 1.0, 2.0
    h = P.hover_thrust_fraction
    dyn.step(DT, [h] * 4, (0.0, 0.0, 0.0))
    # q̇ = −(Ixx − Izz)·p·r / Iyy (Izz > Ixx → positive)
    expected_qdot = -(P.ixx - P.izz) * 1.0 * 2.0 / P.iyy
    assert s.q / DT == pytest.approx(expected_qdot, rel=0.01)
    run(dyn, [h] * 4, 60.0)
    assert abs(s.p) < 0.01 and abs(s.r) < 0.1  # damped out


# ------------------------------------------------------------------- ground
def test_ground_contact_no_sinking_no_sliding_no_tipping():
    dyn = QuadrotorDynamics(P, ground_down_m=2.0)
    dyn.reset(5.0, -3.0, None, 1.0)
    s = dyn.state
    assert s.pd == 2.0 and s.on_ground and dyn.landed
    idle = P.idle_command
    # armed at idle, 6 m/s wind: static friction holds it
    run(dyn, [idle] * 4, 2.0, wind=(6.0, 0.0, 0.0))
    assert (s.pn, s.pe, s.pd) == (5.0, -3.0, 2.0)
    assert s.vn == 0.0 and s.vd == 0.0 and s.yaw == pytest.approx(1.0)
    # asymmetric thrust below the weight cannot tip it over
    run(dyn, [0.4, 0.1, 0.4, 0.1], 1.0)
    assert s.on_ground and s.tilt_rad == 0.0 and s.p == 0.0 and s.q == 0.0
    assert dyn.specific_force_body()[2] == pytest.approx(-G, abs=1e-6)
    # a gale beats static friction: it slides downwind, kinetic friction opposing
    run(dyn, [0.0] * 4, 1.0, wind=(25.0, 0.0, 0.0))
    assert s.vn > 0.5 and s.pd == 2.0 and s.on_ground


def test_ground_sliding_stops_by_friction():
    dyn = QuadrotorDynamics(P)
    dyn.reset()
    dyn.state.vn = 2.0
    run(dyn, [0.0] * 4, 0.2)
    # kinetic friction μk·m·g plus air drag: compare with a fine-step reference
    c1, c2, m, mu = P.drag_linear_xy, P.drag_quadratic_xy, P.mass_kg, P.ground_friction_kinetic
    v_ref = _reference_speed(lambda v: -mu * G - (c1 * v + c2 * v * v) / m, 2.0, 0.2)
    assert dyn.state.vn == pytest.approx(v_ref, rel=0.01)
    run(dyn, [0.0] * 4, 0.3)  # μk·g ≈ 5.9 m/s²: stopped after ≈ 0.33 s, and stays stopped
    assert dyn.state.vn == 0.0 and dyn.state.ve == 0.0
    assert 0.25 < dyn.state.pn < 2.0**2 / (2 * mu * G)


def test_lift_off_and_touchdown():
    dyn = QuadrotorDynamics(P)
    dyn.reset()
    run(dyn, [0.6] * 4, 1.0)  # thrust > weight
    s = dyn.state
    assert not s.on_ground and s.pd < -0.1 and not dyn.landed
    run(dyn, [0.35] * 4, 5.0)  # sink back
    assert s.on_ground and s.pd == 0.0 and s.vd == 0.0
    # landed only after a dwell of continuous contact
    dyn2 = QuadrotorDynamics(P)
    dyn2.reset(pd=-0.01)
    while not dyn2.state.on_ground:
        dyn2.step(DT, [0.0] * 4, (0.0, 0.0, 0.0))
    assert not dyn2.landed
    run(dyn2, [0.0] * 4, dyn2.landed_dwell_s + DT)
    assert dyn2.landed


def test_touchdown_levels_the_airframe_keeping_yaw():
    dyn = airborne(pd=-0.5)
    s = dyn.state
    s.qw, s.qx, s.qy, s.qz = euler_to_quat(0.1, -0.05, 0.7)
    s.p, s.q = 0.3, -0.2
    run(dyn, [0.0] * 4, 1.0)
    roll, pitch, yaw = s.euler()
    assert s.on_ground and roll == 0.0 and pitch == 0.0
    assert yaw == pytest.approx(0.7, abs=0.01)


def test_state_copy_is_independent():
    s = RigidBodyState()
    c = s.copy()
    c.motor_omega[0] = 5.0
    assert s.motor_omega[0] == 0.0 and c == RigidBodyState(motor_omega=[5.0, 0, 0, 0])
    moved = RigidBodyState([1.0, 2.0, 3.0, 4.0], on_ground=False)
    for k, name in enumerate(("pn", "pe", "pd", "vn", "ve", "vd", "qw", "qx", "qy", "qz", "p",
                              "q", "r")):  # fmt: skip
        setattr(moved, name, 0.5 + k)
    assert moved.copy() == moved  # every field (the dataclass __eq__ compares them all)


# -------------------------------------------------------------------- mixer
def _torques(out):
    """Normalized (roll, pitch, yaw, collective) actually produced by a command set."""
    u1, u2, u3, u4 = out
    return (
        (-u1 + u2 + u3 - u4) / 2,
        (u1 - u2 + u3 - u4) / 2,
        (u1 + u2 - u3 - u4) / 2,
        (u1 + u2 + u3 + u4) / 4,
    )


def test_mixer_linear_region_is_exact():
    m = QuadXMixer(idle=P.idle_command)
    out = m.mix(0.1, -0.05, 0.08, 0.5)
    assert _torques(out) == pytest.approx((0.1, -0.05, 0.08, 0.5))
    assert not any(m.sat_pos) and not any(m.sat_neg)


def test_mixer_sheds_yaw_before_roll_pitch():
    m = QuadXMixer(idle=0.0)
    out = m.mix(0.4, 0.3, 1.0, 0.5)
    roll, pitch, yaw, _ = _torques(out)
    assert (roll, pitch) == pytest.approx((0.4, 0.3))
    assert 0.0 < yaw < 1.0
    assert m.sat_pos[2] and not m.sat_pos[0] and not m.sat_pos[1]
    assert all(0.0 <= u <= 1.0 for u in out)


def test_mixer_airmode_raises_collective_for_roll_authority_and_scales_rp():
    m = QuadXMixer(idle=0.05)
    out = m.mix(0.5, 0.0, 0.0, 0.0)
    roll, pitch, _, coll = _torques(out)
    assert roll == pytest.approx(0.5) and coll > 0.05
    assert min(out) == pytest.approx(0.05)
    # roll+pitch demand larger than the range: direction kept, magnitude scaled
    out = m.mix(1.2, -0.6, 0.0, 0.5)
    roll, pitch, _, _ = _torques(out)
    assert roll / pitch == pytest.approx(-2.0)
    assert m.sat_pos[0] and m.sat_neg[1]
    assert all(0.05 <= u <= 1.0 for u in out)


def test_mixer_reduces_collective_for_yaw_at_full_thrust():
    m = QuadXMixer(idle=0.0, yaw_headroom=0.15)
    out = m.mix(0.0, 0.0, 0.2, 1.0)
    _, _, yaw, coll = _torques(out)
    assert yaw == pytest.approx(0.2)
    assert coll == pytest.approx(0.9) and max(out) == pytest.approx(1.0)


# --------------------------------------------------------------------- wind
def test_wind_constant_and_gust_statistics():
    calm = WindModel(WindConfig(2.0, -1.0, 0.5), Gaussian(random.Random(0)))
    assert calm.step(DT) == (2.0, -1.0, 0.5)
    cfg = WindConfig(1.0, 0.0, 0.0, gust_std_m_s=2.0, gust_tau_s=1.0)
    wm = WindModel(cfg, Gaussian(random.Random(42)))
    xs = [wm.step(0.02)[0] - 1.0 for _ in range(100_000)]
    mean = sum(xs) / len(xs)
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert abs(mean) < 0.15 and std == pytest.approx(2.0, rel=0.1)
    # lag-1 s autocorrelation of a first-order Gauss-Markov process is e^-1
    lag = 50
    ac = sum(xs[i] * xs[i + lag] for i in range(len(xs) - lag)) / (len(xs) - lag) / std**2
    assert ac == pytest.approx(math.exp(-1.0), abs=0.08)
    # reproducible from the seed
    a = WindModel(cfg, Gaussian(random.Random(7)))
    b = WindModel(cfg, Gaussian(random.Random(7)))
    assert [a.step(0.01) for _ in range(10)] == [b.step(0.01) for _ in range(10)]


def test_wind_from_direction():
    cfg = WindConfig.from_speed_direction(5.0, 270.0)  # from the west → blows east
    assert (cfg.north_m_s, cfg.east_m_s) == pytest.approx((0.0, 5.0), abs=1e-12)


# ------------------------------------------------------------------ battery
def test_battery_hover_endurance_is_about_ten_minutes():
    b = Battery(P)
    assert b.remaining_pct == 100.0
    assert b.voltage_v == pytest.approx(4.2 * P.battery_cells)
    t, dt = 0.0, 0.1
    last = 100.0
    while b.remaining_pct > 0.0:
        b.step(dt, P.weight_n)
        assert b.remaining_pct <= last
        last = b.remaining_pct
        t += dt
        assert t < 3600
    assert 10.0 <= t / 60.0 <= 12.5
    assert 15.0 < b.current_a < 30.0  # ≈ 300 W hover at ≈ 14 V


def test_battery_voltage_sags_under_load_and_recovers():
    b = Battery(P, remaining_pct=50.0)
    rest = b.open_circuit_voltage_v
    b.step(DT, P.max_total_thrust_n)
    assert b.voltage_v < rest - 1.0  # ≈ 55 A × 30 mΩ
    assert b.current_a > 40.0
    for _ in range(2000):
        b.step(0.1, 0.0)
    assert b.voltage_v == pytest.approx(b.open_circuit_voltage_v, abs=0.05)
    assert b.current_a == pytest.approx(P.avionics_power_w / b.voltage_v, rel=0.01)
