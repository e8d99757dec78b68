"""The attitude interface holds the asked speed (issue 11 item 7): pitch for speed closes on
the runner, so it must carry the airframe's drag at any speed up to the mission limit."""

from __future__ import annotations

import csv
import math

import pytest

from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.mission import FlightOptions, fly, line_scenario
from sitl_harness.scenario import MAX_SPEED_M_S

pytestmark = pytest.mark.sitl

HOME = (47.397742, 8.545594)  # the fake's default home: A1 is where the vehicle starts
LENGTH_M = 300.0  # due north, so the fake's truth ``n`` column is the along-track distance


@pytest.mark.parametrize("speed", [6.0, 10.0, MAX_SPEED_M_S])
async def test_attitude_interface_holds_the_asked_speed(tmp_path, sitl_config, speed):
    a1 = GeoPoint(*HOME)
    a2 = TrackFrame(a1, GeoPoint(HOME[0] + 1e-3, HOME[1])).to_geodetic(LENGTH_M, 0.0, 0.0)
    w_max = 9.80665 * math.tan(math.radians(30.0)) / speed  # the tilt clamp's course rate
    sc = line_scenario(
        HOME, a2[:2], altitude_m=5.0, speed_m_s=speed, control="attitude",
        guidance={"omega_rad_s": 0.3 * w_max, "delta_rad_s": 0.5 * w_max},
    )  # fmt: skip
    out = await fly(sc, FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=tmp_path))
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    t0, t1 = out.result.stage_times["track"]
    with open(tmp_path / "truth.csv", newline="") as f:
        track = [(float(r["t"]), float(r["n"])) for r in csv.DictReader(f)]
    track = [(t, n) for t, n in track if t0 <= t <= t1]
    # The steady part: past the 1 m/s^2 ramp (v^2/2) and 10 m to settle, before the braking
    # into A2 at 0.8 m/s^2 (v^2/1.6) with 5 m to spare.
    lo, hi = speed * speed / 2 + 10.0, LENGTH_M - speed * speed / 1.6 - 5.0
    steady = [(t, n) for t, n in track if lo <= n <= hi]
    assert steady[-1][1] - steady[0][1] > 0.8 * (hi - lo), "no steady part"
    flown = (steady[-1][1] - steady[0][1]) / (steady[-1][0] - steady[0][0])
    assert flown == pytest.approx(speed, rel=0.02), f"asked {speed} m/s, flew {flown:.3f} m/s"
