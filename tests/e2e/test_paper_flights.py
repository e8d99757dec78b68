"""The seed paper's five flight tests (Table I), flown end to end: scenario file -> runner ->
MAVSDK -> UDP -> fake autopilot process, scored from ground truth."""

from __future__ import annotations

import csv
import math

import pytest
from pymavlink import mavutil

from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import ControlMode, find_scenarios, load_scenario

pytestmark = pytest.mark.sitl

WORST_PAPER_ORBITAL_ERROR_PCT = 1.39  # Table I, test 2


def _sent_setpoints(tlog) -> dict[str, int]:
    """How many offboard setpoints of each type the vehicle received (its own tlog)."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    counts = {"SET_ATTITUDE_TARGET": 0, "SET_POSITION_TARGET_LOCAL_NED": 0}
    while (msg := conn.recv_match(type=list(counts))) is not None:
        counts[msg.get_type()] += 1
    conn.close()
    return counts


@pytest.mark.parametrize("control", ["attitude", "velocity"])
async def test_both_offboard_interfaces_are_flown(tmp_path, sitl_config, control):
    """The paper's flights use both interfaces; each is really flown: the vehicle received
    that setpoint type and no other (its tlog), and with the attitude interface the roll it
    was sent is the law's Delta."""
    modes = {load_scenario(p).mission.control for n, p in find_scenarios().items()
             if n.startswith("flight_test_")}  # fmt: skip
    assert modes == {ControlMode.ATTITUDE, ControlMode.VELOCITY}
    sc = load_scenario(find_scenarios()["flight_test_3"]).with_overrides(
        **{"mission.control": control}
    )
    out = await fly(sc, FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=tmp_path))
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    t0, t1 = out.result.stage_times["track"]
    sent = _sent_setpoints(tmp_path / "flight.tlog")
    wanted = "SET_ATTITUDE_TARGET" if control == "attitude" else "SET_POSITION_TARGET_LOCAL_NED"
    other = next(k for k in sent if k != wanted)
    assert sent[wanted] >= 0.8 * (t1 - t0) * sc.mission.control_rate_hz, sent
    assert sent[other] == 0, sent
    with open(tmp_path / "telemetry.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "track" and r["delta_deg"]]
    assert rows
    if control == "attitude":
        assert all(float(r["sp_roll"]) == pytest.approx(float(r["delta_deg"])) for r in rows)
        assert not any(r["sp_vn"] for r in rows)
    else:
        assert not any(r["sp_roll"] for r in rows) and all(r["sp_vn"] for r in rows)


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
