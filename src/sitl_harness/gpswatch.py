"""The runner's GPS-loss detector and dead reckoner, one control period at a time.

The reported position is *lost* when MAVSDK says the global position is not OK (the GPS
health bit), the fix is below 3D, no position arrived for ``stale_s``, or the receiver's own
fixes (GPS_RAW_INT, stamped by the vehicle) moved differently from what their velocity
integrates to over ``window_s`` by more than ``max(inconsistency_m, 3 gps_noise) + 20 %`` (a
stuck or jumping fix). That check runs on the vehicle's timestamps only: a sample that reaches
the harness late (a stall of the harness itself) is no evidence of a bad fix.

While lost, the position is dead-reckoned from the last trusted one (for an inconsistent fix:
the one before the window) with the vehicle's own velocity estimate while it still arrives
(what the vehicle flies on too, whatever the runner commands: hover or continue), else with
the commanded velocity. One exception, also decided on the fixes: a *frozen* fix (it moved
less than half of what its own velocity says: a stuck receiver repeating position and
velocity) is fused by the vehicle's estimator, so the vehicle's velocity estimate is pulled
to the frozen one; then the velocity is the vehicle's measured attitude integrated through a
drag model (:class:`AirModel`, its wind learned from the trusted second before the window).
It is *regained* after ``regain_s`` of good, consistent reports that are within
``plausible_m`` of the dead reckoning, with a velocity within ``velocity_agree_m_s`` of the
fix's (an estimator that fused a frozen fix takes a while to let go of its velocity).
``update`` returns the transitions ("lost", "stale", "suspect", "regained"); ``n, e, vn, ve``
is what to fly on.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from typing import Any

Sample = tuple[float, ...]  # t, n, e, vn, ve (, an, ae: acceleration from attitude)
G = 9.80665


def tilt_accel(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float]:
    """Horizontal acceleration (m/s^2 north, east) of the thrust at this attitude, with thrust
    holding altitude (T/m = g / (cos roll cos pitch))."""
    r, p, y = math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)
    tp, tr = math.tan(p), math.tan(r) / math.cos(p)
    return -G * (math.cos(y) * tp + math.sin(y) * tr), -G * (math.sin(y) * tp - math.cos(y) * tr)


class AirModel:
    """Horizontal flight without a velocity measurement: ``v' = a(attitude) - c v + b``, with
    ``c`` the rotor-induced linear drag per unit mass of a multicopter of this size and ``b =
    c w`` the wind's share, learned from trusted samples as the mean of ``v' - a + c v``."""

    drag_per_s = 0.17  # ~0.25 N per m/s on 1.5 kg (measured on quadrotors of this size)
    learn_s = 2.0

    def __init__(self) -> None:
        self.bn = self.be = 0.0

    def learn(self, h: list[Sample]) -> None:
        """The wind term from ``h`` (trusted samples with attitude, oldest first)."""
        h = [s for s in h if s[0] >= h[-1][0] - self.learn_s] if h else []
        if len(h) < 5 or h[-1][0] - h[0][0] < 0.5 * self.learn_s:
            return
        span = h[-1][0] - h[0][0]
        c = self.drag_per_s
        mean = [sum(s[i] for s in h) / len(h) for i in (3, 4, 5, 6)]
        self.bn = (h[-1][3] - h[0][3]) / span - mean[2] + c * mean[0]
        self.be = (h[-1][4] - h[0][4]) / span - mean[3] + c * mean[1]

    def step(self, vn: float, ve: float, an: float, ae: float, dt: float) -> tuple[float, float]:
        c = self.drag_per_s
        return vn + (an - c * vn + self.bn) * dt, ve + (ae - c * ve + self.be) * dt


def _integrate(h: list[Sample]) -> tuple[float, float]:
    """Trapezoid integral of the samples' velocity over their times (m north, m east)."""
    n = e = 0.0
    for a, b in itertools.pairwise(h):
        step = b[0] - a[0]
        n += 0.5 * (a[3] + b[3]) * step
        e += 0.5 * (a[4] + b[4]) * step
    return n, e


class GpsWatch:
    """See the module docstring."""

    stale_s = 0.5
    window_s = 1.0
    inconsistency_m = 1.0
    regain_s = 1.0
    velocity_agree_m_s = 0.5  # to regain, the vehicle's velocity agrees with the fix's

    def __init__(self, frame: Any, noise_m: float = 0.0) -> None:
        self.frame = frame
        self.threshold_m = max(self.inconsistency_m, 3.0 * noise_m)
        self.hist: deque[Sample] = deque()  # the vehicle's estimate, at arrival (sim) time
        self.fixes: deque[Sample] = deque()  # the receiver's fixes, at their own stamps
        self.lost = False
        self.reason = ""
        self.fresh = False
        self.n = self.e = self.vn = self.ve = math.nan
        self.anchor_t = math.nan
        self.lost_since = math.nan
        self.lost_s = 0.0
        self.regain_jump_m = math.nan
        self.suspect_m = math.nan
        self._dr_t = math.nan
        self._good_since: float | None = None
        self._stale_logged = False
        self._suspect_logged = False
        self._last_pos_t = math.nan
        self._last_fix_t = math.nan
        self._fix_frozen = False
        self._was_old = False
        self.frozen = False  # the loss is a frozen fix: the vehicle's velocity is not trusted
        self.air = AirModel()

    def inconsistency(self) -> float:
        """The fixes' drift from their own velocity over the last ``window_s`` (of the
        vehicle's time), over the allowed; > 1 is a stuck or jumping fix."""
        h = self.fixes
        self._fix_frozen = False
        if len(h) < 3 or h[-1][0] - h[0][0] < self.window_s:
            return 0.0
        i0 = max(i for i, s in enumerate(h) if s[0] <= h[-1][0] - self.window_s)
        win = list(h)[i0:]
        integ_n, integ_e = _integrate(win)
        moved = math.hypot(win[-1][1] - win[0][1], win[-1][2] - win[0][2])
        err = math.hypot(win[-1][1] - win[0][1] - integ_n, win[-1][2] - win[0][2] - integ_e)
        self._fix_frozen = moved < 0.5 * math.hypot(integ_n, integ_e)
        return err / (self.threshold_m + 0.2 * math.hypot(integ_n, integ_e))

    def _record_fix(self, tel: Any) -> None:
        if not math.isfinite(tel.fix_t) or tel.fix_t == self._last_fix_t:
            return
        if self.fixes and tel.fix_t < self.fixes[-1][0]:
            self.fixes.clear()  # the vehicle's clock restarted
        self._last_fix_t = tel.fix_t
        if not (math.isfinite(tel.fix_lat) and tel.gps_fix >= 3):
            self.fixes.clear()  # no fix: nothing to compare across the gap
            return
        n, e, _ = self.frame.to_ned(tel.fix_lat, tel.fix_lon, 0.0)
        cog = math.radians(tel.fix_cog_deg)
        v = tel.fix_speed
        self.fixes.append((tel.fix_t, n, e, v * math.cos(cog), v * math.sin(cog)))
        while self.fixes[0][0] < tel.fix_t - self.window_s - 0.5:
            self.fixes.popleft()

    def update(
        self, tel: Any, t: float, vn_cmd: float, ve_cmd: float, newest: float | None = None
    ) -> list[str]:
        """One control period at sim time ``t``; ``newest``: sim time of the newest message from
        the vehicle (default ``t``). A position is stale when it is ``stale_s`` older than that
        on two periods in a row (the loop yields between them, so queued messages land)."""
        out: list[str] = []
        ref = t if newest is None else newest
        old = not math.isfinite(tel.position_t) or ref - tel.position_t > self.stale_s
        self.fresh = not (old and self._was_old)
        self._was_old = old
        if self.fresh and tel.position_t != self._last_pos_t and math.isfinite(tel.lat):
            self._last_pos_t = tel.position_t
            n, e, _ = self.frame.to_ned(tel.lat, tel.lon, 0.0)
            an, ae = tilt_accel(tel.roll_deg, tel.pitch_deg, tel.yaw_deg)
            self.hist.append((tel.position_t, n, e, tel.vn, tel.ve, an, ae))
            keep = self.window_s + AirModel.learn_s + 0.5
            while self.hist and self.hist[0][0] < tel.position_t - keep:
                self.hist.popleft()
        self._record_fix(tel)
        ratio = self.inconsistency()
        if not tel.global_position_ok:
            reason = "GPS unhealthy"
        elif tel.gps_fix < 3:
            reason = "no 3D fix"
        elif not self.fresh:
            reason = "stale position"
        elif ratio > 1.0:
            reason = f"fix inconsistent with its velocity (x{ratio:.1f})"
        else:
            reason = ""
        if self.lost and not reason and self.fixes:
            fix = self.fixes[-1]
            if math.hypot(tel.vn - fix[3], tel.ve - fix[4]) > self.velocity_agree_m_s:
                reason = "velocity estimate off the fix's"  # not regained on it yet
        if not self.lost and reason:
            self.lost, self.reason, self.lost_since = True, reason, t
            self._good_since = None
            self._stale_logged = self._suspect_logged = False
            inconsistent = reason.startswith("fix inconsistent")
            self.frozen = inconsistent and self._fix_frozen
            self._anchor(tel, t, before_window=inconsistent)
            out.append("lost")
        elif self.lost:
            self._dead_reckon(t, vn_cmd, ve_cmd, tel)
            if not self.fresh and not self._stale_logged:
                self._stale_logged = True
                out.append("stale")
            if reason:
                self._good_since = None
            else:
                self._good_since = t if self._good_since is None else self._good_since
                rn, re, _ = self.frame.to_ned(tel.lat, tel.lon, 0.0)
                jump = math.hypot(rn - self.n, re - self.e)
                plausible = jump <= self.plausible_m(t - self.lost_since)
                if not plausible and not self._suspect_logged:
                    self._suspect_logged = True
                    self.suspect_m = jump
                    out.append("suspect")
                if plausible and t - self._good_since >= self.regain_s:
                    self.regain_jump_m = jump
                    self.lost_s = t - self.lost_since
                    self.lost = False
                    out.append("regained")
        if not self.lost:
            self._report(tel)
        return out

    @staticmethod
    def plausible_m(lost_s: float) -> float:
        """How far the vehicle's position may be from the dead reckoning, ``lost_s`` into a
        loss, for tracking to resume on it (a generous bound on dead-reckoning error). A report
        farther away (e.g. the estimator reset to a jumped fix) is waited out."""
        return 1.5 + 0.2 * lost_s + 0.08 * lost_s * lost_s

    def _report(self, tel: Any) -> None:
        n, e, _ = self.frame.to_ned(tel.lat, tel.lon, 0.0)
        self.n, self.e, self.vn, self.ve = n, e, tel.vn, tel.ve

    def _anchor(self, tel: Any, t: float, before_window: bool) -> None:
        """Start dead reckoning from the last trusted report."""
        h = list(self.hist)
        if not h:  # nothing fresh since tracking began: the last report, however old
            if not math.isfinite(self.n) and math.isfinite(tel.lat):
                self._report(tel)
            self._dr_t = t
            self.anchor_t = t
            return
        if before_window:
            k = max((i for i, s in enumerate(h) if s[0] <= h[-1][0] - self.window_s), default=0)
        else:
            k = len(h) - 1
        self.anchor_t, self.n, self.e, self.vn, self.ve = h[k][:5]
        if self.frozen:  # replay the attitudes since, through the air model
            self.air.learn(h[: k + 1])
            for a, b in itertools.pairwise(h[k:]):
                self._coast(b[0] - a[0], a[5], a[6])
        else:  # replay the reports since
            dn, de = _integrate(h[k:])
            self.n, self.e, self.vn, self.ve = self.n + dn, self.e + de, h[-1][3], h[-1][4]
        self._dr_t = h[-1][0]
        self._dead_reckon(t, math.nan, math.nan, None)

    def _coast(self, dt: float, an: float, ae: float) -> None:
        """Advance the dead reckoning ``dt`` through the air model at acceleration ``a``."""
        vn, ve = self.air.step(self.vn, self.ve, an, ae, dt)
        self.n += 0.5 * (self.vn + vn) * dt
        self.e += 0.5 * (self.ve + ve) * dt
        self.vn, self.ve = vn, ve

    def _dead_reckon(self, t: float, vn_cmd: float, ve_cmd: float, tel: Any) -> None:
        step = max(0.0, t - self._dr_t) if math.isfinite(self._dr_t) else 0.0
        self._dr_t = t
        if self.frozen and self.fresh and tel is not None and math.isfinite(self.vn):
            self._coast(step, *tilt_accel(tel.roll_deg, tel.pitch_deg, tel.yaw_deg))
            return
        # The vehicle's velocity estimate while it arrives (measured, and what the vehicle
        # flies on), else the setpoint.
        if self.fresh and self.hist:
            self.vn, self.ve = self.hist[-1][3], self.hist[-1][4]
        elif math.isfinite(vn_cmd):
            self.vn, self.ve = vn_cmd, ve_cmd
        if math.isfinite(self.vn):
            self.n += self.vn * step
            self.e += self.ve * step
