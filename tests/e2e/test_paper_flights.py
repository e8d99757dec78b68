"""The seed paper's five flight tests (Table I), flown end to end: scenario file -> runner ->
MAVSDK -> UDP -> fake autopilot process, scored from ground truth."""

from __future__ import annotations

import csv
import math

import pytest

from sitl_harness.scenario import ControlMode, find_scenarios, load_scenario

pytestmark = pytest.mark.sitl

WORST_PAPER_ORBITAL_ERROR_PCT = 1.39  # Table I, test 2


def test_both_offboard_interfaces_are_flown():
    modes = {load_scenario(p).mission.control for n, p in find_scenarios().items()
             if n.startswith("flight_test_")}  # fmt: skip
    assert modes == {ControlMode.ATTITUDE, ControlMode.VELOCITY}


@pytest.mark.sitl_scenarios("flight_test_*")
async def test_paper_flight(sitl_scenario, fly_scenario):
    out = await fly_scenario(sitl_scenario)
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    m = out.truth
    assert m is not None, "no ground-truth metrics"

    # Landed and disarmed, on the ground (truth), at the end of the run.
    with open(out.run_dir / "truth.csv", newline="") as f:
        last = list(csv.DictReader(f))[-1]
    assert last["armed"] == "0"
    assert abs(float(last["d"])) < 0.05, "vehicle is not on the ground"

    assert m.final_error_m <= 0.5
    assert m.cross_track_rmse_m <= 0.25
    assert abs(m.orbital_error_pct) <= WORST_PAPER_ORBITAL_ERROR_PCT

    # The tilt clamp: the law never commands more, and the vehicle never flies more.
    clamp = sitl_scenario.guidance.tilt_max_deg
    with open(out.run_dir / "telemetry.csv", newline="") as f:
        deltas = [abs(float(r["delta_deg"])) for r in csv.DictReader(f) if r["delta_deg"]]
    assert deltas, "no guidance samples recorded"
    assert max(deltas) <= clamp + 1e-6
    assert m.tilt_max_deg <= clamp

    # What the runner saw through MAVSDK is scored too, and agrees with the truth.
    assert out.seen is not None
    assert abs(out.seen.cross_track_rmse_m - m.cross_track_rmse_m) < 0.1
    assert math.isfinite(out.result.achieved_speed)
