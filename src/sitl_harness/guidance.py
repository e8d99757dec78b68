"""Sliding-mode straight-line guidance, eqs. (1) and (7)-(17), as made consistent in
``docs/guidance-law.md`` §1-§4.

Conventions (note §1): bearings clockwise from north; ``l`` cross-track, positive to the right
of A1->A2; ``N = wrap(chi - chi_p)``; tilt ``Delta`` positive = right turn; model (1):
``l' = v sin N``, ``chi' = (g/v) tan Delta``.

The law (note §2)::

    e    = clip(l, -l_sat, l_sat)
    N_d  = -sign(e) acos(1 - h(|e|))            (7)-(9); h(x) = x/r for the paper's surface
    s    = wrap(N - N_d)                        (10)
    ff   = dN_d/dl * v sin N                    (11), the feed-forward of (17)
    chi' = ff - delta * sw(s)                   (17), chi_p' = 0 on a line
    u    = (v/g) chi',  Delta = clamp(atan u, +-Delta_max)      (15)-(16)

Variants (:class:`LawVariant`, each a :class:`LawForm` strategy in ``LAW_FORMS``):

* ``PAPER``: ``h(x) = x/r``, ``sw = sign``, no feed-forward cap (as printed);
* ``BOUNDARY_LAYER``: ``h(x) = x/r``, ``sw(s) = sat(s/phi)``, ``|ff| <= omega`` (note §4.1-4.2);
* ``SOFT_LANDING``: ``h(x) = (x - eps ln(1 + x/eps))/r`` with its exact derivative as
  feed-forward (finite gain ``1/sqrt(r eps)`` at the line), ``sw(s) = sat(s/phi)`` (note §4.3).

The tilt clamp ``|Delta| <= tilt_max`` applies to every variant (it is the vehicle's limit).

Singular cases, defined here:

* ``sign(0) = 0``: on the line (``e = 0``) ``N_d = 0``; on the surface (``s = 0``) the switching
  term vanishes (the equivalent control of (17)).
* Paper surface at ``e = 0``: ``ff = -(v/r) sin N / sqrt(2|e|/r - e^2/r^2)`` is ``0/0`` when
  ``sin N = 0`` -> ``ff = 0``. With ``sin N != 0``: ``BOUNDARY_LAYER`` uses its cap limit
  ``-omega sign(sin N)``; ``PAPER`` floors the radicand at ``1e-12`` everywhere, so ``ff`` stays
  finite (``|ff| <= 1e6 v/r``) and the tilt clamp bounds what is flown (note §3).
* ``|l| >= l_sat`` (``l_sat = r`` on the paper's surface, ``h(l_sat) = 1`` on the soft one):
  ``e`` is saturated, ``N_d = -+pi/2`` is constant and ``ff = 0``.
* ``s`` is wrapped to (-pi, pi], so a vehicle flying backwards turns the short way round.
* ``v < min_speed``: the course over ground is meaningless and ``v/g`` vanishes; the law then
  uses the nominal ``params.speed_m_s`` for ``v`` in ``ff`` and ``u`` (the caller should feed
  its heading as ``course_rad`` in that regime).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from functools import lru_cache
from typing import TYPE_CHECKING

from .geo import wrap_pi

if TYPE_CHECKING:
    import numpy as np  # imported by simulate_kinematic: the law itself is plain floats

__all__ = [
    "LAW_FORMS",
    "GuidanceInput",
    "GuidanceOutput",
    "GuidanceParams",
    "KinematicTrace",
    "LawForm",
    "LawVariant",
    "convergence_time",
    "desired_relative_course",
    "gains_for_speed",
    "guidance_step",
    "saturation_distance",
    "sign",
    "simulate_kinematic",
]

_PAPER_RADICAND_FLOOR = 1e-12


class LawVariant(StrEnum):
    """Which form of the law (note §4)."""

    PAPER = "paper"
    BOUNDARY_LAYER = "boundary_layer"
    SOFT_LANDING = "soft_landing"


@dataclass(frozen=True)
class GuidanceParams:
    """Design parameters. ``r = speed / omega`` is the saturation radius of (7)-(8).

    ``delta`` is the switching gain of (17), ``phi`` the boundary-layer width (rad, unused by
    ``PAPER``), ``eps`` the soft-landing length (m, ``SOFT_LANDING`` only), ``tilt_max`` the tilt
    clamp. Call :meth:`validate` before use; :func:`guidance_step` does not.
    """

    variant: LawVariant = LawVariant.SOFT_LANDING
    speed_m_s: float = 2.0
    omega_rad_s: float = 0.5
    delta_rad_s: float = 0.6
    phi_rad: float = 0.2
    eps_m: float = 1.0
    tilt_max_rad: float = math.radians(30.0)
    g: float = 9.80665
    min_speed_m_s: float = 0.5

    @property
    def r(self) -> float:
        """Saturation radius ``r = v / omega`` (m), eq. (1)."""
        return self.speed_m_s / self.omega_rad_s

    @property
    def omega_max_rad_s(self) -> float:
        """Largest course rate the tilt clamp allows at nominal speed: ``g tan(Delta_max)/v``."""
        return self.g * math.tan(self.tilt_max_rad) / self.speed_m_s

    def validate(self) -> GuidanceParams:
        """Check ranges and the reaching condition ``omega + delta <= omega_max`` (note §3, §4.4).

        Raises ``ValueError`` naming the offending parameter; returns ``self``.
        """
        try:
            LawVariant(self.variant)
        except ValueError:
            raise ValueError(
                f"variant: must be one of {[v.value for v in LawVariant]}, got {self.variant!r}"
            ) from None
        positive = ("speed_m_s", "omega_rad_s", "delta_rad_s", "phi_rad", "eps_m", "g")
        for name in positive:
            val = getattr(self, name)
            if not (isinstance(val, int | float) and math.isfinite(val) and val > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {val!r}")
        t = self.tilt_max_rad
        if not (isinstance(t, int | float) and math.isfinite(t) and 0 < t < math.pi / 2):
            raise ValueError(f"tilt_max_rad: must be in (0, pi/2), got {t!r}")
        ms = self.min_speed_m_s
        if not (isinstance(ms, int | float) and math.isfinite(ms) and 0 <= ms <= self.speed_m_s):
            raise ValueError(
                f"min_speed_m_s: must be in [0, speed_m_s={self.speed_m_s}], got {ms!r}"
            )
        w_max = self.omega_max_rad_s
        if self.omega_rad_s >= w_max:
            raise ValueError(
                f"omega_rad_s: must be < omega_max = g tan(tilt_max)/v = {w_max:.4g} rad/s, "
                f"got {self.omega_rad_s:.4g}"
            )
        if self.omega_rad_s + self.delta_rad_s > w_max:
            raise ValueError(
                "delta_rad_s: reaching condition omega + delta <= omega_max = g tan(tilt_max)/v "
                f"violated: {self.omega_rad_s:.4g} + {self.delta_rad_s:.4g} > {w_max:.4g} rad/s "
                f"(speed {self.speed_m_s:.4g} m/s, tilt_max {math.degrees(self.tilt_max_rad):.4g} "
                "deg)"
            )
        return self


@dataclass(frozen=True)
class GuidanceInput:
    """One sample: cross-track ``l`` (m, right +), along-track ``a`` (m from A1), course over
    ground ``chi`` (rad), path bearing ``chi_p`` (rad), ground speed ``v`` (m/s)."""

    cross_track_m: float
    along_track_m: float
    course_rad: float
    path_bearing_rad: float
    speed_m_s: float


@dataclass(frozen=True)
class GuidanceOutput:
    """Result of one :func:`guidance_step`.

    ``course_rate_rad_s``: course rate achieved after the tilt clamp, ``(g/v) tan(tilt_rad)``.
    ``tilt_rad``: clamped tilt ``Delta`` across the velocity (roll setpoint; + = right turn).
    ``course_cmd_rad``: desired course ``chi_d = wrap(chi_p + N_d)`` of the surface.
    ``u``: unclamped control ``(v/g) chi'`` of (17); ``ff``: feed-forward term of (17);
    ``l, a, e, N, N_d, s``: the law's internal quantities (note §1).
    """

    course_rate_rad_s: float
    tilt_rad: float
    course_cmd_rad: float
    l: float  # noqa: E741  (the paper's symbol)
    a: float
    e: float
    N: float
    N_d: float
    s: float
    u: float
    ff: float
    tilt_saturated: bool


def gains_for_speed(speed_m_s: float, tilt_max_deg: float = 30.0) -> tuple[float, float]:
    """``(omega, delta)`` (rad/s) for a line flown at ``speed_m_s``: the flight tests' 0.5 / 0.6
    where they satisfy the reaching condition ``omega + delta <= omega_max`` (see
    :attr:`GuidanceParams.omega_max_rad_s`), scaled down at higher speeds (``omega <= 0.4
    omega_max``, ``delta <= 0.8 (omega_max - omega)``, note §4.4)."""
    w_max = GuidanceParams(
        speed_m_s=speed_m_s, tilt_max_rad=math.radians(tilt_max_deg)
    ).omega_max_rad_s
    omega = min(0.5, 0.4 * w_max)
    delta = min(0.6, 0.8 * (w_max - omega))
    return omega, delta


def sign(x: float) -> float:
    """``sign`` with ``sign(0) = 0`` (module docstring)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _sat(x: float) -> float:
    return max(-1.0, min(1.0, x))


def _acos_one_minus(h: float) -> float:
    """``acos(1 - h) = 2 asin(sqrt(h/2))`` for ``0 <= h <= 1``, accurate for tiny ``h``."""
    return 2.0 * math.asin(math.sqrt(0.5 * h))


# --- soft-landing surface, note §4.3 -----------------------------------------------------------


def _t_minus_log1p_over_t2(t: float) -> float:
    """``q(t) = (t - ln(1 + t)) / t^2`` for ``t >= 0`` without cancellation (``q(0) = 1/2``)."""
    if t < 1e-2:
        # Horner form of sum_{k=2..10} (-1)^k t^(k-2) / k = 1/2 - t/3 + t^2/4 - ... (error < t^9)
        q = 0.0
        for k in range(10, 1, -1):
            q = q * t + ((1.0 if k % 2 == 0 else -1.0) / k)
        return q
    return (t - math.log1p(t)) / (t * t)


def _soft_h(x: float, r: float, eps: float) -> float:
    """``h(x) = (x - eps ln(1 + x/eps)) / r`` for ``x >= 0``."""
    t = x / eps
    return eps * t * t * _t_minus_log1p_over_t2(t) / r


def _soft_slope(x: float, r: float, eps: float, h: float) -> float:
    """``d/dx acos(1 - h(x)) = h'(x) / sqrt(h (2 - h))`` for ``0 <= x``, ``h < 1``.

    Written as ``1 / ((1 + t) sqrt(r eps q(t) (2 - h)))`` with ``t = x/eps``, ``q`` as above: finite
    at the line, where it equals ``1/sqrt(r eps)`` (note §4.3).
    """
    t = x / eps
    return 1.0 / ((1.0 + t) * math.sqrt(r * eps * _t_minus_log1p_over_t2(t) * (2.0 - h)))


@lru_cache(maxsize=256)
def _soft_saturation(r: float, eps: float) -> float:
    """Solve ``x - eps ln(1 + x/eps) = r`` (``h(x) = 1``) by Newton; the root is > r."""
    x = r + eps * math.log1p(r / eps) + eps  # above the root: f is convex increasing
    for _ in range(100):
        f = x - eps * math.log1p(x / eps) - r
        fp = x / (eps + x)
        step = f / fp
        x -= step
        if abs(step) < 1e-13 * max(1.0, x):
            break
    return x


# --- the variants as strategies: a surface and a switching function ---------------------------


class LawForm:
    """One form of the law (note §4): its sliding surface ``h`` (:meth:`surface`, with its
    saturation distance) and its switching function ``sw``; ``cap_ff`` caps the feed-forward
    at ``omega``. A new variant is a subclass and an entry in ``LAW_FORMS``."""

    cap_ff = False

    def saturation_distance(self, p: GuidanceParams) -> float:
        """Cross-track distance beyond which ``e`` saturates and ``N_d = -+pi/2`` (m)."""
        return p.r

    def surface(self, p: GuidanceParams, cross_m: float) -> tuple[float, float, float]:
        """``(e, N_d, dN_d/dl)`` at cross-track ``cross_m`` on the paper's surface
        ``h(x) = x/r`` (8)-(9): ``dN_d/dl = -1/(r sqrt(2|e|/r - e^2/r^2))``, infinite at the
        line (``-inf``: :meth:`radicand` may floor it)."""
        r, x, sg = p.r, abs(cross_m), sign(cross_m)
        if x >= r:
            return sg * r, -sg * math.pi / 2.0, 0.0
        n_d = -sg * _acos_one_minus(x / r)
        rad = self.radicand(2.0 * x / r - (x / r) ** 2)
        if rad <= 0.0:
            return cross_m, n_d, -math.inf
        return cross_m, n_d, -1.0 / (r * math.sqrt(rad))

    def radicand(self, rad: float) -> float:
        return rad

    def switch(self, p: GuidanceParams, s: float) -> float:
        """``sw(s)`` of (17): the boundary layer ``sat(s/phi)``."""
        return _sat(s / p.phi_rad)


class PaperLaw(LawForm):
    """As printed: ``h(x) = x/r``, ``sw = sign``, the feed-forward uncapped (its radicand
    floored at ``1e-12``, so it stays finite at the line)."""

    def radicand(self, rad: float) -> float:
        return max(rad, _PAPER_RADICAND_FLOOR)

    def switch(self, p: GuidanceParams, s: float) -> float:
        return sign(s)


class BoundaryLayerLaw(LawForm):
    """``h(x) = x/r``, ``sw(s) = sat(s/phi)``, ``|ff| <= omega`` (note §4.1-4.2)."""

    cap_ff = True


class SoftLandingLaw(LawForm):
    """``h(x) = (x - eps ln(1 + x/eps))/r`` with its exact derivative as feed-forward (finite
    gain ``1/sqrt(r eps)`` at the line), ``sw(s) = sat(s/phi)`` (note §4.3)."""

    def saturation_distance(self, p: GuidanceParams) -> float:
        return _soft_saturation(p.r, p.eps_m)

    def surface(self, p: GuidanceParams, cross_m: float) -> tuple[float, float, float]:
        r, x, sg = p.r, abs(cross_m), sign(cross_m)
        x_sat = _soft_saturation(r, p.eps_m)
        if x >= x_sat:
            return sg * x_sat, -sg * math.pi / 2.0, 0.0
        h = _soft_h(x, r, p.eps_m)
        if h >= 1.0:  # rounding at the saturation point
            return sg * x, -sg * math.pi / 2.0, 0.0
        return cross_m, -sg * _acos_one_minus(h), -_soft_slope(x, r, p.eps_m, h)


LAW_FORMS: dict[LawVariant, LawForm] = {
    LawVariant.PAPER: PaperLaw(),
    LawVariant.BOUNDARY_LAYER: BoundaryLayerLaw(),
    LawVariant.SOFT_LANDING: SoftLandingLaw(),
}


def saturation_distance(params: GuidanceParams) -> float:
    """Cross-track distance beyond which ``e`` saturates and ``N_d = -+pi/2`` (m).

    ``r`` for the paper's surface (8); the root of ``h(x) = 1`` for the soft-landing one.
    """
    return LAW_FORMS[params.variant].saturation_distance(params)


def desired_relative_course(params: GuidanceParams, cross_m: float) -> tuple[float, float, float]:
    """``(e, N_d, dN_d/dl)`` for cross-track ``l = cross_m``, eqs. (7)-(9) / note §4.3.

    On the paper's surface ``dN_d/dl = -1/(r sqrt(2|e|/r - e^2/r^2))`` is infinite at ``e = 0``
    (note §3): ``BOUNDARY_LAYER`` gets ``-inf`` there (its feed-forward is capped anyway), ``PAPER``
    gets the radicand floored at ``1e-12`` (a finite, huge gain). Elsewhere it is finite.
    """
    return LAW_FORMS[params.variant].surface(params, cross_m)


def guidance_step(params: GuidanceParams, inp: GuidanceInput) -> GuidanceOutput:
    """One evaluation of the law (7)-(17) (note §2); pure, no state.

    See the module docstring for the singular cases and the low-speed rule.
    """
    form = LAW_FORMS[params.variant]
    v = inp.speed_m_s
    if not (math.isfinite(v) and v >= params.min_speed_m_s and v > 0.0):
        v = params.speed_m_s
    cross = inp.cross_track_m
    n_rel = wrap_pi(inp.course_rad - inp.path_bearing_rad)
    e, n_d, slope = form.surface(params, cross)
    s = wrap_pi(n_rel - n_d)
    sin_n = math.sin(n_rel)
    omega = params.omega_rad_s

    # feed-forward dN_d/dt = dN_d/dl * l' with l' = v sin N (model (1))
    if slope == 0.0 or sin_n == 0.0:
        ff = 0.0  # saturated e, or the 0/0 case e = 0, sin N = 0
    elif math.isinf(slope):  # boundary layer exactly on the line, sin N != 0: the cap's limit
        ff = -omega * sign(sin_n)
    else:
        ff = slope * v * sin_n
        if form.cap_ff:
            ff = max(-omega, min(omega, ff))

    chi_dot_cmd = ff - params.delta_rad_s * form.switch(params, s)  # (17), chi_p' = 0

    u = v / params.g * chi_dot_cmd
    tilt = math.atan(u)
    t_max = params.tilt_max_rad
    saturated = abs(tilt) > t_max
    if saturated:
        tilt = math.copysign(t_max, tilt)
    chi_dot = params.g / v * math.tan(tilt)
    return GuidanceOutput(
        course_rate_rad_s=chi_dot,
        tilt_rad=tilt,
        course_cmd_rad=wrap_pi(inp.path_bearing_rad + n_d),
        l=cross,
        a=inp.along_track_m,
        e=e,
        N=n_rel,
        N_d=n_d,
        s=s,
        u=u,
        ff=ff,
        tilt_saturated=saturated,
    )


def convergence_time(l0: float, v: float, omega: float) -> float:
    """Time to reach the line on the paper's surface ``s = 0`` from offset ``l0`` (note §2).

    ``max(|l0| - r, 0)/v`` flying perpendicular, then ``acos(1 - min(|l0|, r)/r)/omega`` on the
    circle of radius ``r = v/omega``.
    """
    r = v / omega
    x = abs(l0)
    return max(x - r, 0.0) / v + math.acos(1.0 - min(x, r) / r) / omega


@dataclass(frozen=True)
class KinematicTrace:
    """Samples of :func:`simulate_kinematic` (arrays of equal length, one per step)."""

    t: np.ndarray
    l: np.ndarray  # noqa: E741
    a: np.ndarray
    chi: np.ndarray  # unwrapped course (rad), so turns can be measured
    N: np.ndarray
    s: np.ndarray
    tilt: np.ndarray  # tilt actually flown (after the optional lag)
    tilt_cmd: np.ndarray
    course_rate: np.ndarray
    saturated: np.ndarray = field(repr=False)


def simulate_kinematic(
    params: GuidanceParams,
    l0: float,
    chi0: float,
    dt: float,
    t_end: float,
    *,
    speed_m_s: float | None = None,
    path_bearing_rad: float = 0.0,
    tilt_tau_s: float = 0.0,
) -> KinematicTrace:
    """Integrate model (1) ``l' = v sin N``, ``chi' = (g/v) tan Delta`` under the law.

    The law is sampled every ``dt`` and its tilt held (zero-order hold); with ``tilt_tau_s > 0``
    the flown tilt follows the command through a first-order lag (attitude loop). Within a step
    the course rate is constant, so ``l`` and ``a`` are integrated exactly. ``chi0`` is the initial
    course (rad); the path runs along ``path_bearing_rad``. Sample ``k`` is the state at
    ``t = k dt`` with the command computed there.
    """
    if dt <= 0 or t_end < 0:
        raise ValueError("simulate_kinematic: need dt > 0 and t_end >= 0")
    import numpy as np

    v = params.speed_m_s if speed_m_s is None else speed_m_s
    g = params.g
    steps = math.floor(t_end / dt + 1e-9) + 1
    out = {k: np.empty(steps) for k in ("t", "l", "a", "chi", "N", "s", "tilt", "cmd", "rate")}
    sat = np.zeros(steps, dtype=bool)
    cross, a, chi = float(l0), 0.0, float(chi0)
    tilt = 0.0
    alpha = 1.0 if tilt_tau_s <= 0 else 1.0 - math.exp(-dt / tilt_tau_s)
    for k in range(steps):
        res = guidance_step(params, GuidanceInput(cross, a, chi, path_bearing_rad, v))
        if tilt_tau_s <= 0:
            tilt = res.tilt_rad
        out["t"][k] = k * dt
        out["l"][k] = cross
        out["a"][k] = a
        out["chi"][k] = chi
        out["N"][k] = res.N
        out["s"][k] = res.s
        out["tilt"][k] = tilt
        out["cmd"][k] = res.tilt_rad
        sat[k] = res.tilt_saturated
        # integrate over [t, t + dt] with a constant course rate; with a lag the tilt's
        # exponential approach is approximated by its mid-step value
        if tilt_tau_s > 0:
            tilt_next = tilt + alpha * (res.tilt_rad - tilt)
            tilt_step = 0.5 * (tilt + tilt_next)
        else:
            tilt_next = tilt
            tilt_step = tilt
        rate = g / v * math.tan(tilt_step)
        out["rate"][k] = rate
        n0 = chi - path_bearing_rad
        if abs(rate * dt) > 1e-9:
            n1 = n0 + rate * dt
            cross += v * (math.cos(n0) - math.cos(n1)) / rate
            a += v * (math.sin(n1) - math.sin(n0)) / rate
        else:
            cross += v * math.sin(n0 + 0.5 * rate * dt) * dt
            a += v * math.cos(n0 + 0.5 * rate * dt) * dt
        chi += rate * dt
        tilt = tilt_next
    return KinematicTrace(
        t=out["t"],
        l=out["l"],
        a=out["a"],
        chi=out["chi"],
        N=out["N"],
        s=out["s"],
        tilt=out["tilt"],
        tilt_cmd=out["cmd"],
        course_rate=out["rate"],
        saturated=sat,
    )
