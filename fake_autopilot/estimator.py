"""A small EKF2-like position estimator: what the fake publishes is this estimate, not truth.

It integrates accelerometer readings (truth acceleration plus a random-walk bias, minus the
bias it has learnt from GPS velocity) and corrects with delayed GPS fixes against the state at
the assumed measurement time (a delayed horizon, like EKF2). In order, as EKF2 does:

* **quality checks** (EKF2_GPS_CHECK): a fix below 3D, with fewer than ``req_nsats``
  satellites or an eph above ``req_eph_m`` is not fused;
* **innovation gates**: a position innovation beyond ``max(gate_m, 5 sigma)`` (sigma from the
  estimate's and the fix's eph) or a velocity innovation beyond ``vel_gate_m_s`` is rejected;
  after ``reset_after_s`` of continuous rejection the state is reset to GPS (a reset jump);
* **fusion**: position weighted by how good the fix is against how uncertain the estimate is;
  velocity; and the accelerometer bias from the velocity innovation (limited, EKF2_ABL_LIM).

Without fused GPS it dead-reckons: the error grows with the residual bias and its random walk,
and eph grows with it (``dead_reckoning_eph``). ``lost_after_s`` without fusion is a *loss*
(fusion stopped; the GPS health bit clears); after ``noaid_timeout_s`` (EKF2_NOAID_TOUT) the
position is *invalid* (PX4 then stops GLOBAL_POSITION_INT). When fusion restarts after a loss
the horizontal state is reset to GPS, as EKF2's ``startGpsFusion`` does: the reset jump is the
dead-reckoning error. Transitions are queued in ``events`` as ``(t, kind, text)``.
Altitude comes from a barometer-like measurement and stays valid without GPS.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from math import hypot

from .noise import Gaussian
from .sensors import GpsFix


@dataclass
class EstimatorConfig:
    gps_pos_gain: float = 0.25  # per fix, horizontal position (a fix as good as eph_ref_m)
    gps_vel_gain: float = 0.35  # per fix, horizontal velocity
    bias_gain: float = 0.1  # per fix: accelerometer bias (1/s) from the velocity innovation
    bias_limit_m_s2: float = 0.4  # EKF2_ABL_LIM: the learnt bias never exceeds this
    eph_ref_m: float = 0.5  # a fix with eph <= this gets the full position gain
    baro_bw_rad_s: float = 2.0  # second-order complementary filter bandwidth
    baro_noise_m: float = 0.03
    acc_bias_rw: float = 0.02  # m/s^2 per sqrt(s)
    acc_noise: float = 0.05  # m/s^2 white
    noaid_timeout_s: float = 5.0  # EKF2_NOAID_TOUT
    lost_after_s: float = 1.5  # no fused fix for this long: GPS fusion stopped
    gate_m: float = 3.0  # position innovation gate floor, metres
    vel_gate_m_s: float = 1.5  # velocity innovation gate
    reset_after_s: float = 3.0  # continuous rejection before a reset
    req_eph_m: float = 3.0  # EKF2_REQ_EPH
    req_nsats: int = 6  # EKF2_REQ_NSATS
    att_noise_rad: float = math.radians(0.1)
    # Dead-reckoning growth of eph (1 sigma per axis of the error sources at the loss).
    dr_vel_sigma_m_s: float = 0.05
    dr_bias_sigma_m_s2: float = 0.04


@dataclass
class Estimator:
    """Estimated local NED position/velocity and validity flags. Not a ``state.VehicleState``
    on purpose: its own states are a filter's (biases, history, baro error); the controller
    gets a ``control.Estimate`` (a ``VehicleState``) built from it (``Simulation.estimate``)."""

    config: EstimatorConfig
    noise: Gaussian
    pn: float = 0.0
    pe: float = 0.0
    pd: float = 0.0
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    eph: float = 0.5
    epv: float = 0.8
    last_aiding_s: float = -1e9
    aided_once: bool = False
    rejecting_since: float | None = None
    vel_rejecting_since: float | None = None
    resets: int = 0
    last_reset_m: float = 0.0
    events: list[tuple[float, str, str]] = field(default_factory=list)
    _bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _bias_est: list[float] = field(default_factory=lambda: [0.0, 0.0])
    _history: deque[tuple[float, float, float, float, float]] = field(
        default_factory=lambda: deque(maxlen=1200)
    )
    _baro_err: float = 0.0
    _att_err: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _eph_at_loss: float = 0.5
    _state: str = "init"  # init, fusing, lost, invalid
    _reject_reason: str = ""
    _dt: float = math.nan  # the dt of the constants below (_step_constants)
    _sqrt_dt: float = 0.0
    _baro_a: float = 0.0
    _baro_k: float = 0.0
    _att_a: float = 0.0
    _att_k: float = 0.0

    def reset_to(self, n: float, e: float, d: float) -> None:
        self.pn, self.pe, self.pd = n, e, d
        self.vn = self.ve = self.vd = 0.0
        self._history.clear()

    # -- validity ------------------------------------------------------------------------------
    def dead_reckoning_s(self, t: float) -> float:
        return t - self.last_aiding_s

    def global_valid(self, t: float) -> bool:
        return self.aided_once and self.dead_reckoning_s(t) < self.config.noaid_timeout_s

    def aided(self, t: float) -> bool:
        """GPS is being fused (no gap longer than ``lost_after_s``)."""
        return self.aided_once and self.dead_reckoning_s(t) < self.config.lost_after_s

    def gps_ok(self, t: float) -> bool:
        """What the GPS health bit reports: fused recently and the position valid."""
        return self.aided(t) and self.global_valid(t)

    def dead_reckoning_eph(self, age_s: float) -> float:
        """eph after ``age_s`` of dead reckoning: the eph at the loss grown by the velocity
        error, the residual bias and the bias random walk (root-sum-square, horizontal)."""
        c = self.config
        a = max(0.0, age_s)
        vel = c.dr_vel_sigma_m_s * a
        bias = 0.5 * c.dr_bias_sigma_m_s2 * a * a
        walk = c.acc_bias_rw * a**2.5 / math.sqrt(20.0)
        axis = math.sqrt(vel * vel + bias * bias + walk * walk)
        return math.sqrt(self._eph_at_loss**2 + 2.0 * axis * axis)

    def _transition(self, t: float) -> None:
        """Queue 'lost' / 'invalid' as time passes without fusion (fusion events are queued in
        ``fuse_gps``)."""
        if self._state == "fusing" and not self.aided(t):
            self._state = "lost"
            why = self._reject_reason or "no GPS data"
            self.events.append((t, "lost", f"EKF: GPS fusion stopped ({why})"[:50]))
        if self._state == "lost" and not self.global_valid(t):
            self._state = "invalid"
            tout = self.config.noaid_timeout_s
            self.events.append((t, "invalid", f"EKF: position invalid, no aiding {tout:g} s"))

    # -- propagation ---------------------------------------------------------------------------
    def predict(self, t: float, dt: float, acc_ned: tuple[float, float, float], truth_d: float):
        """Integrate one step of measured acceleration; fuse the barometer."""
        c, noise = self.config, self.noise
        if dt != self._dt:
            self._step_constants(dt)
        sq = self._sqrt_dt
        b = self._bias
        b[0] += c.acc_bias_rw * sq * noise.standard_normal()
        b[1] += c.acc_bias_rw * sq * noise.standard_normal()
        b[2] += c.acc_bias_rw * sq * noise.standard_normal()
        be = self._bias_est
        an = acc_ned[0] + b[0] - be[0] + c.acc_noise * noise.standard_normal()
        ae = acc_ned[1] + b[1] - be[1] + c.acc_noise * noise.standard_normal()
        ad = acc_ned[2] + b[2] + c.acc_noise * noise.standard_normal()
        self.pn += self.vn * dt + 0.5 * an * dt * dt
        self.pe += self.ve * dt + 0.5 * ae * dt * dt
        self.pd += self.vd * dt + 0.5 * ad * dt * dt
        self.vn += an * dt
        self.ve += ae * dt
        self.vd += ad * dt
        # Barometer: slow Gauss-Markov error (tau 20 s) on the true height.
        self._baro_err = (
            self._baro_a * self._baro_err + self._baro_k * c.baro_noise_m * noise.standard_normal()
        )
        innov = truth_d + self._baro_err - self.pd
        w = c.baro_bw_rad_s
        self.pd += 2.0 * w * dt * innov
        self.vd += w * w * dt * innov
        self._history.append((t, self.pn, self.pe, self.vn, self.ve))
        if self.aided_once and not self.aided(t):
            self.eph = max(self.eph, self.dead_reckoning_eph(self.dead_reckoning_s(t)))
        if self._state in ("fusing", "lost"):
            self._transition(t)

    def _state_at(self, t_meas: float) -> tuple[float, float, float, float]:
        best = None
        for item in reversed(self._history):
            best = item
            if item[0] <= t_meas:
                break
        if best is None:
            return self.pn, self.pe, self.vn, self.ve
        return best[1], best[2], best[3], best[4]

    def _quality_failure(self, fix: GpsFix) -> str | None:
        c = self.config
        if fix.fix_type < 3:
            return "no 3D fix"
        if fix.satellites < c.req_nsats:
            return f"{fix.satellites} satellites"
        if fix.eph_m > c.req_eph_m:
            return f"eph {fix.eph_m:.1f} m"
        return None

    def fuse_gps(self, t: float, fix: GpsFix) -> str | None:
        """Correct with a fix; return 'reset', 'rejected' or None (fused). Transitions also go
        to ``events`` with a status text."""
        c = self.config
        quality = self._quality_failure(fix)
        if quality is not None:
            self._reject_reason = f"quality: {quality}"
            self.rejecting_since = None
            return "rejected"
        then_n, then_e, then_vn, then_ve = self._state_at(fix.t_meas)
        inn_n, inn_e = fix.n - then_n, fix.e - then_e
        inn = hypot(inn_n, inn_e)
        vinn_n, vinn_e = fix.vn - then_vn, fix.ve - then_ve
        vinn = hypot(vinn_n, vinn_e)
        # Fusion restarts (with a reset) after the data stopped or failed its quality checks;
        # fixes that keep failing the innovation gate are handled by the rejection timer.
        was_lost = self.aided_once and not self.aided(t) and self.rejecting_since is None
        if not self.aided_once or was_lost:
            # Fusion (re)starts: reset the horizontal state to GPS (EKF2 startGpsFusion).
            self._reset_horizontal(fix, with_velocity=not self.aided_once or vinn < c.vel_gate_m_s)
            event = "reset" if self.aided_once else None
            if event:
                self.events.append(
                    (t, "reset", f"EKF: GPS fusion resumed, reset {self.last_reset_m:.1f} m")
                )
            self._fused(t, fix, reset=True)
            return event
        gate = max(c.gate_m, 5.0 * hypot(self.eph, fix.eph_m))
        vel_ok = vinn <= c.vel_gate_m_s
        if vel_ok:  # velocity is fused on its own gate, even while the position is rejected
            self.vel_rejecting_since = None
            kv, kb = c.gps_vel_gain, c.bias_gain
            self.vn += kv * vinn_n
            self.ve += kv * vinn_e
            lim = c.bias_limit_m_s2
            be = self._bias_est
            be[0] = max(-lim, min(lim, be[0] - kb * vinn_n))
            be[1] = max(-lim, min(lim, be[1] - kb * vinn_e))
        else:
            if self.vel_rejecting_since is None:
                self.vel_rejecting_since = t
            if t - self.vel_rejecting_since >= c.reset_after_s:
                self.vn, self.ve = fix.vn, fix.ve
                self.vel_rejecting_since = None
        if inn > gate:
            if self.rejecting_since is None:
                self.rejecting_since = t
                self._reject_reason = f"innovation {inn:.1f} m"
            if t - self.rejecting_since >= c.reset_after_s:
                self._reset_horizontal(fix, with_velocity=vel_ok)
                self.events.append((t, "reset", f"EKF: position reset to GPS ({inn:.1f} m)"))
                self._fused(t, fix, reset=True)
                return "reset"
            return "rejected"
        kp = c.gps_pos_gain * min(1.0, (c.eph_ref_m / max(fix.eph_m, 1e-3)) ** 2)
        self.pn += kp * inn_n
        self.pe += kp * inn_e
        self._fused(t, fix, reset=False)
        return None

    def _fused(self, t: float, fix: GpsFix, reset: bool) -> None:
        self.rejecting_since = None
        self.aided_once = True
        self.last_aiding_s = t
        self._reject_reason = ""
        self._state = "fusing"
        if reset:
            self.eph = fix.eph_m
        else:
            self.eph = max(0.05, 0.9 * self.eph + 0.1 * fix.eph_m)
        self._eph_at_loss = self.eph
        self.epv = fix.epv_m

    def _reset_horizontal(self, fix: GpsFix, with_velocity: bool) -> None:
        self.resets += 1
        # Shift the whole delayed horizon by the innovation at the measurement time.
        then_n, then_e, _, _ = self._state_at(fix.t_meas)
        dn, de = fix.n - then_n, fix.e - then_e
        self.last_reset_m = hypot(dn, de)
        self.pn += dn
        self.pe += de
        if with_velocity:
            self.vn, self.ve = fix.vn, fix.ve
        self._history = deque(
            ((t, n + dn, e + de, vn, ve) for t, n, e, vn, ve in self._history), maxlen=1200
        )

    def attitude_error(self, dt: float) -> tuple[float, float, float]:
        """Small correlated roll/pitch/yaw estimate errors (rad), Gauss-Markov, tau 5 s."""
        if dt != self._dt:
            self._step_constants(dt)
        a = self._att_a
        k = self._att_k * self.config.att_noise_rad
        e, noise = self._att_err, self.noise
        e[0] = a * e[0] + k * noise.standard_normal()
        e[1] = a * e[1] + k * noise.standard_normal()
        e[2] = a * e[2] + k * noise.standard_normal()
        return e[0], e[1], e[2]

    def _step_constants(self, dt: float) -> None:
        """What ``predict`` and ``attitude_error`` compute from ``dt`` alone (the same every
        step): sqrt(dt) and the Gauss-Markov factors of the baro (tau 20 s) and attitude (5 s)
        errors."""
        self._dt, self._sqrt_dt = dt, math.sqrt(dt)
        a = math.exp(-dt / 20.0)
        self._baro_a, self._baro_k = a, math.sqrt(1 - a * a)
        a = math.exp(-dt / 5.0)
        self._att_a, self._att_k = a, math.sqrt(1 - a * a)
