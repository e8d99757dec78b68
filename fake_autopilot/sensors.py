"""Sensors: a GPS receiver with Gauss-Markov error, latency, and a fault model (sim time).

Fault kinds (issue: GPS dropout), each with its knobs (``GpsFault`` fields, ``FAULT_KNOBS``):

* ``off``: no fix at all (dropout): GPS_RAW_INT reports no fix and 0 satellites;
* ``stuck``: the receiver repeats its last good fix (position *and* velocity), freshly stamped;
* ``jump``: the position steps by ``jump_m`` towards ``jump_bearing_deg`` (from north);
* ``drift``: the position walks off at ``drift_m_s`` towards ``drift_bearing_deg``, with a
  matching velocity offset, as spoofing would (consistent, so an estimator cannot tell);
* ``degraded``: eph grows by ``eph_growth_m_s`` per second with matching extra noise, one
  satellite is lost per second (down to 3), and the fix drops to 2D below 6 satellites;
* ``intermittent``: on/off flapping, on for ``duty`` of every ``period_s``;
* ``slow``: the output rate drops to ``rate_hz``;
* ``delayed``: ``delay_s`` of extra latency.

Every fix carries ``t_meas``, the time the estimator *assumes* it was measured: its arrival
minus the receiver's nominal latency (EKF2_GPS_DELAY), as a real driver stamps fixes on
reception. So an extra delay is invisible to the estimator, as it is on a real vehicle;
``t_sample`` is when the fix was really taken (for tests and analysis), ``t_received`` when
the receiver output it (GPS_RAW_INT's ``time_usec``, as PX4 stamps it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields, replace
from enum import StrEnum
from typing import Any

from .floats import isfinite
from .noise import Gaussian


class GpsFaultKind(StrEnum):
    OFF = "off"
    STUCK = "stuck"
    JUMP = "jump"
    DRIFT = "drift"
    DEGRADED = "degraded"
    INTERMITTENT = "intermittent"
    SLOW = "slow"
    DELAYED = "delayed"


class FaultError(ValueError):
    """A fault specification (kind, knob or value) is not acceptable."""


# Knobs each kind reads, with their allowed ranges (inclusive).
FAULT_KNOBS: dict[GpsFaultKind, dict[str, tuple[float, float]]] = {
    GpsFaultKind.OFF: {},
    GpsFaultKind.STUCK: {},
    GpsFaultKind.JUMP: {"jump_m": (0.0, 1000.0), "jump_bearing_deg": (-360.0, 360.0)},
    GpsFaultKind.DRIFT: {"drift_m_s": (0.0, 20.0), "drift_bearing_deg": (-360.0, 360.0)},
    GpsFaultKind.DEGRADED: {"eph_growth_m_s": (0.0, 100.0)},
    GpsFaultKind.INTERMITTENT: {"period_s": (0.05, 600.0), "duty": (0.0, 1.0)},
    GpsFaultKind.SLOW: {"rate_hz": (0.05, 100.0)},
    GpsFaultKind.DELAYED: {"delay_s": (0.0, 10.0)},
}


@dataclass
class GpsFault:
    """An active GPS fault, started at sim time ``since_s``; knobs per kind (module doc)."""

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

    @classmethod
    def from_spec(cls, kind: str, since_s: float, **knobs: Any) -> GpsFault:
        """Validated construction: an unknown kind, a knob the kind does not read, or a value
        that is not a finite number in range raises :class:`FaultError`."""
        try:
            k = GpsFaultKind(kind)
        except ValueError:
            known = ", ".join(x.value for x in GpsFaultKind)
            raise FaultError(f"unknown GPS fault kind {kind!r} (known: {known})") from None
        allowed = FAULT_KNOBS[k]
        values: dict[str, float] = {}
        for name, value in knobs.items():
            if name not in allowed:
                ok = ", ".join(allowed) or "none"
                raise FaultError(f"{k.value}: unknown knob {name!r} (this kind reads: {ok})")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise FaultError(f"{k.value}: {name} must be a number, got {value!r}")
            lo, hi = allowed[name]
            if not (isfinite(value) and lo <= value <= hi):
                raise FaultError(f"{k.value}: {name} = {value!r} outside [{lo:g}, {hi:g}]")
            values[name] = float(value)
        return cls(k, float(since_s), **values)

    def knobs(self) -> dict[str, float]:
        """The knobs this kind reads, with their values."""
        names = FAULT_KNOBS[self.kind]
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in names}


@dataclass
class GpsFix:
    """One receiver output, NED metres about the origin (the link converts to lat/lon)."""

    t_meas: float  # when the estimator assumes it was measured (arrival - nominal latency)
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
    t_sample: float = math.nan  # when it was really taken
    t_received: float = math.nan  # when the receiver output it (GPS_RAW_INT.time_usec, as PX4)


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
    noise: Gaussian
    fault: GpsFault | None = None
    _bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _next_sample: float = 0.0
    _pending: deque[tuple[float, GpsFix]] = field(default_factory=deque)
    _last_good: GpsFix | None = None
    last_output: GpsFix | None = None
    fault_offset: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def set_fault(self, fault: GpsFault | None) -> None:
        """Start (or replace, or with None clear) the active fault. A jump or drift offset
        belongs to the fault that made it: it goes with it."""
        self.fault = fault
        self.fault_offset = [0.0, 0.0]

    def _sample(self, t: float, truth: tuple[float, ...], dt: float) -> GpsFix:
        c = self.config
        # First-order Gauss-Markov error, exact discretisation; vertical 1.5x horizontal.
        a = math.exp(-dt / c.noise_tau_s)
        k = math.sqrt(1.0 - a * a)
        sig = (c.noise_m, c.noise_m, 1.5 * c.noise_m)
        for i in range(3):
            self._bias[i] = a * self._bias[i] + k * sig[i] * self.noise.standard_normal()
        n, e, d, vn, ve, vd = truth
        vs = c.vel_noise_m_s
        eph = max(0.01, 1.5 * c.noise_m + 0.3)
        return GpsFix(
            t,
            n + self._bias[0],
            e + self._bias[1],
            d + self._bias[2],
            vn + vs * self.noise.standard_normal(),
            ve + vs * self.noise.standard_normal(),
            vd + vs * self.noise.standard_normal(),
            3,
            c.satellites,
            eph,
            1.5 * eph,
            t,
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
                delayed = f is not None and f.kind == GpsFaultKind.DELAYED
                latency = c.latency_s + (f.delay_s if f is not None and delayed else 0.0)
                self._pending.append((t + latency, fix))
        out = None
        while self._pending and self._pending[0][0] <= t + 1e-9:
            out = self._pending.popleft()[1]
        if out is not None:
            # Stamped on reception, as a driver does: arrival minus the nominal latency.
            out = replace(out, t_meas=t - c.latency_s, t_received=t)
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
                n=fix.n + extra * self.noise.standard_normal(),
                e=fix.e + extra * self.noise.standard_normal(),
                eph_m=fix.eph_m + grow,
                epv_m=fix.epv_m + 2 * grow,
                satellites=sats,
                fix_type=2 if sats < 6 else 3,
            )
        else:  # intermittent (while on), slow, delayed: the fix itself is good
            self._last_good = fix
        if self.fault_offset != [0.0, 0.0]:
            fix = replace(fix, n=fix.n + self.fault_offset[0], e=fix.e + self.fault_offset[1])
        return fix


# -- the sim-time fault timeline (``--faults`` JSON, ``AutopilotConfig.faults``) ---------------

LINK_FAULT_KNOBS: dict[str, dict[str, tuple[float, float]]] = {
    "link_outage": {},
    "link_degraded": {
        "loss_pct": (0.0, 100.0),
        "uplink_loss_pct": (0.0, 100.0),
        "latency_s": (0.0, 5.0),
        "jitter_s": (0.0, 5.0),
    },
}


@dataclass(frozen=True)
class TimelineEntry:
    """One timed fault: a GPS kind (``GpsFaultKind``) or a link kind (``LINK_FAULT_KNOBS``),
    from ``at_s`` for ``duration_s`` sim seconds (0: a GPS fault stays until cleared)."""

    kind: str
    at_s: float
    duration_s: float
    knobs: dict[str, float]

    @property
    def is_link(self) -> bool:
        return self.kind in LINK_FAULT_KNOBS

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s if self.duration_s > 0 else math.inf

    def gps_fault(self) -> GpsFault:
        return GpsFault.from_spec(self.kind, self.at_s, **self.knobs)


def _number(where: str, name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FaultError(f"{where}: {name} must be a number, got {value!r}")
    if not (isfinite(value) and lo <= value <= hi):
        raise FaultError(f"{where}: {name} = {value!r} outside [{lo:g}, {hi:g}]")
    return float(value)


def parse_timeline(raw: Any) -> list[TimelineEntry]:
    """Validate a timeline: a list of ``{kind, at_s, duration_s, <knobs>}``. Raises
    :class:`FaultError` naming the entry (``faults[2]: ...``)."""
    if not isinstance(raw, list):
        raise FaultError(f"faults: expected a list of entries, got {type(raw).__name__}")
    out = []
    for i, item in enumerate(raw):
        where = f"faults[{i}]"
        if not isinstance(item, dict):
            raise FaultError(f"{where}: expected an object, got {type(item).__name__}")
        spec = dict(item)
        kind = spec.pop("kind", None)
        if not isinstance(kind, str):
            raise FaultError(f"{where}: kind: missing or not a string")
        at_s = _number(where, "at_s", spec.pop("at_s", None), 0.0, 1e6)
        duration = _number(where, "duration_s", spec.pop("duration_s", 0.0), 0.0, 1e6)
        if kind in LINK_FAULT_KNOBS:
            allowed = LINK_FAULT_KNOBS[kind]
            knobs = {}
            for name, value in spec.items():
                if name not in allowed:
                    ok = ", ".join(allowed) or "none"
                    raise FaultError(f"{where}: {kind}: unknown knob {name!r} (reads: {ok})")
                knobs[name] = _number(where, name, value, *allowed[name])
            entry = TimelineEntry(kind, at_s, duration, knobs)
        else:
            try:
                fault = GpsFault.from_spec(kind, at_s, **spec)
            except FaultError as e:
                raise FaultError(f"{where}: {e}") from None
            entry = TimelineEntry(kind, at_s, duration, fault.knobs())
        out.append(entry)
    return out
