"""The fake autopilot's GPS fault model, estimator and fault timeline, without a network peer.

The receiver and the estimator are driven directly with a known truth (straight flight at
2 m/s, or a gentle weave), so every fault's effect can be checked against the numbers it
should produce. The timeline and MAV_CMD_INJECT_FAILURE are checked on an in-process
``FakeAutopilot`` stepped by hand.
"""

from __future__ import annotations

import csv
import itertools
import math
import random
import statistics

import pytest

from fake_autopilot.autopilot import AutopilotConfig, FakeAutopilot
from fake_autopilot.estimator import Estimator, EstimatorConfig
from fake_autopilot.link import LinkFaults, LinkWindow
from fake_autopilot.noise import Gaussian
from fake_autopilot.sensors import (
    FaultError,
    GpsConfig,
    GpsFault,
    GpsFaultKind,
    GpsSensor,
    parse_timeline,
)

DT = 0.004


class Flight:
    """Truth flying at constant velocity (plus an optional acceleration profile), a receiver and
    an estimator, stepped at the fake's physics rate."""

    def __init__(self, seed: int = 1, v=(2.0, 0.0), acc=None, gps: GpsConfig | None = None):
        noise = Gaussian(random.Random(seed))
        self.gps = GpsSensor(gps or GpsConfig(noise_m=0.02, noise_tau_s=1.0), noise)
        self.est = Estimator(EstimatorConfig(), noise)
        self.t = 0.0
        self.n = self.e = 0.0
        self.vn, self.ve = v
        self.acc = acc
        self.fixes: list = []
        self.events: list[tuple[float, str, str]] = []

    def run_until(self, t_end: float, each=None) -> None:
        while self.t < t_end - 1e-9:
            a = self.acc(self.t) if self.acc else (0.0, 0.0)
            self.vn += a[0] * DT
            self.ve += a[1] * DT
            self.n += self.vn * DT
            self.e += self.ve * DT
            self.t += DT
            fix = self.gps.step(self.t, (self.n, self.e, -5.0, self.vn, self.ve, 0.0))
            self.est.predict(self.t, DT, (a[0], a[1], 0.0), -5.0)
            if fix is not None:
                self.fixes.append((self.t, fix, (self.n, self.e)))
                self.est.fuse_gps(self.t, fix)
            self.events.extend(self.est.events)
            self.est.events.clear()
            if each:
                each(self)

    def fault(self, kind: str, **knobs) -> None:
        self.gps.set_fault(GpsFault.from_spec(kind, self.t, **knobs))

    def clear(self) -> None:
        self.gps.set_fault(None)

    @property
    def error_m(self) -> float:
        return math.hypot(self.est.pn - self.n, self.est.pe - self.e)

    def event_kinds(self) -> list[str]:
        return [k for _, k, _ in self.events]


def fixes_between(f: Flight, t0: float, t1: float):
    return [(t, fix, truth) for t, fix, truth in f.fixes if t0 <= t < t1]


# -- the receiver, kind by kind ---------------------------------------------------------------


def test_nominal_receiver_rate_latency_and_stamp():
    f = Flight()
    f.run_until(5.0)
    got = fixes_between(f, 1.0, 5.0)
    assert 39 <= len(got) <= 41  # 10 Hz
    for t, fix, _ in got:
        assert fix.fix_type == 3 and fix.satellites == 16
        assert t - fix.t_sample == pytest.approx(0.1, abs=DT * 1.5)  # 0.1 s latency
        assert fix.t_meas == pytest.approx(t - 0.1, abs=1e-9)  # stamped on arrival - nominal
        assert fix.t_received == t  # GPS_RAW_INT.time_usec


def test_off_no_fix_then_back():
    f = Flight()
    f.run_until(10.0)
    f.fault("off")
    f.run_until(10.2)  # what was in flight (0.1 s latency) has arrived
    assert f.gps.last_output is None
    f.run_until(13.0)
    assert fixes_between(f, 10.15, 13.0) == []
    f.clear()
    f.run_until(14.0)
    assert len(fixes_between(f, 13.0, 14.0)) >= 8
    assert f.gps.last_output is not None and f.gps.last_output.fix_type == 3


def test_stuck_repeats_the_last_good_fix_freshly_stamped():
    f = Flight()
    f.run_until(10.0)
    f.fault("stuck")
    f.run_until(13.0)
    last_good = fixes_between(f, 10.0, 10.15)[-1][1]  # the last one sampled before the fault
    assert last_good.t_sample < 10.0
    stuck = fixes_between(f, 10.15, 13.0)
    assert len(stuck) >= 25
    for t, fix, _ in stuck:
        assert (fix.n, fix.e, fix.vn, fix.ve) == (
            last_good.n,
            last_good.e,
            last_good.vn,
            last_good.ve,
        )
        assert fix.t_meas == pytest.approx(t - 0.1)  # looks fresh
    assert stuck[-1][2][0] - last_good.n > 5.0  # while the vehicle flew on


@pytest.mark.parametrize("bearing", [0.0, 90.0, 225.0])
def test_jump_steps_by_jump_m_towards_the_bearing(bearing):
    f = Flight()
    f.run_until(10.0)
    f.fault("jump", jump_m=7.0, jump_bearing_deg=bearing)
    f.run_until(12.0)
    offs = [(fix.n - tr[0], fix.e - tr[1]) for _, fix, tr in fixes_between(f, 10.2, 12.0)]
    dn = statistics.mean(o[0] for o in offs) + 0.1 * 2.0  # the fix is 0.1 s old at 2 m/s
    de = statistics.mean(o[1] for o in offs)
    b = math.radians(bearing)
    assert dn == pytest.approx(7.0 * math.cos(b), abs=0.15)
    assert de == pytest.approx(7.0 * math.sin(b), abs=0.15)
    f.clear()
    f.run_until(13.0)
    _, fix, tr = f.fixes[-1]
    assert math.hypot(fix.n - tr[0] + 0.2, fix.e - tr[1]) < 0.2  # the offset went with it


def test_drift_walks_off_at_the_rate_with_a_matching_velocity():
    f = Flight(v=(0.0, 0.0))
    f.run_until(10.0)
    f.fault("drift", drift_m_s=0.5, drift_bearing_deg=90.0)
    f.run_until(16.0)
    _, fix, tr = f.fixes[-1]
    age = fix.t_sample - 10.0
    assert fix.e - tr[1] == pytest.approx(0.5 * age, abs=0.15)
    assert fix.ve == pytest.approx(0.5, abs=0.15)  # consistent: spoofing-like
    # ... and the estimator follows it without complaint (no event, still healthy).
    assert f.est.pe - f.e == pytest.approx(0.5 * age, abs=0.6)
    assert f.est.gps_ok(f.t) and "lost" not in f.event_kinds()


def test_degraded_grows_eph_loses_satellites_and_drops_to_2d():
    f = Flight()
    f.run_until(10.0)
    f.fault("degraded", eph_growth_m_s=0.5)
    f.run_until(25.0)
    seq = fixes_between(f, 10.2, 25.0)
    ephs = [fix.eph_m for _, fix, _ in seq]
    sats = [fix.satellites for _, fix, _ in seq]
    assert ephs[-1] > ephs[0] + 6.0 and all(b >= a - 1e-9 for a, b in itertools.pairwise(ephs))
    assert sats[0] == 16 and sats[-1] == 3 and all(b <= a for a, b in itertools.pairwise(sats))
    assert {fix.fix_type for _, fix, _ in seq if fix.satellites < 6} == {2}
    assert {fix.fix_type for _, fix, _ in seq if fix.satellites >= 6} == {3}


def test_intermittent_flaps_with_the_duty_cycle():
    f = Flight()
    f.run_until(10.0)
    f.fault("intermittent", period_s=2.0, duty=0.25)
    on = []
    f.run_until(18.0, each=lambda fl: on.append(fl.gps.last_output is not None))
    frac = sum(on) / len(on)
    assert 0.1 < frac <= 0.25  # on a quarter of the time, less the latency at each return
    times = [t for t, _, _ in fixes_between(f, 10.0, 18.0)]
    bursts = [[times[0]]]
    for a, b in itertools.pairwise(times):
        if b - a > 0.5:
            bursts.append([])
        bursts[-1].append(b)
    assert len(bursts) == 4  # one per period
    assert all(3 <= len(b) <= 6 for b in bursts)  # 0.5 s on at 10 Hz
    gaps = [b[0] - a[-1] for a, b in itertools.pairwise(bursts)]
    assert gaps == pytest.approx([1.6] * 3, abs=0.15)


def test_slow_drops_the_rate():
    f = Flight()
    f.run_until(10.0)
    f.fault("slow", rate_hz=2.0)
    f.run_until(20.0)
    assert len(fixes_between(f, 11.0, 20.0)) in (17, 18, 19)


def test_delayed_adds_latency_the_estimator_cannot_see():
    f = Flight()
    f.run_until(10.0)
    f.fault("delayed", delay_s=1.0)
    f.run_until(20.0)
    for t, fix, _ in fixes_between(f, 12.0, 20.0):
        assert t - fix.t_sample == pytest.approx(1.1, abs=DT * 1.5)
        assert fix.t_meas == pytest.approx(t - 0.1)  # the nominal latency is all it assumes
        assert fix.t_received == t
    # So at 2 m/s the estimate lags the truth by about 2 m along the track.
    assert f.est.pn - f.n == pytest.approx(-2.0, abs=0.4)
    assert abs(f.est.pe - f.e) < 0.3


def test_fault_spec_validation():
    with pytest.raises(FaultError, match="unknown GPS fault kind 'of'"):
        GpsFault.from_spec("of", 0.0)
    with pytest.raises(FaultError, match="unknown knob 'jump_m'"):
        GpsFault.from_spec("off", 0.0, jump_m=3.0)
    with pytest.raises(FaultError, match="outside"):
        GpsFault.from_spec("intermittent", 0.0, duty=1.5)
    with pytest.raises(FaultError, match="must be a number"):
        GpsFault.from_spec("slow", 0.0, rate_hz="fast")
    with pytest.raises(FaultError, match="outside"):
        GpsFault.from_spec("delayed", 0.0, delay_s=float("nan"))
    assert GpsFault.from_spec("jump", 1.0, jump_m=2).knobs() == {
        "jump_m": 2.0,
        "jump_bearing_deg": 90.0,
    }


# -- the estimator ----------------------------------------------------------------------------


def _weave(t: float) -> tuple[float, float]:
    return 0.5 * math.sin(t / 3.0), 0.3 * math.cos(t / 5.0)


def test_dead_reckoning_error_grows_and_eph_covers_it():
    """Over 40 seeds, GPS off at 40 s: the error grows with time, eph grows with it, and the
    error stays within 2 eph in at least 90 % of the runs at every age."""
    ages = (1.0, 2.5, 5.0, 8.0)
    errs: dict[float, list[float]] = {a: [] for a in ages}
    covered = dict.fromkeys(ages, 0)
    ephs: dict[float, list[float]] = {a: [] for a in ages}
    for seed in range(40):
        f = Flight(seed, acc=_weave)
        f.run_until(40.0)
        assert f.error_m < 0.2
        f.fault("off")
        for a in ages:
            f.run_until(40.0 + a)
            errs[a].append(f.error_m)
            ephs[a].append(f.est.eph)
            covered[a] += f.error_m <= 2.0 * f.est.eph
    medians = [statistics.median(errs[a]) for a in ages]
    assert medians == sorted(medians) and medians[-1] > 5 * medians[0]
    mean_eph = [statistics.mean(ephs[a]) for a in ages]
    assert mean_eph == sorted(mean_eph) and mean_eph[-1] > 3 * mean_eph[0]
    for a in ages:
        assert covered[a] >= 36, f"at {a} s only {covered[a]}/40 within 2 eph"
    assert statistics.median(errs[5.0]) < 1.5  # a realistic 5 s of dead reckoning


def test_loss_timeout_invalid_then_reconverge_with_a_reset():
    f = Flight(acc=_weave)
    f.run_until(20.0)
    f.fault("off")
    f.run_until(21.0)
    assert f.est.gps_ok(f.t) and f.event_kinds() == []  # a gap under lost_after_s
    f.run_until(21.7)
    assert f.event_kinds() == ["lost"] and not f.est.gps_ok(f.t) and f.est.global_valid(f.t)
    assert f.events[0][0] == pytest.approx(20.1 + 1.5, abs=0.1)
    f.run_until(24.9)
    assert f.est.global_valid(f.t)
    f.run_until(25.3)
    assert not f.est.global_valid(f.t) and f.event_kinds() == ["lost", "invalid"]
    assert f.events[1][0] == pytest.approx(20.1 + 5.0, abs=0.1)
    error_before = f.error_m
    f.run_until(30.0)
    f.clear()
    f.run_until(30.3)
    assert f.event_kinds() == ["lost", "invalid", "reset"]
    assert f.est.gps_ok(f.t) and f.est.global_valid(f.t)
    assert f.est.last_reset_m > 0.3 and f.est.last_reset_m >= 0.5 * error_before
    assert f.error_m < 0.3  # re-converged at once
    f.run_until(32.0)
    assert f.error_m < 0.15 and f.est.eph < 0.5


def test_short_dropout_never_invalid():
    f = Flight(acc=_weave)
    f.run_until(20.0)
    f.fault("off")
    f.run_until(23.0)
    f.clear()
    f.run_until(26.0)
    assert f.event_kinds() == ["lost", "reset"]
    assert f.error_m < 0.15


def test_jump_is_rejected_then_reset_to():
    f = Flight()
    f.run_until(20.0)
    f.fault("jump", jump_m=6.0, jump_bearing_deg=90.0)
    f.run_until(21.9)
    assert f.event_kinds() == ["lost"] and "innovation" in f.events[0][2]
    assert abs(f.est.pe - f.e) < 0.3  # not followed while rejected
    f.run_until(23.3)
    assert f.event_kinds() == ["lost", "reset"]
    assert f.est.pe - f.e == pytest.approx(6.0, abs=0.4)  # the reset jump
    assert f.est.gps_ok(f.t)
    # A jump inside the gate is simply followed.
    g = Flight()
    g.run_until(20.0)
    g.fault("jump", jump_m=2.0, jump_bearing_deg=0.0)
    g.run_until(24.0)
    assert g.event_kinds() == [] and g.est.pn - g.n == pytest.approx(2.0, abs=0.3)


def test_degraded_fails_the_quality_checks_and_times_out():
    f = Flight(acc=_weave)
    f.run_until(20.0)
    f.fault("degraded", eph_growth_m_s=1.0)
    f.run_until(32.0)
    kinds = f.event_kinds()
    assert kinds == ["lost", "invalid"]
    assert "quality" in f.events[0][2]
    # eph passes 3 m after ~2.7 s; lost 1.5 s later; invalid 5 s after the last fused fix.
    assert f.events[0][0] == pytest.approx(20.0 + 2.7 + 1.5, abs=0.3)
    assert f.events[1][0] == pytest.approx(20.0 + 2.7 + 5.0, abs=0.3)


def test_stuck_fools_the_estimator_position_freezes_velocity_does_not():
    """A stuck fix (frozen position and velocity) is inside every gate while the vehicle flies
    on at the frozen velocity: the estimate's position stays near the stuck fix although its
    velocity says 2 m/s. That inconsistency is what the harness's runner watches for."""
    f = Flight()
    f.run_until(20.0)
    f.fault("stuck")
    f.run_until(22.0)
    p0 = (f.est.pn, f.est.pe)
    f.run_until(25.0)
    assert math.hypot(f.est.pn - p0[0], f.est.pe - p0[1]) < 0.3  # frozen for 3 s ...
    assert f.est.vn == pytest.approx(2.0, abs=0.2)  # ... while "moving" at 2 m/s
    assert f.n - f.est.pn > 8.0 and f.est.gps_ok(f.t) and f.event_kinds() == []
    f.clear()
    f.run_until(29.0)  # back: far outside the gate, rejected, then reset to
    assert f.event_kinds() == ["lost", "reset"] and f.error_m < 0.5


def test_same_seed_same_estimate():
    def fly(seed):
        f = Flight(seed, acc=_weave)
        f.run_until(10.0)
        f.fault("off")
        f.run_until(15.0)
        f.clear()
        f.run_until(17.0)
        return f.est.pn, f.est.pe, f.events

    assert fly(3) == fly(3)
    assert fly(3)[:2] != fly(4)[:2]


# -- timeline parsing and link windows -----------------------------------------------------


def test_parse_timeline_validates_and_names_the_entry():
    ok = parse_timeline(
        [
            {"kind": "off", "at_s": 10, "duration_s": 5},
            {"kind": "jump", "at_s": 3, "duration_s": 2, "jump_m": 4},
            {"kind": "link_outage", "at_s": 20, "duration_s": 3},
            {"kind": "link_degraded", "at_s": 1, "duration_s": 9, "loss_pct": 20.0},
        ]
    )
    assert [e.kind for e in ok] == ["off", "jump", "link_outage", "link_degraded"]
    assert ok[1].knobs == {"jump_m": 4.0, "jump_bearing_deg": 90.0}
    assert ok[0].end_s == 15.0 and ok[2].is_link and not ok[0].is_link
    bad = [
        ([{"kind": "warp", "at_s": 1}], r"faults\[0\]: unknown GPS fault kind 'warp'"),
        ([{"kind": "off"}], r"faults\[0\]: at_s must be a number"),
        ([{"kind": "off", "at_s": -1}], r"faults\[0\]: at_s = -1 outside"),
        ([{"kind": "off", "at_s": 1}, {"kind": "slow", "at_s": 2, "hz": 1}], r"faults\[1\].*'hz'"),
        ([{"kind": "link_degraded", "at_s": 1, "loss": 5}], r"link_degraded: unknown knob"),
        ([{"kind": "link_degraded", "at_s": 1, "loss_pct": 500}], r"loss_pct = 500 outside"),
        ({"kind": "off"}, r"expected a list"),
        (["off"], r"faults\[0\]: expected an object"),
    ]
    for raw, pattern in bad:
        with pytest.raises(FaultError, match=pattern):
            parse_timeline(raw)


def test_link_faults_windows_combine():
    lf = LinkFaults(loss_pct=5.0, outages=[(10.0, 12.0)])
    lf.windows.append(LinkWindow(20.0, 30.0, loss_pct=40.0, latency_s=0.3))
    lf.windows.append(LinkWindow(25.0, 26.0, outage=True))
    assert lf.at(5.0) == (False, 5.0, 0.0, 0.0, 0.0)
    assert lf.at(11.0)[0] and lf.describe(11.0) == "outage"
    assert lf.at(21.0) == (False, 40.0, 0.0, 0.3, 0.0) and lf.describe(21.0) == "degraded"
    assert lf.at(25.5)[0] and lf.in_outage(25.5) and not lf.in_outage(26.0)
    assert lf.at(31.0) == (False, 5.0, 0.0, 0.0, 0.0)
    assert LinkFaults().describe(0.0) == "" and not LinkFaults().active


# -- the autopilot's timeline and MAV_CMD_INJECT_FAILURE ------------------------------------------


def _autopilot(faults=None, **params) -> FakeAutopilot:
    return FakeAutopilot(
        AutopilotConfig(connect="udpin:127.0.0.1:0", faults=faults or [], param_overrides=params)
    )


def _step_until(ap: FakeAutopilot, t: float) -> None:
    while ap.sim.t < t - 1e-9:
        ap.step()


def test_timeline_starts_stacks_and_clears_faults():
    ap = _autopilot(
        [
            {"kind": "off", "at_s": 1.0, "duration_s": 2.0},
            {"kind": "stuck", "at_s": 2.0, "duration_s": 0.5},
            {"kind": "link_outage", "at_s": 4.0, "duration_s": 1.0},
            {"kind": "delayed", "at_s": 5.5, "duration_s": 0.0, "delay_s": 0.5},
        ]
    )
    try:
        seen = []
        while ap.sim.t < 6.0:
            ap.step()
            f = ap.sim.gps.fault
            cur = (f.kind.value if f else "", ap.link.faults.describe(ap.sim.t))
            if not seen or seen[-1][1] != cur:
                seen.append((round(ap.sim.t, 2), cur))
        assert [s[1] for s in seen] == [
            ("", ""),
            ("off", ""),
            ("stuck", ""),
            ("off", ""),  # the stuck one ended first: the dropout is in force again
            ("", ""),
            ("", "outage"),
            ("", ""),
            ("delayed", ""),  # duration 0: until cleared
        ]
        times = [s[0] for s in seen[1:]]
        assert times == pytest.approx([1.0, 2.0, 2.5, 3.0, 4.0, 5.0, 5.5], abs=0.01)
        assert ap.sim.gps.fault.delay_s == 0.5
        texts = [text for _, text in ap.commander.events]
        assert "GPS fault injected: off (timeline)" in texts
        assert "GPS fault cleared (timeline)" in texts
    finally:
        ap.close()


def test_bad_timeline_refuses_to_start():
    with pytest.raises(FaultError, match=r"faults\[0\]"):
        _autopilot([{"kind": "off", "at_s": 1.0, "duration_s": 2.0, "bearing": 3}])


def test_inject_failure_reads_its_knobs_from_params():
    ap = _autopilot(SYS_FAILURE_EN=1, SIM_GPS_JUMP=12.0, SIM_GPS_BEAR=45.0, SIM_GPS_SLOW_HZ=2.0)
    try:
        _step_until(ap, 0.5)
        assert ap.inject_failure([4.0, 4.0, 0.0, math.nan]) == 0  # WRONG -> jump
        f = ap.sim.gps.fault
        assert f.kind == GpsFaultKind.JUMP and (f.jump_m, f.jump_bearing_deg) == (12.0, 45.0)
        ap.params.set("SIM_GPS_DRIFT", 0.8)
        assert ap.inject_failure([4.0, 4.0, 0.0, math.nan]) == 0  # WRONG + drift -> drift
        f = ap.sim.gps.fault
        assert f.kind == GpsFaultKind.DRIFT and (f.drift_m_s, f.drift_bearing_deg) == (0.8, 45.0)
        assert ap.inject_failure([4.0, 5.0, 0.0, math.nan]) == 0
        assert ap.sim.gps.fault.kind == GpsFaultKind.SLOW and ap.sim.gps.fault.rate_hz == 2.0
        for ftype, kind in (
            (1, "off"),
            (2, "stuck"),
            (3, "degraded"),
            (6, "delayed"),
            (7, "intermittent"),
        ):
            assert ap.inject_failure([4.0, float(ftype), 0.0, math.nan]) == 0
            assert ap.sim.gps.fault.kind.value == kind
        assert ap.inject_failure([4.0, 0.0, 0.0, math.nan]) == 0  # OK clears
        assert ap.sim.gps.fault is None
        assert ap.inject_failure([101.0, 1.0, 1.0, math.nan]) == 3  # motors: unsupported
        assert ap.inject_failure([4.0, 9.0, 0.0, math.nan]) == 3
        ap.params.set("SYS_FAILURE_EN", 0)
        assert ap.inject_failure([4.0, 1.0, 0.0, math.nan]) == 2  # denied, as PX4
    finally:
        ap.close()


def test_link_outage_params_open_a_window():
    ap = _autopilot()
    try:
        assert not ap.link.faults.active
        ap.params.set("SIM_LINK_OUT_S", 3.0)
        assert not ap.link.faults.in_outage(10.0)  # no start yet
        ap.params.set("SIM_LINK_OUT_AT", 10.0)
        assert ap.link.faults.in_outage(10.0) and ap.link.faults.in_outage(12.9)
        assert not ap.link.faults.in_outage(13.0) and not ap.link.faults.in_outage(9.9)
        ap.params.set("SIM_LINK_LOSS", 10.0)  # other link params keep the window
        assert ap.link.faults.in_outage(11.0) and ap.link.faults.loss_pct == 10.0
        ap.params.set("SIM_LINK_OUT_AT", -1.0)
        assert not ap.link.faults.in_outage(11.0)
    finally:
        ap.close()


def test_truth_log_names_the_faults(tmp_path):
    path = tmp_path / "truth.csv"
    ap = FakeAutopilot(
        AutopilotConfig(
            connect="udpin:127.0.0.1:0",
            truth_log=path,
            faults=[
                {"kind": "off", "at_s": 0.5, "duration_s": 0.5},
                {"kind": "link_outage", "at_s": 0.8, "duration_s": 0.4},
            ],
        )
    )
    try:
        _step_until(ap, 1.5)
    finally:
        ap.close()
    rows = list(csv.DictReader(path.open()))
    by_t = {round(float(r["t"]), 2): (r["gps_fault"], r["link_fault"]) for r in rows}
    assert by_t[0.4] == ("", "") and by_t[0.6] == ("off", "") and by_t[0.9] == ("off", "outage")
    assert by_t[1.1] == ("", "outage") and by_t[1.4] == ("", "")


def test_truth_rows_needing_quotes_are_quoted_and_keep_their_numbers(tmp_path, monkeypatch):
    """The truth log's one-format row and its csv-module fallback (text that needs quoting)
    write the same numbers."""
    path = tmp_path / "truth.csv"
    ap = FakeAutopilot(AutopilotConfig(connect="udpin:127.0.0.1:0", truth_log=path))
    plain = ap.link.faults.describe
    monkeypatch.setattr(
        ap.link.faults, "describe", lambda t: 'degraded, "50%"' if 0.5 < t < 0.7 else plain(t)
    )
    try:
        _step_until(ap, 1.0)
    finally:
        ap.close()
    data = path.read_bytes()
    assert data.count(b"\r\n") == data.count(b"\n") > 20  # the excel dialect's line ends
    rows = list(csv.reader(path.open(newline="")))
    assert all(len(r) == 33 for r in rows)
    header, body = rows[0], rows[1:]
    quoted = [r for r in body if r[32] == 'degraded, "50%"']
    assert quoted and len(quoted) < len(body)
    for r in body:
        assert len(r[0].split(".")[1]) == 3 and len(r[1].split(".")[1]) == 9  # t, lat
        assert r[header.index("mode")] and r[header.index("gps_fix")].isdigit()
