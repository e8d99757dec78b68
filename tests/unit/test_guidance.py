"""Tests for sitl_harness.guidance on the kinematic model (1) (docs/guidance-law.md §2-§4)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl_harness.guidance import (
    GuidanceInput,
    GuidanceParams,
    LawVariant,
    convergence_time,
    desired_relative_course,
    guidance_step,
    saturation_distance,
    sign,
    simulate_kinematic,
)

PAPER = GuidanceParams(variant=LawVariant.PAPER)
BL = GuidanceParams(variant=LawVariant.BOUNDARY_LAYER)
SOFT = GuidanceParams(variant=LawVariant.SOFT_LANDING)
ALL = (PAPER, BL, SOFT)


def _on_surface_course(p: GuidanceParams, l0: float, chi_p: float = 0.0) -> float:
    return chi_p + desired_relative_course(p, l0)[1]


def _sign_changes(x: np.ndarray, threshold: float = 0.0) -> int:
    x = x[np.abs(x) > threshold]
    return int(np.sum(np.sign(x[1:]) != np.sign(x[:-1])))


def test_defaults_validate() -> None:
    for p in ALL:
        assert p.validate() is p
    assert SOFT.r == pytest.approx(4.0)
    assert SOFT.omega_max_rad_s == pytest.approx(9.80665 * math.tan(math.radians(30)) / 2.0)


def test_convergence_time_formula() -> None:
    assert convergence_time(0.0, 2.0, 0.5) == 0.0
    assert convergence_time(4.0, 2.0, 0.5) == pytest.approx(math.pi / 2 / 0.5)
    assert convergence_time(-10.0, 2.0, 0.5) == pytest.approx(6.0 / 2.0 + math.pi)
    assert convergence_time(2.0, 2.0, 0.5) == pytest.approx(math.acos(0.5) / 0.5)


@pytest.mark.parametrize("params", [PAPER, BL], ids=["paper", "boundary_layer"])
@pytest.mark.parametrize("l0", [1.0, 2.0, 4.0, 6.0, 10.0, -3.0, -7.0])
def test_analytic_convergence_time_within_2_percent(params: GuidanceParams, l0: float) -> None:
    """On s = 0: perpendicular flight while |l| >= r, then a quarter circle onto the line."""
    tr = simulate_kinematic(params, l0, _on_surface_course(params, l0), 1e-3, 12.0)
    reached = np.flatnonzero(np.abs(tr.l) < 1e-4)
    assert reached.size > 0
    t_conv = tr.t[reached[0]]
    expected = convergence_time(l0, params.speed_m_s, params.omega_rad_s)
    assert t_conv == pytest.approx(expected, rel=0.02)
    # the tilt clamp was not needed on the way (the paper's infinite gain at the line may hit
    # it afterwards, note §3), and the vehicle stays on the line
    assert not tr.saturated[: reached[0]].any()
    assert np.max(np.abs(tr.l[reached[0] :])) < 1e-3


@pytest.mark.parametrize(
    ("l0", "s0"), [(8.0, 1.0), (8.0, -1.0), (8.0, 2.5), (-8.0, -0.4), (2.0, 1.0), (2.0, 2.5)]
)
def test_finite_time_reaching_paper(l0: float, s0: float) -> None:
    """(17) gives s' = -delta sign(s): s = 0 is reached at |s0|/delta (tilt clamp inactive)."""
    dt = 1e-3
    tr = simulate_kinematic(PAPER, l0, _on_surface_course(PAPER, l0) + s0, dt, 6.0)
    i_reach = np.flatnonzero(np.abs(tr.s) <= 1.01 * PAPER.delta_rad_s * dt)[0]
    t_reach = tr.t[i_reach]
    assert not tr.saturated[:i_reach].any()
    bound = abs(s0) / PAPER.delta_rad_s
    assert bound - 2 * dt <= t_reach <= bound + 2 * dt
    # |s| decreases at the rate delta until then (up to the O(dt) error of the sampled
    # feed-forward while |l| < r; exact while e is saturated)
    before = tr.t < bound - 2 * dt
    rate = np.diff(np.abs(tr.s[before])) / dt
    rtol = 1e-9 if abs(l0) > PAPER.r + 2.0 else 2e-3
    assert np.allclose(rate, -PAPER.delta_rad_s, rtol=rtol, atol=0.0)


@pytest.mark.parametrize("s0", [1.5, -1.5, 0.8])
def test_finite_time_reaching_boundary_layer_soft(s0: float) -> None:
    """With sat(s/phi) the boundary layer |s| <= phi is reached within (|s0| - phi)/delta."""
    l0 = 3.0
    dt = 1e-3
    tr = simulate_kinematic(SOFT, l0, _on_surface_course(SOFT, l0) + s0, dt, 8.0)
    assert not tr.saturated.any()
    inside = np.flatnonzero(np.abs(tr.s) <= SOFT.phi_rad + 1e-9)
    t_reach = tr.t[inside[0]]
    assert t_reach <= (abs(s0) - SOFT.phi_rad) / SOFT.delta_rad_s + 2 * dt
    assert np.all(np.abs(tr.s[inside[0] :]) <= SOFT.phi_rad + 1e-9)
    # then exponentially toward 0 at rate delta/phi (down to the O(dt) bias of sampling)
    assert abs(tr.s[-1]) < 1e-4


def test_sign_of_zero() -> None:
    assert sign(0.0) == 0.0 and sign(-0.0) == 0.0
    assert sign(3.0) == 1.0 and sign(-1e-300) == -1.0


@pytest.mark.parametrize("params", ALL, ids=lambda p: p.variant.value)
def test_on_line_aligned_is_zero_0_over_0(params: GuidanceParams) -> None:
    """e = 0 and sin N = 0: the 0/0 case of the feed-forward is defined as 0."""
    out = guidance_step(params, GuidanceInput(0.0, 3.0, 1.2, 1.2, 2.0))
    assert (out.e, out.N, out.N_d, out.s, out.ff) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert out.tilt_rad == 0.0 and out.course_rate_rad_s == 0.0 and not out.tilt_saturated
    assert out.course_cmd_rad == pytest.approx(1.2)


def test_on_line_with_heading_error_feed_forward() -> None:
    inp = GuidanceInput(0.0, 0.0, 0.3, 0.0, 2.0)  # on the line, heading 0.3 rad right of it
    # paper: the feed-forward is unbounded at e = 0; it stays finite, the tilt clamp limits it
    out = guidance_step(PAPER, inp)
    assert math.isfinite(out.ff) and out.ff < -1e3
    assert out.tilt_saturated and out.tilt_rad == pytest.approx(-PAPER.tilt_max_rad)
    for tiny in (1e-300, -1e-300, 1e-15):
        near = guidance_step(PAPER, replace(inp, cross_track_m=tiny))
        assert math.isfinite(near.ff) and abs(near.ff) <= 1e6 * PAPER.speed_m_s / PAPER.r
    # boundary layer: capped at omega, the limit of the cap
    out = guidance_step(BL, inp)
    assert out.ff == pytest.approx(-BL.omega_rad_s)
    # soft landing: finite gain 1/sqrt(r eps) at the line
    out = guidance_step(SOFT, inp)
    assert out.ff == pytest.approx(-2.0 * math.sin(0.3) / math.sqrt(SOFT.r * SOFT.eps_m))
    near = guidance_step(SOFT, replace(inp, cross_track_m=1e-9))
    assert near.ff == pytest.approx(out.ff, rel=1e-6)


@pytest.mark.parametrize("params", ALL, ids=lambda p: p.variant.value)
@pytest.mark.parametrize("l0", [1.0, 1.0 + 1e-12, 10.0, 1e6])
def test_beyond_saturation(params: GuidanceParams, l0: float) -> None:
    x_sat = saturation_distance(params)
    for sgn in (1.0, -1.0):
        cross = sgn * l0 * x_sat
        out = guidance_step(params, GuidanceInput(cross, 0.0, 0.4, 0.0, 2.0))
        assert out.e == pytest.approx(sgn * x_sat)
        assert out.N_d == pytest.approx(-sgn * math.pi / 2)
        assert out.ff == 0.0


def test_saturation_distance_soft() -> None:
    x = saturation_distance(SOFT)
    assert x > SOFT.r
    eps = SOFT.eps_m
    assert x - eps * math.log1p(x / eps) == pytest.approx(SOFT.r, rel=1e-12)
    assert saturation_distance(PAPER) == PAPER.r


def test_soft_landing_surface_properties() -> None:
    p = SOFT
    x_sat = saturation_distance(p)
    xs = np.concatenate([np.geomspace(1e-9, 1e-2, 20), np.linspace(0.01, x_sat * 0.999999, 400)])
    for x in xs:
        _, n_d, slope = desired_relative_course(p, float(x))
        # exact derivative (finite difference check)
        h = 1e-7 * max(x, 1e-3)
        n_hi = desired_relative_course(p, float(x + h))[1]
        n_lo = desired_relative_course(p, float(max(x - h, 0.0)))[1]
        fd = (n_hi - n_lo) / (x + h - max(x - h, 0.0))
        assert slope == pytest.approx(fd, rel=1e-4, abs=1e-6)
        # turn rate on the surface <= omega
        assert abs(slope * p.speed_m_s * math.sin(n_d)) <= p.omega_rad_s * (1 + 1e-9)
        # odd in l
        assert desired_relative_course(p, float(-x))[1] == pytest.approx(-n_d)
    # finite gain at the line: N_d ~ -l / sqrt(r eps)
    assert desired_relative_course(p, 1e-9)[1] / 1e-9 == pytest.approx(-1 / math.sqrt(p.r * 1.0))
    assert desired_relative_course(p, 0.0)[2] == pytest.approx(-1 / math.sqrt(p.r * p.eps_m))


@pytest.mark.parametrize("params", ALL, ids=lambda p: p.variant.value)
@pytest.mark.parametrize("n0", [math.pi - 0.3, -(math.pi - 0.3), math.pi])
def test_flying_backwards_turns_the_short_way(params: GuidanceParams, n0: float) -> None:
    tr = simulate_kinematic(params, 0.0, n0, 1e-3, 15.0)
    turned = tr.chi[-1] - tr.chi[0]
    final_n = tr.chi[-1]  # path bearing 0: unwrapped course should end near 0
    assert abs(final_n) < 0.05
    assert abs(turned) <= math.pi + 0.05
    if n0 != math.pi:
        assert math.copysign(1.0, turned) == -math.copysign(1.0, n0)


def test_wrap_of_s_needed() -> None:
    """Right of the path (l = 0.9 r), N_d ~ -1.47 rad, heading N = 3.0 rad: unwrapped
    N - N_d = 4.47 rad, but the short turn is +1.81 rad (to the right)."""
    l0 = 0.9 * BL.r
    n_d = desired_relative_course(BL, l0)[1]
    out = guidance_step(BL, GuidanceInput(l0, 0.0, 3.0, 0.0, 2.0))
    assert out.s == pytest.approx(3.0 - n_d - 2 * math.pi)
    assert out.tilt_rad > 0  # turns right
    tr = simulate_kinematic(BL, l0, 3.0, 1e-3, 15.0)
    # it only ever turns right (the long way would first turn left, below chi = 3.0) and ends
    # on the path (N = 0, i.e. chi = 2 pi unwrapped), after a small overshoot of the approach
    assert np.all(tr.chi >= 3.0)
    assert np.all(tr.chi <= 2 * math.pi + 0.5)
    assert tr.chi[-1] == pytest.approx(2 * math.pi, abs=1e-2)
    assert abs(tr.l[-1]) < 1e-3


def test_angle_wrap_of_inputs() -> None:
    base = GuidanceInput(1.0, 0.0, 0.2, 0.1, 2.0)
    ref = guidance_step(SOFT, base)
    for k in (-3, 1, 5):
        out = guidance_step(SOFT, replace(base, course_rad=0.2 + 2 * math.pi * k))
        assert out.tilt_rad == pytest.approx(ref.tilt_rad, abs=1e-12)
        out = guidance_step(SOFT, replace(base, path_bearing_rad=0.1 - 2 * math.pi * k))
        assert out.tilt_rad == pytest.approx(ref.tilt_rad, abs=1e-12)
    assert -math.pi < ref.course_cmd_rad <= math.pi


@pytest.mark.parametrize("params", ALL, ids=lambda p: p.variant.value)
def test_tilt_clamp(params: GuidanceParams) -> None:
    p = replace(params, tilt_max_rad=math.radians(15)).validate()
    # near the line, 1.2 rad off course and flying at twice the nominal speed
    v = 4.0
    out = guidance_step(p, GuidanceInput(0.01, 0.0, 1.2, 0.0, v))
    assert out.tilt_saturated
    assert out.tilt_rad == pytest.approx(-p.tilt_max_rad)
    assert abs(out.u) > math.tan(p.tilt_max_rad)
    # the course rate reported is the one achieved after the clamp
    assert out.course_rate_rad_s == pytest.approx(-p.g / v * math.tan(p.tilt_max_rad))
    small = guidance_step(p, GuidanceInput(0.5, 0.0, -0.05, 0.0, 2.0))
    assert not small.tilt_saturated
    assert small.tilt_rad == pytest.approx(math.atan(small.u))
    assert small.course_rate_rad_s == pytest.approx(p.g / 2.0 * small.u)


def test_reaching_condition_bounds_the_boundary_layer_law() -> None:
    """With |ff| <= omega and |sat| <= 1, a validated BL law never needs the clamp at v."""
    p = replace(BL, delta_rad_s=BL.omega_max_rad_s - BL.omega_rad_s).validate()
    rng = np.random.default_rng(0)
    for _ in range(2000):
        inp = GuidanceInput(rng.uniform(-8, 8), 0.0, rng.uniform(-4, 4), 0.0, p.speed_m_s)
        out = guidance_step(p, inp)
        assert not out.tilt_saturated


def test_low_speed_uses_nominal() -> None:
    nominal = guidance_step(SOFT, GuidanceInput(1.0, 0.0, 0.5, 0.0, SOFT.speed_m_s))
    for v in (0.0, 0.1, -1.0, float("nan")):
        out = guidance_step(SOFT, GuidanceInput(1.0, 0.0, 0.5, 0.0, v))
        assert out.tilt_rad == pytest.approx(nominal.tilt_rad)
        assert math.isfinite(out.course_rate_rad_s)
    faster = guidance_step(SOFT, GuidanceInput(1.0, 0.0, 0.5, 0.0, 3.0))
    assert faster.u != pytest.approx(nominal.u)


def test_paper_chatters_soft_landing_does_not() -> None:
    """Sampled at 20 Hz (zero-order hold) the paper's sign(s) law switches every sample near the
    line; the soft-landing law settles."""
    dt, t_end = 0.05, 40.0
    paper = simulate_kinematic(PAPER, 3.0, 0.0, dt, t_end)
    soft = simulate_kinematic(SOFT, 3.0, 0.0, dt, t_end)
    late = paper.t > 20.0
    assert _sign_changes(paper.tilt[late]) > 200
    assert np.degrees(np.abs(paper.tilt[late]).max()) > 5.0
    assert _sign_changes(soft.tilt[late]) == 0
    assert np.abs(soft.l[late]).max() < 1e-5


def test_lagged_loop_paper_and_boundary_layer_limit_cycle_soft_does_not() -> None:
    """With a 0.1 s attitude lag the infinite gain at the line makes the paper's surface
    limit-cycle even with a boundary layer (note §3); the soft surface converges."""
    dt, t_end, tau = 0.05, 40.0, 0.1
    thr = 0.005  # rad
    late = slice(int(20.0 / dt), None)
    for params in (PAPER, BL):
        tr = simulate_kinematic(params, 3.0, 0.0, dt, t_end, tilt_tau_s=tau)
        assert _sign_changes(tr.tilt[late], thr) > 20
    soft = simulate_kinematic(SOFT, 3.0, 0.0, dt, t_end, tilt_tau_s=tau)
    assert _sign_changes(soft.tilt[late], thr) == 0
    assert np.abs(soft.tilt[late]).max() < 1e-4
    assert np.abs(soft.l[late]).max() < 1e-4


def test_soft_landing_converges_exponentially_without_overshoot() -> None:
    tr = simulate_kinematic(SOFT, 8.0, 0.0, 0.01, 30.0)
    assert tr.l.min() > -1e-3  # no overshoot to the other side
    tau = math.sqrt(SOFT.r * SOFT.eps_m) / SOFT.speed_m_s
    i1, i2 = np.searchsorted(tr.t, [15.0, 20.0])
    assert tr.l[i2] / tr.l[i1] == pytest.approx(math.exp(-5.0 / tau), rel=0.05)


def test_validate_errors_name_the_parameter() -> None:
    with pytest.raises(ValueError, match=r"^delta_rad_s: reaching condition"):
        replace(SOFT, delta_rad_s=2.5).validate()
    with pytest.raises(ValueError, match=r"^omega_rad_s"):
        replace(SOFT, omega_rad_s=3.0).validate()
    with pytest.raises(ValueError, match=r"^speed_m_s"):
        replace(SOFT, speed_m_s=-1.0).validate()
    with pytest.raises(ValueError, match=r"^tilt_max_rad"):
        replace(SOFT, tilt_max_rad=math.pi / 2).validate()
    with pytest.raises(ValueError, match=r"^phi_rad"):
        replace(SOFT, phi_rad=0.0).validate()
    with pytest.raises(ValueError, match=r"^eps_m"):
        replace(SOFT, eps_m=float("nan")).validate()
    with pytest.raises(ValueError, match=r"^min_speed_m_s"):
        replace(SOFT, min_speed_m_s=5.0).validate()
    with pytest.raises(ValueError, match=r"^variant"):
        replace(SOFT, variant="bang_bang").validate()  # type: ignore[arg-type]
    # the reaching condition depends on speed: fine at 2 m/s, violated at 6 m/s
    p = replace(SOFT, delta_rad_s=1.5)
    p.validate()
    with pytest.raises(ValueError, match=r"^delta_rad_s"):
        replace(p, speed_m_s=6.0).validate()


def test_output_fields() -> None:
    out = guidance_step(SOFT, GuidanceInput(-1.5, 7.0, 0.1, 0.0, 2.0))
    assert out.l == -1.5 and out.a == 7.0
    assert math.isclose(out.N, 0.1)
    assert out.N_d > 0  # left of the path: turn right toward it
    assert out.s == pytest.approx(out.N - out.N_d)
    assert out.course_cmd_rad == pytest.approx(out.N_d)
    assert out.u == pytest.approx(
        2.0 / SOFT.g * (out.ff - SOFT.delta_rad_s * max(-1, min(1, out.s / SOFT.phi_rad)))
    )
