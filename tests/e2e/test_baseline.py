"""The mission baseline through the real ``sitl-harness`` command, the real fake-autopilot
process, real UDP and real MAVSDK: a flight test flown both ways (``--baseline mission``) with
both rows written, and a scenario file's intermediate waypoints flown by the autopilot."""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_harness.geo import GeoPoint, TrackFrame

pytestmark = pytest.mark.sitl

_SCRIPT = Path(sys.executable).with_name("sitl-harness")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "sitl_harness.cli"]
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
METRICS = ("cross_track_rmse_m", "cross_track_max_m", "cross_track_p95_m", "final_error_m",
           "orbital_error_pct", "tracking_duration_s", "tilt_max_deg")  # fmt: skip


def run_cli(*args: str, cwd: Path, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_one_flight_test_both_ways_writes_both_rows_with_finite_metrics(tmp_path: Path):
    proc = run_cli("scenario", "run", "flight_test_3", "--baseline", "mission", "--out", "b",
                   "--no-plots", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    law = json.loads((tmp_path / "b/flight_test_3/summary.json").read_text())
    mis = json.loads((tmp_path / "b/mission/flight_test_3/summary.json").read_text())
    assert law["parameters"]["mission"]["control"] == "velocity" and law["ok"]
    assert mis["parameters"]["mission"]["control"] == "mission" and mis["ok"]
    assert "offboard" in law["stage_times"] and "offboard" not in mis["stage_times"]
    # Same line, same GPS/wind/seed: only the way it is flown differs.
    for key in ("paper", "environment"):
        assert law["parameters"][key] == mis["parameters"][key]
    data = json.loads((tmp_path / "b/baseline.json").read_text())
    (row,) = data["rows"]
    assert row["name"] == "flight_test_3"
    for way, summary in (("law", law), ("mission", mis)):
        m = row[way]["metrics"]
        assert m == summary["metrics_truth"]
        for k in METRICS:
            assert isinstance(m[k], float) and math.isfinite(m[k]), (way, k, m[k])
        assert m["n_tracking_samples"] > 100 and m["final_error_m"] < 0.3, (way, m)
        assert m["cross_track_max_m"] < 0.3, (way, m)
    assert row["law"]["metrics"] != row["mission"]["metrics"]
    md = (tmp_path / "b/baseline.md").read_text()
    lines = [ln for ln in md.splitlines() if ln.startswith("| flight_test_3")]
    assert len(lines) == 2 and "law (soft_landing, velocity)" in lines[0]
    assert "mission (autopilot)" in lines[1] and " - " not in lines[1]
    # Printed: Table I of the law's flight, then the comparison, then where it was written.
    out = proc.stdout
    assert out.index("Table I (paper) beside this run") < out.index("Baseline: the law beside")
    assert "written: b/baseline.md, b/baseline.json" in out
    assert "2 m/s, velocity, soft_landing" in out
    assert "2 m/s, mission, flown by the autopilot" in out
    # `report` on OUT reads the law's runs; OUT/mission holds the baseline's.
    rep = run_cli("report", "b/mission", "--format", "json", cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["rows"][0]["run"] == mis["metrics_truth"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--control", "mission"], "--baseline mission: --control mission leaves no law flight"),
        (["--baseline", "law"], "argument --baseline: invalid choice: 'law'"),
    ],
)
def test_baseline_bad_input_one_line_exit_2(argv: list[str], message: str, tmp_path: Path):
    args = ["scenario", "run", "flight_test_3", "--out", "b", *argv]
    if "--baseline" not in argv:
        args += ["--baseline", "mission"]
    proc = run_cli(*args, cwd=tmp_path, timeout=30)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "b").exists()


def test_a_scenario_file_with_control_mission_flies_its_waypoints(tmp_path: Path):
    """``mission.waypoints``: the autopilot flies A1 -> a waypoint 6 m east of the line's
    middle -> A2, through it (fly-through, NAV_ACC_RAD), and the run is scored as any other."""
    sc_text = (SCENARIOS / "flight_test_3.toml").read_text()
    a1 = GeoPoint(10.250546006300228, 105.96175657854099)
    a2 = GeoPoint(10.2503975401149, 105.961759260749)
    frame = TrackFrame(a1, a2)
    mid_n, mid_e = frame.point_at_many([frame.length_m / 2], [-6.0])  # cross < 0: left = east
    lats, lons, _ = frame.to_geodetic_many(mid_n, mid_e, 0.0)
    wlat, wlon = float(lats[0]), float(lons[0])
    text = sc_text.replace('name = "flight_test_3"', 'name = "dogleg"')
    text = re.sub(r'(?m)^control = "velocity".*$', 'control = "mission"', text)
    text = text.replace("hold_s = 2.0", f"hold_s = 2.0\nwaypoints = [[{wlat!r}, {wlon!r}]]", 1)
    (tmp_path / "dogleg.toml").write_text(text)
    proc = run_cli("scenario", "run", "dogleg.toml", "--out", "runs", "--json", "--no-plots",
                   cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)["runs"][0]
    assert s["outcome"] == "completed", s["reason"]
    assert s["parameters"]["mission"]["waypoints"] == [[wlat, wlon]]
    with open(tmp_path / "runs/dogleg/telemetry.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "track"]
    cross = [float(r["cross_m"]) for r in rows if r["cross_m"]]
    # It went out towards the waypoint (a fly-through item: MAVSDK's 3 m acceptance radius, so
    # at least ~4 m off the line) and came back onto A2.
    assert min(cross) < -3.0, min(cross)
    assert s["metrics_truth"]["final_error_m"] < 0.3
    assert s["metrics_truth"]["cross_track_max_m"] > 3.0
