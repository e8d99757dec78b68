"""Sensors: a GPS receiver with Gauss-Markov error, latency, and a fault model (sim time).

Fault kinds (issue: GPS dropout): ``off`` (no fix), ``stuck`` (frozen fix), ``jump`` (a
position step), ``drift`` (a slow walk-off, as spoofing would), ``degraded`` (growing eph,
fewer satellites, 2D fix), ``intermittent`` (on/off flapping), ``slow`` (rate drop),
``delayed`` (extra latency).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, replace
from enum import StrEnum


class GpsFaultKind(StrEnum):
    OFF = "off"
    STUCK = "stuck"
    JUMP = "jump"
    DRIFT = "drift"
    DEGRADED = "degraded"
    INTERMITTENT = "intermittent"
    SLOW = "slow"
    DELAYED = "delayed"


@dataclass
class GpsFault:
    """An active GPS fault. ``params`` holds kind-specific knobs (see ``GpsSensor``)."""

    kind: GpsFaultKind
    since_s: float
    jump_m: float = 5.0
    jump_bearing_deg: float = 90.0
    drift_m_s: float = 0.5
    drift_bearing_deg: float = 90.0
    period_s: float = 2.0  # intermittent: on/off period
    duty: float = 0.5  # intermittent: fraction of the period with GPS on
    rate_hz: float = 1.0  # slow
    delay_s: float = 1.0  # delayed: extra latency
    eph_growth_m_s: float = 1.0  # degraded


@dataclass
class GpsFix:
    """One receiver output, NED metres about the origin (the link converts to lat/lon)."""

    t_meas: float
    n: float
    e: float
    d: float
    vn: float
    ve: float
    vd: float
    fix_type: int  # GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D
    satellites: int
    eph_m: float
    epv_m: float


@dataclass
class GpsConfig:
    noise_m: float = 0.05
    noise_tau_s: float = 30.0
    rate_hz: float = 10.0
    latency_s: float = 0.1
    satellites: int = 16
    vel_noise_m_s: float = 0.03


@dataclass
class GpsSensor:
    """Samples truth at ``rate_hz``; a sample is published ``latency_s`` after it is taken."""

    config: GpsConfig
    rng: random.Random
    fault: GpsFault | None = None
    _bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _next_sample: float = 0.0
    _pending: deque[tuple[float, GpsFix]] = field(default_factory=deque)
    _last_good: GpsFix | None = None
    last_output: GpsFix | None = None
    fault_offset: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def set_fault(self, fault: GpsFault | None) -> None:
        self.fault = fault
        if fault is None:
            self.fault_offset = [0.0, 0.0]

    def _sample(self, t: float, truth: tuple[float, ...], dt: float) -> GpsFix:
        c = self.config
        # First-order Gauss-Markov error, exact discretisation; vertical 1.5x horizontal.
        a = math.exp(-dt / c.noise_tau_s)
        k = math.sqrt(1.0 - a * a)
        sig = (c.noise_m, c.noise_m, 1.5 * c.noise_m)
        for i in range(3):
            self._bias[i] = a * self._bias[i] + k * sig[i] * self.rng.gauss(0.0, 1.0)
        n, e, d, vn, ve, vd = truth
        vs = c.vel_noise_m_s
        eph = max(0.01, 1.5 * c.noise_m + 0.3)
        return GpsFix(
            t,
            n + self._bias[0],
            e + self._bias[1],
            d + self._bias[2],
            vn + vs * self.rng.gauss(0.0, 1.0),
            ve + vs * self.rng.gauss(0.0, 1.0),
            vd + vs * self.rng.gauss(0.0, 1.0),
            3,
            c.satellites,
            eph,
            1.5 * eph,
        )

    def step(self, t: float, truth: tuple[float, ...]) -> GpsFix | None:
        """Advance to sim time ``t``; return a fix that became available now, if any."""
        c = self.config
        f = self.fault
        rate = c.rate_hz if f is None or f.kind != GpsFaultKind.SLOW else min(f.rate_hz, c.rate_hz)
        if t + 1e-9 >= self._next_sample:
            period = 1.0 / rate
            self._next_sample = max(self._next_sample + period, t + 0.5 * period)
            fix = self._apply_fault(t, self._sample(t, truth, period))
            if fix is not None:
                latency = c.latency_s + (f.delay_s if f and f.kind == GpsFaultKind.DELAYED else 0)
                self._pending.append((t + latency, fix))
        out = None
        while self._pending and self._pending[0][0] <= t + 1e-9:
            out = self._pending.popleft()[1]
        if out is not None:
            self.last_output = out
        elif self._is_off(t):
            self.last_output = None
        return out

    def _is_off(self, t: float) -> bool:
        f = self.fault
        if f is None:
            return False
        if f.kind == GpsFaultKind.OFF:
            return True
        if f.kind == GpsFaultKind.INTERMITTENT:
            phase = ((t - f.since_s) % f.period_s) / f.period_s
            return phase >= f.duty
        return False

    def _apply_fault(self, t: float, fix: GpsFix) -> GpsFix | None:
        f = self.fault
        if f is None:
            self._last_good = fix
            return fix
        age = t - f.since_s
        if self._is_off(t):
            return None
        if f.kind == GpsFaultKind.STUCK:
            held = self._last_good or fix
            return replace(held, t_meas=t)
        if f.kind == GpsFaultKind.JUMP:
            b = math.radians(f.jump_bearing_deg)
            self.fault_offset = [f.jump_m * math.cos(b), f.jump_m * math.sin(b)]
        elif f.kind == GpsFaultKind.DRIFT:
            b = math.radians(f.drift_bearing_deg)
            self.fault_offset = [f.drift_m_s * age * math.cos(b), f.drift_m_s * age * math.sin(b)]
            fix = replace(
                fix, vn=fix.vn + f.drift_m_s * math.cos(b), ve=fix.ve + f.drift_m_s * math.sin(b)
            )
        elif f.kind == GpsFaultKind.DEGRADED:
            grow = f.eph_growth_m_s * age
            sats = max(3, self.config.satellites - int(age))
            extra = grow / 3.0
            fix = replace(
                fix,
                n=fix.n + extra * self.rng.gauss(0.0, 1.0),
                e=fix.e + extra * self.rng.gauss(0.0, 1.0),
                eph_m=fix.eph_m + grow,
                epv_m=fix.epv_m + 2 * grow,
                satellites=sats,
                fix_type=2 if sats < 6 else 3,
            )
        if self.fault_offset != [0.0, 0.0]:
            fix = replace(fix, n=fix.n + self.fault_offset[0], e=fix.e + self.fault_offset[1])
        return fix
