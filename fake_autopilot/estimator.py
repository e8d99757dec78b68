"""A small EKF2-like position estimator: what the fake publishes is this estimate, not truth.

It integrates accelerometer readings (truth acceleration plus a random-walk bias) and corrects
with delayed GPS fixes against the state at measurement time (a delayed-horizon, like EKF2).
Without GPS it dead-reckons: the error grows with the bias and eph grows with it; after
``EKF2_NOAID_TOUT`` the global position is declared invalid. A fix far outside the innovation
gate is rejected; after ``reset_after_s`` of rejections, or when GPS returns after a dropout
with a large innovation, the estimate is reset to GPS (a reset jump), as EKF2 does.
Altitude comes from a barometer-like measurement and stays valid without GPS.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field

from .sensors import GpsFix


@dataclass
class EstimatorConfig:
    gps_pos_gain: float = 0.25  # per fix, horizontal position
    gps_vel_gain: float = 0.35  # per fix, horizontal velocity
    baro_bw_rad_s: float = 2.0  # second-order complementary filter bandwidth
    baro_noise_m: float = 0.03
    acc_bias_rw: float = 0.02  # m/s^2 per sqrt(s)
    acc_noise: float = 0.05  # m/s^2 white
    noaid_timeout_s: float = 5.0
    gate_m: float = 3.0  # innovation gate floor, metres
    reset_after_s: float = 3.0  # continuous rejection before a reset
    att_noise_rad: float = math.radians(0.1)


@dataclass
class Estimator:
    """Estimated local NED position/velocity and validity flags."""

    config: EstimatorConfig
    rng: random.Random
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
    resets: int = 0
    _bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _history: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=1200))
    _baro_err: float = 0.0
    _att_err: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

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
        return self.dead_reckoning_s(t) < 0.5

    # -- propagation ---------------------------------------------------------------------------
    def predict(self, t: float, dt: float, acc_ned: tuple[float, float, float], truth_d: float):
        """Integrate one step of measured acceleration; fuse the barometer."""
        c, rng = self.config, self.rng
        sq = math.sqrt(dt)
        b = self._bias
        for i in range(3):
            b[i] += c.acc_bias_rw * sq * rng.gauss(0.0, 1.0)
        an = acc_ned[0] + b[0] + c.acc_noise * rng.gauss(0.0, 1.0)
        ae = acc_ned[1] + b[1] + c.acc_noise * rng.gauss(0.0, 1.0)
        ad = acc_ned[2] + b[2] + c.acc_noise * rng.gauss(0.0, 1.0)
        self.pn += self.vn * dt + 0.5 * an * dt * dt
        self.pe += self.ve * dt + 0.5 * ae * dt * dt
        self.pd += self.vd * dt + 0.5 * ad * dt * dt
        self.vn += an * dt
        self.ve += ae * dt
        self.vd += ad * dt
        # Barometer: slow Gauss-Markov error (tau 20 s) on the true height.
        a = math.exp(-dt / 20.0)
        self._baro_err = a * self._baro_err + math.sqrt(1 - a * a) * c.baro_noise_m * rng.gauss(
            0.0, 1.0
        )
        innov = truth_d + self._baro_err - self.pd
        w = c.baro_bw_rad_s
        self.pd += 2.0 * w * dt * innov
        self.vd += w * w * dt * innov
        self._history.append((t, self.pn, self.pe))
        if not self.aided(t):
            # Dead reckoning: uncertainty grows like the double-integrated bias walk.
            age = self.dead_reckoning_s(t) if self.aided_once else 0.0
            self.eph = max(self.eph, 0.3 + 0.5 * c.acc_bias_rw * age**2.5 + 0.05 * age)

    def _state_at(self, t_meas: float) -> tuple[float, float]:
        best = None
        for item in reversed(self._history):
            best = item
            if item[0] <= t_meas:
                break
        if best is None:
            return self.pn, self.pe
        return best[1], best[2]

    def fuse_gps(self, t: float, fix: GpsFix) -> str | None:
        """Correct with a fix; return an event name ('reset', 'rejected', 'recovered') or None."""
        c = self.config
        if fix.fix_type < 3:
            return "rejected"
        then_n, then_e = self._state_at(fix.t_meas)
        inn_n, inn_e = fix.n - then_n, fix.e - then_e
        inn = math.hypot(inn_n, inn_e)
        was_lost = self.aided_once and not self.aided(t)
        gate = max(c.gate_m, 5.0 * fix.eph_m)
        event = None
        if not self.aided_once or (was_lost and inn > gate):
            self._reset_horizontal(fix)
            event = "reset" if self.aided_once else None
        elif inn > gate:
            if self.rejecting_since is None:
                self.rejecting_since = t
            if t - self.rejecting_since < c.reset_after_s:
                return "rejected"
            self._reset_horizontal(fix)
            event = "reset"
        else:
            kp, kv = c.gps_pos_gain, c.gps_vel_gain
            self.pn += kp * inn_n
            self.pe += kp * inn_e
            self.vn += kv * (fix.vn - self.vn)
            self.ve += kv * (fix.ve - self.ve)
            if was_lost:
                event = "recovered"
        self.rejecting_since = None
        self.aided_once = True
        self.last_aiding_s = t
        self.eph = max(0.05, 0.9 * self.eph + 0.1 * fix.eph_m) if event is None else fix.eph_m
        self.epv = fix.epv_m
        return event

    def _reset_horizontal(self, fix: GpsFix) -> None:
        self.resets += 1
        dn, de = fix.n - self.pn, fix.e - self.pe
        self.pn, self.pe = fix.n, fix.e
        self.vn, self.ve = fix.vn, fix.ve
        self._history = deque(((t, n + dn, e + de) for t, n, e in self._history), maxlen=1200)

    def attitude_error(self, dt: float) -> tuple[float, float, float]:
        """Small correlated roll/pitch/yaw estimate errors (rad), Gauss-Markov, tau 5 s."""
        a = math.exp(-dt / 5.0)
        k = math.sqrt(1 - a * a) * self.config.att_noise_rad
        e = self._att_err
        for i in range(3):
            e[i] = a * e[i] + k * self.rng.gauss(0.0, 1.0)
        return e[0], e[1], e[2]
