"""The soak's judge is a pure function of a flight's outcome: a synthetic flight (ground truth
built here on a sphere, independently of the harness's geodesy) gets the verdict and metrics
the criteria say."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.soak import Cell, Criteria, FlightOutcome, Onset, judge

R = 6_371_000.0  # a sphere: over 40 m the WGS84 difference is far below the tolerances here
LAT0, LON0 = -33.86, 151.21  # south of the equator, east of Greenwich
A1 = GeoPoint(LAT0, LON0, 0.0)
A2 = GeoPoint(LAT0 + math.degrees(40.0 / R), LON0, 0.0)  # 40 m due north


def _flight(offset_during_fault_m: float, landed: bool = True):
    """10 Hz truth: climb to 10 m, fly north along A1->A2 at 4 m/s, pushed east by
    ``offset_during_fault_m`` while the GPS fault is on (t in [4, 6] s), hold, land at 1 m/s."""
    t = np.round(np.arange(0.0, 30.0, 0.1), 3)
    north = np.clip((t - 2.0) * 4.0, 0.0, 40.0)
    fault = (t >= 4.0) & (t < 6.0)
    east = np.where(fault, offset_during_fault_m, 0.0)
    h = np.where(t < 2.0, 5.0 * t, 10.0)
    land = t >= 16.0
    h = np.where(land, np.maximum(0.0, 10.0 - (t - 16.0) * 1.0), h)
    vd = np.where(land & (h > 0), 1.0, 0.0)
    armed = (h > 0) | ~land
    if not landed:
        armed[-1], h[-1] = True, 3.0
    lat = LAT0 + np.degrees(north / R)
    lon = LON0 + np.degrees(east / (R * math.cos(math.radians(LAT0))))
    truth = {
        "t": t, "lat": lat, "lon": lon, "alt": h, "d": -h, "vd": vd,
        "armed": armed.astype(float), "pos_valid": np.ones_like(t),
        "gps_fault": np.where(fault, "off", ""), "link_fault": np.full(t.shape, ""),
        "mode": np.full(t.shape, "Offboard"),
    }  # fmt: skip
    return FlightOutcome(
        policy="continue",
        frame=TrackFrame(A1, A2),
        status="completed",
        stage=None,
        reason=None,
        stage_times={"track": (2.0, 12.0), "hold": (12.0, 16.0)},
        final_error_m=0.1,
        truth=truth,
    )


CELL = Cell(0, "line", "off", Onset("along", 0.2), 2.0, (0.0, 0.0), "continue")
BOUND = 1.0 + 0.25 * 2.0  # the default continue bound for a 2 s fault


def test_a_flight_within_the_bound_passes_with_its_measured_fault_window():
    v = judge(_flight(1.2), CELL, Criteria())
    assert v["status"] == "pass", v["reasons"]
    m = v["metrics"]
    assert m["fault_onset_s"] == pytest.approx(4.0) and m["fault_s"] == pytest.approx(2.0)
    assert m["xt_fault_max_m"] == pytest.approx(1.2, abs=0.01)
    assert m["bound_m"] == pytest.approx(BOUND)
    assert m["xt_after_max_m"] == pytest.approx(0.0, abs=0.01)
    assert m["recover_s"] == 0.0 and m["landed_disarmed"] is True
    assert m["touchdown_m_s"] == pytest.approx(1.0)  # the descent just before contact


def test_cross_track_beyond_the_bound_fails_naming_it():
    v = judge(_flight(1.8), CELL, Criteria())
    assert v["status"] == "fail"
    assert any(
        r.startswith("cross-track 1.80 m during the fault > bound 1.50 m") for r in v["reasons"]
    )


def test_a_hard_touchdown_and_not_landed_fail():
    hard = judge(_flight(0.5), CELL, Criteria(max_touchdown_m_s=0.8))
    assert any("touched down at 1.00 m/s > 0.8 m/s" in r for r in hard["reasons"])
    up = judge(_flight(0.5, landed=False), CELL, Criteria())
    assert "not landed and disarmed at the end" in up["reasons"]


def test_harness_errors_and_missing_truth_fail():
    o = _flight(0.5)
    errs = judge(FlightOutcome(**{**o.__dict__, "harness_errors": ["boom"]}), CELL, Criteria())
    assert "harness error: boom" in errs["reasons"]
    empty = judge(FlightOutcome(**{**o.__dict__, "truth": {}}), CELL, Criteria())
    assert empty["status"] == "fail" and "no ground truth recorded" in empty["reasons"]


def _starved(lockstep: bool) -> FlightOutcome:
    """An offboard-loss failsafe at 8 s with no link fault anywhere: the setpoints stopped."""
    o = _flight(0.5)
    texts = [(8.0, "Failsafe: offboard signal lost, holding")]
    return FlightOutcome(**{**o.__dict__, "texts": texts, "lockstep": lockstep})


def test_starvation_free_running_is_the_harness_and_may_be_reflown():
    v = judge(_starved(lockstep=False), CELL, Criteria())
    assert v["status"] == "fail" and v["metrics"]["setpoint_starvation"] is True
    assert "starved_in_lockstep" not in v["metrics"]
    assert any(r.startswith("harness: offboard setpoints stopped") for r in v["reasons"])


def test_starvation_in_lockstep_is_a_failure_never_reflown():
    """Lockstep cannot starve (time stands while the harness is busy): the detector stays, as a
    failure naming the impossibility, and the supervisor does not fly the run again."""
    from sitl_harness.soak.supervisor import fly_retrying_starved

    v = judge(_starved(lockstep=True), CELL, Criteria())
    assert v["status"] == "fail" and v["metrics"]["starved_in_lockstep"] is True
    assert any("impossible in lockstep, a harness bug" in r for r in v["reasons"])
    attempts = []

    def attempt():
        attempts.append(1)
        return dict(v)

    rec = fly_retrying_starved(attempt, retries=3, stopped=lambda: False)
    assert len(attempts) == 1 and "starvation_retries" not in rec
    ok = judge(_flight(0.5), CELL, Criteria())  # the same flight without the failsafe
    assert ok["status"] == "pass" and "setpoint_starvation" not in ok["metrics"]
