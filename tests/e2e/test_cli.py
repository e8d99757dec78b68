"""``sitl-harness`` end to end: the real console script, the real fake-autopilot process, real
UDP, real MAVSDK (no mocks). Flights run in lockstep, as fast as the two processes compute
(the default); those a test acts on mid-flight (a second ``fly`` on the same ``--out``, a junk
row, SIGKILL and SIGTERM, the live progress) are capped at ``--sim-speed 10`` so that the test
sees them in the air, and so is the flight at the paper's coordinates: the cap, flown end to end.

What is checked: ``fly`` at the paper's coordinates and its run directory (tlog decoded with
pymavlink, the merged table against the flight's duration and its own metrics, the PNGs decoded,
the GeoJSON against RFC 7946); ``scenario run --all`` and ``report``; every bad input (one line,
exit 2, no traceback, nothing launched, nothing written); an unreachable ``--connect`` and a port
in use; an external vehicle through the tlog relay; SIGKILL and SIGTERM mid-track; the live
progress on a terminal.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import pty
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from geographiclib.geodesic import Geodesic
from pymavlink import mavutil
from run_once import run_once  # tests/e2e

from fake_autopilot.proc import cmdline, descendants
from sitl_harness.export import TABLE_COLUMNS
from sitl_harness.feasibility import battery_range_m
from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.scenario import find_scenarios

pytestmark = pytest.mark.sitl

_SCRIPT = Path(sys.executable).with_name("sitl-harness")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "sitl_harness.cli"]
A1 = "10.250546006300228,105.96175657854099"  # Table I's A1, as printed
A2 = "10.2503975401149,105.961759260749"  # Table I test 3's A2
TAG_VAR = "SITL_CLI_TEST_TAG"
GCS_SYSID = 245  # MAVSDK as a ground station


def run_cli(*args: str, cwd: Path, timeout: float = 120.0, tag: str | None = None):
    env = dict(os.environ, **({TAG_VAR: tag} if tag else {}))
    return subprocess.run([*CLI, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def tagged_processes(tag: str) -> list[int]:
    """Live processes (zombies have no environ) started with ``tag`` in their environment."""
    needle = f"{TAG_VAR}={tag}".encode()
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if needle in (d / "environ").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                continue
    return pids


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # reaped or a zombie: gone


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_tlog(path: Path) -> list:
    m = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    while (msg := m.recv_match()) is not None:
        msgs.append(msg)
    return msgs


def read_table(path: Path) -> tuple[list[str], dict[str, np.ndarray], list[str]]:
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    cols: dict[str, np.ndarray] = {}
    for i, key in enumerate(header):
        if key in ("stage", "mode"):
            continue
        cols[key] = np.array([float(r[i]) if r[i] else math.nan for r in rows])
    return header, cols, [r[header.index("stage")] for r in rows]


# --- fly at the paper's coordinates -------------------------------------------------------------


def _fly_paper_with_a_second_beside(cwd: Path) -> dict:
    t0 = time.monotonic()
    first = subprocess.Popen([*CLI, "fly", "--from", A1, "--to", A2, "--sim-speed", "10",
                              "--seed", "3", "--out", "run", "--json"], cwd=cwd,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        tel = cwd / "run" / "telemetry.csv"
        deadline = time.monotonic() + 60
        while not (tel.exists() and tel.read_text().count("\n") > 5):
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.05)
        second = run_cli("fly", "--from", A1, "--to", A2, "--out", "run", cwd=cwd, timeout=30)
        out, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    return {"returncode": first.returncode, "stdout": out, "stderr": err, "pid": first.pid,
            "run": str(cwd / "run"), "wall": time.monotonic() - t0,
            "second": {"returncode": second.returncode, "stdout": second.stdout,
                       "stderr": second.stderr}}  # fmt: skip


@pytest.fixture(scope="module")
def paper_flight(tmp_path_factory):
    """``fly`` at the paper's coordinates, and a second ``fly`` on its ``--out`` tried while it
    flies (refused, see test_a_second_fly_on_the_same_out_...): the tests of the run directory
    read what the first left with the second tried beside it. Flown once per pytest run (also
    under xdist, run_once). Returns (the first's completed process, its pid, the run directory,
    its wall time, the second's completed process)."""
    r = run_once(tmp_path_factory, "paper_flight", _fly_paper_with_a_second_beside)
    proc = subprocess.CompletedProcess([], r["returncode"], r["stdout"], r["stderr"])
    s = r["second"]
    second = subprocess.CompletedProcess([], s["returncode"], s["stdout"], s["stderr"])
    return proc, r["pid"], Path(r["run"]), r["wall"], second


@pytest.fixture(scope="module")
def flown(paper_flight):
    proc, _, run, wall, _ = paper_flight
    return proc, run, wall


def test_fly_at_the_paper_coordinates(flown):
    proc, _, wall = flown
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # not a terminal: no progress; MAVSDK's log is in the run dir
    out = json.loads(proc.stdout)
    assert out["outcome"] == "completed" and out["ok"] and out["exit_code"] == 0
    assert out["run_dir"] == "run"
    m = out["metrics_truth"]
    assert m["final_error_m"] < 0.3  # came to rest on A2
    assert m["cross_track_max_m"] < 0.3
    assert wall < 30.0


def test_summary_holds_what_the_issue_lists(flown):
    _, run, _ = flown
    s = json.loads((run / "summary.json").read_text())
    assert s["scenario"] == "fly" and s["seed"] == 3
    p = s["parameters"]
    assert p["paper"]["a1"] == [float(x) for x in A1.split(",")]
    assert p["mission"]["altitude_m"] == 5.0 and p["mission"]["speed_m_s"] == 2.0
    assert p["guidance"]["variant"] == "soft_landing"
    assert {"python", "mavsdk", "pymavlink", "sitl-harness"} <= set(s["versions"])
    assert s["metrics_truth"] and s["metrics_seen"]
    order = ["connect", "ready", "arm", "takeoff", "climb", "offboard", "track", "hold", "land"]
    st = s["stage_times"]
    assert all(name in st for name in order)
    assert [st[n][0] for n in order] == sorted(st[n][0] for n in order)
    assert s["outcome"] == "completed" and s["reason"] == "mission completed"
    # Lockstep: sim time stands while a request waits, so MAVSDK keeps its own 0.5 s per send.
    assert s["lockstep"] is True and s["sim_speed_requested"] == 10.0
    assert s["mavsdk_request_timeout_wall_s"] == 0.5
    assert s["tlog"] == "fake autopilot" and s["command"][:2] == ["sitl-harness", "fly"]
    assert set(s["files"].values()) == {"table.csv", "track.geojson", "track.png",
                                        "cross_track.png", "attitude.png"}  # fmt: skip
    assert not list(run.glob("*.tmp*"))


def test_tlog_decodes_with_pymavlink_both_ways(flown):
    _, run, _ = flown
    msgs = read_tlog(run / "flight.tlog")
    kinds = Counter(m.get_type() for m in msgs)
    assert kinds["GLOBAL_POSITION_INT"] > 100
    assert kinds["SET_POSITION_TARGET_LOCAL_NED"] > 100  # the velocity setpoints while tracking
    hb = {m.get_srcSystem() for m in msgs if m.get_type() == "HEARTBEAT"}
    assert {1, GCS_SYSID} <= hb  # the vehicle's and MAVSDK's: both directions recorded
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time()) < 3600


def test_table_columns_rows_and_values(flown):
    _, run, _ = flown
    header, cols, stages = read_table(run / "table.csv")
    assert header == list(TABLE_COLUMNS)
    s = json.loads((run / "summary.json").read_text())
    st = s["stage_times"]
    t = cols["t"]
    # One row per control period (20 Hz) from the first sample after connecting to the end.
    duration = t[-1] - t[0]
    assert abs(t[0] - st["connect"][1]) < 0.3 and abs(t[-1] - st["disarm"][1]) < 0.3
    assert abs(len(t) - 1 - 20.0 * duration) <= 0.02 * len(t) + 3
    track = np.array([x == "track" for x in stages])
    assert abs(track.sum() - 20.0 * (st["track"][1] - st["track"][0])) <= 3
    assert s["table_rows"] == len(t)
    # Truth on every row; the estimate on every row from the vehicle's first position on
    # (lockstep samples from sim time 0: the EKF's first GPS fusion is a few rows in); the
    # law's internals and the setpoint while tracking.
    first = int(np.argmax(np.isfinite(cols["est_lat"]) & (cols["gps_fix"] >= 3)))
    assert np.isfinite(cols["est_lat"][first]) and t[first] - t[0] < 1.0, t[first]
    for key in ("true_lat", "true_n", "true_roll_deg"):
        assert np.isfinite(cols[key]).all(), key
    for key in ("est_lat", "est_n", "est_vn", "eph", "gps_fix", "gps_sats"):
        assert np.isfinite(cols[key][first:]).all(), key
    assert np.nanmax(np.abs(cols["truth_dt"])) <= 0.011
    # The sampler runs on its own phase and the law's first output is due one period after the
    # stage starts: every track row from two periods on carries it, to the end of the stage.
    # (Rows are regular on average, checked above, but one can be late by a few periods, so
    # the rows checked are chosen by time, not counted.)
    stepped = track & (t >= st["track"][0] + 2 * 0.05)
    assert t[stepped].min() < st["track"][0] + 0.5 and t[stepped].max() > st["track"][1] - 0.5
    for key in ("l", "a", "e", "N", "N_d", "s", "u", "delta_deg", "sp_vn", "sp_ve", "sp_yaw_deg"):
        assert np.isfinite(cols[key][stepped]).all(), key
        assert np.isnan(cols[key][~track]).all(), key
    assert (cols["gps_fix"][first:] >= 3).all() and (cols["gps_lost"] == 0).all()
    assert (cols["fault_active"] == 0).all()
    # The table's truth agrees with the metrics computed independently from truth.csv.
    xt = np.abs(cols["true_cross_m"][track])
    assert xt.max() <= s["metrics_truth"]["cross_track_max_m"] + 5e-3
    assert xt.max() >= 0.5 * s["metrics_truth"]["cross_track_max_m"]
    # Estimate and truth describe the same flight (GPS noise is 2 cm).
    assert np.nanmax(np.abs(cols["true_n"] - cols["est_n"])) < 0.3


def test_plots_are_real_images(flown):
    from matplotlib.image import imread  # here, not at collection: ~0.3 s in every worker

    _, run, _ = flown
    for name in ("track.png", "cross_track.png", "attitude.png"):
        path = run / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = imread(path)
        assert img.shape[0] >= 300 and img.shape[1] >= 600, name
        assert float(np.std(img[..., :3])) > 0.05, f"{name} is blank"


def test_geojson_is_valid_and_ends_at_a2(flown):
    _, run, _ = flown
    doc = json.loads((run / "track.geojson").read_text())
    assert doc["type"] == "FeatureCollection"
    by_role: dict[str, list] = {}
    for f in doc["features"]:
        assert f["type"] == "Feature" and isinstance(f["properties"], dict)
        g = f["geometry"]
        assert g["type"] in ("Point", "LineString")
        pos = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
        assert g["type"] == "Point" or len(pos) >= 2
        for p in pos:
            assert 2 <= len(p) <= 3 and -180 <= p[0] <= 180 and -90 <= p[1] <= 90
        by_role.setdefault(f["properties"]["role"], []).append(f)
    assert set(by_role) >= {"planned", "waypoint", "flown_truth", "flown_estimate", "stage"}
    lat2, lon2 = (float(x) for x in A2.split(","))
    frame = TrackFrame(GeoPoint(*(float(x) for x in A1.split(","))), GeoPoint(lat2, lon2))
    lon, lat, _alt = by_role["flown_truth"][0]["geometry"]["coordinates"][-1]
    n, e, _ = frame.to_ned(lat, lon, 0.0)
    n2, e2 = frame.a2_ne
    assert math.hypot(n - n2, e - e2) < 0.5  # landed on A2


# --- scenario run --all and report --------------------------------------------------------------


def test_scenario_run_all_prints_table_i_and_report_reads_the_runs(tmp_path: Path):
    names = list(find_scenarios())
    assert {f"flight_test_{i}" for i in range(1, 6)} <= set(names)
    proc = run_cli("scenario", "run", "--all", "--out", "runs/paper",
                   cwd=tmp_path, timeout=300)  # fmt: skip
    summaries = {n: json.loads((tmp_path / "runs/paper" / n / "summary.json").read_text())
                 for n in names}  # fmt: skip
    for i in range(1, 6):
        s = summaries[f"flight_test_{i}"]
        assert s["outcome"] == "completed", (s["failed_stage"], s["reason"])
    assert proc.returncode == (0 if all(s["ok"] for s in summaries.values()) else 1), proc.stderr
    # The Table I comparison comes last, one row per flight.
    out = proc.stdout
    table = out[out.index("Table I (paper) beside this run") :]
    for n in names:
        assert n in table.split("Run diagnostics")[0]
    assert "printed D 16.791 m does not follow" in table  # the test-3 flag of the report
    # Attitude-controlled flights send attitude setpoints.
    kinds = Counter(
        m.get_type() for m in read_tlog(tmp_path / "runs/paper/flight_test_1/flight.tlog")
    )
    assert kinds["SET_ATTITUDE_TARGET"] > 100 and kinds["HEARTBEAT"] > 10
    # report: the same numbers, in each format; a parent directory stands for its runs.
    rep = run_cli("report", "runs/paper", "--format", "json", cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    data = json.loads(rep.stdout)
    rows = {r["name"]: r for r in data["rows"]}
    assert set(rows) == set(names)
    for n in names:
        assert rows[n]["run"] == summaries[n]["metrics_truth"]
    md = run_cli("report", "runs/paper/flight_test_2", "runs/paper/flight_test_4",
                 "--format", "markdown", cwd=tmp_path)  # fmt: skip
    assert md.returncode == 0 and md.stdout.startswith("## Table I")
    assert md.stdout.count("| flight_test_") == 4  # two rows in each of the two tables
    txt = run_cli("report", "runs/paper/flight_test_3", cwd=tmp_path)
    assert txt.returncode == 0 and "flight_test_3" in txt.stdout


# --- anywhere on Earth --------------------------------------------------------------------------

WGS84 = Geodesic.WGS84
SPHERE = Geodesic(6378137.0, 0.0)  # eq. (4)'s sphere: for lines of metres eq. (4) is its geodesic


def _rest_point(cols: dict[str, np.ndarray], stages: list[str]) -> tuple[float, float]:
    """The true position at the end of the hold at A2 (where the vehicle came to rest)."""
    hold = [i for i, st in enumerate(stages) if st == "hold" and np.isfinite(cols["true_lat"][i])]
    assert len(hold) > 5, "no hold rows"
    return float(cols["true_lat"][hold[-1]]), float(cols["true_lon"][hold[-1]])


def test_fly_south_of_the_equator(tmp_path: Path):
    """``--from -33.86,151.21`` is a value, and the fake launches and flies there (the launcher
    used to pass ``--home -33.86,...`` as two words: 'expected one argument' at connect)."""
    a1, a2 = (-33.86, 151.21), (-33.86015, 151.21)
    proc = run_cli("fly", "--from", f"{a1[0]},{a1[1]}", "--to", f"{a2[0]},{a2[1]}",
                   "--seed", "2", "--out", "south", "--json", "--no-plots",
                   cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["outcome"] == "completed", s["reason"]
    _, cols, stages = read_table(tmp_path / "south" / "table.csv")
    lat = cols["true_lat"][np.isfinite(cols["true_lat"])]
    assert lat.size > 100 and lat.max() < -33.8599  # the vehicle really flew south of the equator
    lat_r, lon_r = _rest_point(cols, stages)
    rest_to_a2 = WGS84.Inverse(lat_r, lon_r, *a2)["s12"]
    assert rest_to_a2 < 0.5, rest_to_a2
    m = s["metrics_truth"]
    length = WGS84.Inverse(*a1, *a2)["s12"]
    assert m["setting_distance_wgs84_m"] == pytest.approx(length, abs=1e-3)
    assert m["setting_distance_m"] == pytest.approx(SPHERE.Inverse(*a1, *a2)["s12"], abs=1e-3)
    assert m["final_error_m"] == pytest.approx(rest_to_a2, abs=0.1)


def test_fly_1_km_from_the_north_pole(tmp_path: Path):
    """Near a pole the harness flies and scores correctly (within 1 km it refuses, see
    BAD_INPUTS): a 19 m line 1.1 km from the pole, where 1 deg of longitude is 19 m."""
    a1, a2 = (89.99, 0.0), (89.99, 1.0)
    proc = run_cli("fly", "--from", f"{a1[0]},{a1[1]}", "--to", f"{a2[0]},{a2[1]}",
                   "--out", "polar", "--json", "--no-plots",
                   cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    m = s["metrics_truth"]
    assert m["setting_distance_wgs84_m"] == pytest.approx(WGS84.Inverse(*a1, *a2)["s12"], abs=1e-3)
    _, cols, stages = read_table(tmp_path / "polar" / "table.csv")
    lat_r, lon_r = _rest_point(cols, stages)
    assert WGS84.Inverse(lat_r, lon_r, *a2)["s12"] < 0.5
    assert m["cross_track_rmse_m"] < 0.1
    # the metres say what the degrees hide: a cross-track error of centimetres is
    # thousandths of a degree of longitude here
    assert m["rmse_lo_foot_m"] < 0.1 and m["rmse_la_foot_m"] < 0.1
    m_per_deg_lon = WGS84.Inverse(a1[0], 0.0, a1[0], 1e-3)["s12"] / 1e-3
    assert 15.0 < m_per_deg_lon < 25.0
    assert m["rmse_lo_time_m"] == pytest.approx(m["rmse_lo_time_deg"] * m_per_deg_lon, rel=0.1)


def test_scenario_file_across_the_antimeridian_flies_and_scores_right(tmp_path: Path):
    """A scenario file south of the equator whose line crosses 180 deg (Fiji): it flies, and
    D, the orbital error and RMSE Lo are the short way round (they were 40,075 km and 253 deg)."""
    a1, a2 = (-16.5, 179.99995), (-16.5002, -179.99993)
    good = (Path(__file__).resolve().parents[2] / "scenarios" / "flight_test_2.toml").read_text()
    text = re.sub(r"(?m)^a1 = .*$", f"a1 = [{a1[0]}, {a1[1]}]", good)
    text = re.sub(r"(?m)^a2 = .*$", f"a2 = [{a2[0]}, {a2[1]}]", text)
    text = text.replace('name = "flight_test_2"', 'name = "fiji"')
    (tmp_path / "fiji.toml").write_text(text)
    proc = run_cli("scenario", "run", "fiji.toml", "--out", "runs",
                   "--json", "--no-plots", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)["runs"][0]
    assert s["outcome"] == "completed", s["reason"]
    _, cols, stages = read_table(tmp_path / "runs" / "fiji" / "table.csv")
    lon = cols["true_lon"][np.isfinite(cols["true_lon"])]
    assert lon.max() > 179.99994 and lon.min() < -179.99992  # it really crossed 180 deg
    lat_r, lon_r = _rest_point(cols, stages)
    m = s["metrics_truth"]
    setting = SPHERE.Inverse(*a1, *a2)["s12"]
    actual = SPHERE.Inverse(*a1, lat_r, lon_r)["s12"]
    assert 20.0 < setting < 30.0
    assert m["setting_distance_m"] == pytest.approx(setting, abs=1e-3)
    assert m["setting_distance_wgs84_m"] == pytest.approx(WGS84.Inverse(*a1, *a2)["s12"], abs=1e-3)
    assert m["actual_distance_m"] == pytest.approx(actual, abs=0.1)
    assert m["orbital_error_pct"] == pytest.approx(100 * (actual - setting) / actual, abs=0.5)
    # RMSE in degrees and in metres: a flight metres off its reference is never 1e-3 deg off
    assert m["rmse_lo_time_deg"] < 1e-4 and m["rmse_lo_foot_deg"] < 1e-5
    assert 0 < m["rmse_lo_foot_m"] < 0.5 and 0 < m["rmse_lo_time_m"] < 5.0
    # the metre figure is the degree figure times the metres of one degree of longitude here
    m_per_deg_lon = WGS84.Inverse(a1[0], 0.0, a1[0], 1e-5)["s12"] / 1e-5
    assert m["rmse_lo_foot_m"] == pytest.approx(m["rmse_lo_foot_deg"] * m_per_deg_lon, rel=0.05)
    # the GeoJSON track is cut at 180 deg (RFC 7946 §3.1.9), not drawn round the globe
    doc = json.loads((tmp_path / "runs" / "fiji" / "track.geojson").read_text())
    geoms = {f["properties"]["role"]: f["geometry"] for f in doc["features"]}
    for role in ("planned", "flown_truth", "flown_estimate"):
        assert geoms[role]["type"] == "MultiLineString", role
        for line in geoms[role]["coordinates"]:
            assert all(abs(q[0] - p[0]) < 1e-3 for p, q in itertools.pairwise(line))


# --- bad input ----------------------------------------------------------------------------------

LONG_A2 = "10.35,105.96"  # 11 km south of A1: beyond the battery
BAD_INPUTS = [
    (["fly", "--from", "90.5,105.96", "--to", A2], "latitude 90.5 is outside [-90, 90]"),
    (["fly", "--from", A1, "--to", "-91,105.96"], "latitude -91 is outside [-90, 90]"),
    (["fly", "--from", A1, "--to", "10.25,180.01"], "longitude 180.01 is outside [-180, 180]"),
    (["fly", "--from", "10.25,-181", "--to", A2], "longitude -181 is outside [-180, 180]"),
    (["fly", "--from", "nan,105.96", "--to", A2], "latitude must be finite, got 'nan'"),
    (["fly", "--from", A1, "--to", "10.25,inf"], "longitude must be finite, got 'inf'"),
    (["fly", "--from", A1, "--to", "-inf,1"], "latitude must be finite, got '-inf'"),
    (["fly", "--from", "north,east", "--to", A2], "latitude is not a number: 'north'"),
    (["fly", "--from", "10.25", "--to", A2], "expected LAT,LON in decimal degrees, got '10.25'"),
    (["fly", "--from", "10.25,105.96,5", "--to", A2], "expected LAT,LON"),
    (["fly", "--from", "10.25;105.96", "--to", A2], "expected LAT,LON"),
    (["fly", "--from", "10.25,", "--to", A2], "expected LAT,LON"),
    (["fly", "--from", A1, "--to", A1], "--from and --to are the same point"),
    (["fly", "--from", A1, "--to", "10.2505461,105.9617566"],
     "the line must be at least 1 m long"),
    (["fly", "--from", A1, "--to", LONG_A2], f"longer than the {battery_range_m(2.0, 5.0):.0f} m "
     "the vehicle can fly on its battery at 2 m/s and 5 m"),
    (["fly", "--from", A1, "--to", A2, "--alt", "0"], "altitude must be > 0 and <= 120 m"),
    (["fly", "--from", A1, "--to", A2, "--alt", "-5"], "altitude must be > 0 and <= 120 m"),
    (["fly", "--from", A1, "--to", A2, "--alt", "121"], "altitude must be > 0 and <= 120 m"),
    (["fly", "--from", A1, "--to", A2, "--alt", "nan"], "altitude must be finite"),
    (["fly", "--from", A1, "--to", A2, "--speed-mps", "0"], "speed must be > 0 and <= 12 m/s"),
    (["fly", "--from", A1, "--to", A2, "--speed-mps", "-2"], "speed must be > 0 and <= 12 m/s"),
    (["fly", "--from", A1, "--to", A2, "--speed-mps", "12.5"], "the vehicle's limit"),
    (["fly", "--from", A1, "--to", A2, "--sim-speed", "0"], "sim speed must be in [0.05, 200]"),
    (["fly", "--from", A1, "--to", A2, "--seed", "-1"], "seed must be in [0, 2^63)"),
    (["fly", "--from", A1, "--to", A2, "--wind", "3"], "expected VN,VE[,GUST] in m/s"),
    (["fly", "--from", A1, "--to", A2, "--control", "rate"], "invalid choice: 'rate'"),
    (["fly", "--from", A1, "--to", A2, "--connect", "14540"], "--connect 14540: malformed URL"),
    (["fly", "--from", A1, "--to", A2, "--connect", "http://x:1"], "unknown scheme 'http'"),
    (["fly", "--from", A1, "--to", A2, "--connect", "udpin://0.0.0.0:14540", "--wind", "1,0"],
     "--wind only applies to the bundled fake autopilot"),
    (["fly", "--from", A1, "--to", A2, "--max-start-distance", "0"],
     "distance must be in (0, 100000] m"),
    (["fly", "--to", A2], "the following arguments are required: --from"),
    (["scenario", "run", "no_such_scenario"], "no_such_scenario: unknown scenario; known"),
    (["scenario", "run", "{bad_toml}"], "bad.toml: invalid TOML"),
    (["scenario", "run", "{bad_schema}"], "bad_schema.toml: mission.speed_m_s: must be > 0"),
    (["scenario", "run", "{bad_fault}"], "bad_fault.toml: faults[0].kind: unknown fault kind"),
    (["scenario", "run", "{missing}.toml"], "no such scenario file"),
    (["scenario", "run"], "give one or more scenario names or files, or --all"),
    (["scenario", "run", "flight_test_1", "--all"], "give scenario names or --all, not both"),
    (["scenario", "run", "flight_test_1", "--speed-mps", "6"], "guidance.delta_rad_s: reaching"),
    (["scenario", "run", "flight_test_1", "--speed-mps", "12"], "omega_rad_s: must be < omega_max"),
    (["scenario", "run", "flight_test_1", "--out", "{a_file}"], "exists and is not a directory"),
    (["fly", "--fro", "-91,105.96", "--to", A2], "argument --from: latitude -91 is outside"),
    (["fly", "--from", A1, "--to", A2, "--name", "../../../outside"],
     "argument --name: name must not contain '/'"),
    (["fly", "--from", A1, "--to", A2, "--name", ".."], "argument --name: name must not be '..'"),
    (["fly", "--from", "89.999,0", "--to", "89.999,90"],
     "m from the north pole; lines within 1000 m of a pole are refused"),
    (["scenario", "run", "{slash_name}"], "slash.toml: scenario.name: must not contain '/'"),
    (["scenario", "run", "{huge_number}"], "huge.toml: mission.speed_m_s: out of range, got 1000"),
    (["scenario", "run", "{deep_array}"], "deep.toml: invalid TOML: arrays or tables nested too"),
    (["scenario", "run", "{binary}"], "binary.toml: invalid TOML: 'utf-8' codec can't decode"),
    (["report", "{tmp}"], "not a run directory"),
    (["report", "/no/such/run"], "/no/such/run: no such run directory"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
]  # fmt: skip


@pytest.mark.parametrize("argv, message", BAD_INPUTS, ids=[" ".join(a[:5]) for a, _ in BAD_INPUTS])
def test_bad_input_one_line_exit_2_nothing_started(argv, message, tmp_path: Path):
    (tmp_path / "bad.toml").write_text("[scenario\nname = 'x'\n")
    good = (Path(__file__).resolve().parents[2] / "scenarios" / "flight_test_1.toml").read_text()
    (tmp_path / "bad_schema.toml").write_text(good.replace("speed_m_s = 2.0", "speed_m_s = -1.0"))
    fault = '\n[[faults]]\nkind = "bogus"\nat_s = 5.0\nduration_s = 1.0\n'
    (tmp_path / "bad_fault.toml").write_text(good + fault)
    (tmp_path / "a_file").write_text("")
    (tmp_path / "slash.toml").write_text(good.replace('"flight_test_1"', '"../a/b"'))
    (tmp_path / "huge.toml").write_text(
        good.replace("speed_m_s = 2.0", "speed_m_s = 1" + "0" * 400)
    )
    deep = "[" * 3000 + "]" * 3000
    (tmp_path / "deep.toml").write_text(good.replace("speed_m_s = 2.0", f"speed_m_s = {deep}"))
    (tmp_path / "binary.toml").write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00")
    subs = {"{bad_toml}": str(tmp_path / "bad.toml"),
            "{bad_schema}": str(tmp_path / "bad_schema.toml"),
            "{bad_fault}": str(tmp_path / "bad_fault.toml"),
            "{missing}": str(tmp_path / "missing"), "{tmp}": str(tmp_path),
            "{a_file}": str(tmp_path / "a_file"), "{slash_name}": str(tmp_path / "slash.toml"),
            "{huge_number}": str(tmp_path / "huge.toml"),
            "{deep_array}": str(tmp_path / "deep.toml"),
            "{binary}": str(tmp_path / "binary.toml")}  # fmt: skip
    args = [subs.get(a, a.replace("{missing}", subs["{missing}"])) for a in argv]
    before = set(tmp_path.iterdir())
    tag = uuid.uuid4().hex
    t0 = time.monotonic()
    proc = run_cli(*args, cwd=tmp_path, tag=tag, timeout=30)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("sitl-harness: error: ")
    assert message in lines[0], lines[0]
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert time.monotonic() - t0 < 10.0  # nothing was waited for
    assert set(tmp_path.iterdir()) == before  # no run directory, nothing written
    assert tagged_processes(tag) == []  # no fake autopilot left behind


def test_unreachable_connect_times_out_naming_the_url(tmp_path: Path):
    # A bound socket that never answers: datagrams are swallowed, no ICMP shortcut.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        url = f"udpout://127.0.0.1:{silent.getsockname()[1]}"
        tag = uuid.uuid4().hex
        t0 = time.monotonic()
        proc = run_cli("fly", "--from", A1, "--to", A2, "--connect", url,
                       "--connect-timeout", "1", cwd=tmp_path, tag=tag)  # fmt: skip
        wall = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert lines[0] == (
        f"sitl-harness: error: --connect {url}: timed out: no MAVLink autopilot answered within "
        "5 s (is the vehicle running and sending to this address?)"
    )
    assert 4.5 < wall < 15.0  # MAVSDK's discovery floor is 5 wall seconds
    assert list(tmp_path.iterdir()) == []  # the aborted run directory was removed
    assert tagged_processes(tag) == []


@pytest.mark.parametrize("relay", [True, False], ids=["relay", "no-relay"])
def test_port_in_use(relay: bool, tmp_path: Path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("0.0.0.0", 0))
        port = holder.getsockname()[1]
        extra = [] if relay else ["--no-relay"]
        proc = run_cli("fly", "--from", A1, "--to", A2, "--connect", f"udpin://0.0.0.0:{port}",
                       *extra, cwd=tmp_path, timeout=30)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"sitl-harness: error: --connect udpin://0.0.0.0:{port}: port {port} is already in use "
        "(another ground station, harness or PX4 instance?)"
    ]
    assert list(tmp_path.iterdir()) == []


def test_a_failed_mission_exits_1_naming_stage_and_reason(tmp_path: Path):
    good = (Path(__file__).resolve().parents[2] / "scenarios" / "flight_test_3.toml").read_text()
    assert "track_s = 0.0" in good
    (tmp_path / "short.toml").write_text(good.replace("track_s = 0.0", "track_s = 1.0"))
    proc = run_cli("scenario", "run", "short.toml", "--out", "runs",
                   "--quiet", "--no-plots", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        "sitl-harness: flight_test_3: mission failed at stage track: A2 not reached within 1 s",
        "sitl-harness: 1 of 1 missions failed: flight_test_3",
    ]
    s = json.loads((tmp_path / "runs/flight_test_3/summary.json").read_text())
    assert (s["outcome"], s["failed_stage"]) == ("stage_failed", "track")
    assert s["files"]["table"] == "table.csv"  # a failed flight is recorded like any other


# --- records: bad files, locks, read-only directories -------------------------------------------


def test_report_and_export_go_on_past_bad_directories(flown, tmp_path: Path):
    """Non-UTF-8 summary.json, binary and empty telemetry.csv: one line each, the good run is
    still done, exit 2 at the end; an export that cannot read telemetry keeps the good table."""
    _, run, _ = flown
    dirs = {k: shutil.copytree(run, tmp_path / k) for k in ("bin_sum", "bin_tel", "empty", "good")}
    (dirs["bin_sum"] / "summary.json").write_bytes(b"\xff\xfe{\x00\x01 not json")
    (dirs["bin_tel"] / "telemetry.csv").write_bytes(random.Random(1).randbytes(8192))
    (dirs["empty"] / "telemetry.csv").write_text("")
    table_before = (dirs["empty"] / "table.csv").read_bytes()
    rep = run_cli("report", "bin_sum", "nope", "good", cwd=tmp_path)
    assert rep.returncode == 2, rep.stderr
    assert rep.stderr.splitlines() == [
        "sitl-harness: error: bin_sum/summary.json: unreadable: not UTF-8 text (a binary or "
        "damaged file)",
        "sitl-harness: error: nope: no such run directory",
    ]
    assert re.search(r"(?m)^fly\s", rep.stdout)  # the good run's row
    exp = run_cli("export", "bin_sum", "bin_tel", "empty", "good", "--no-plots", cwd=tmp_path)
    assert exp.returncode == 2, exp.stderr
    assert "Traceback" not in exp.stderr
    assert exp.stderr.splitlines() == [
        "sitl-harness: error: bin_sum/summary.json: unreadable: not UTF-8 text (a binary or "
        "damaged file)",
        "sitl-harness: error: bin_tel/telemetry.csv: no telemetry rows (empty, or not a "
        "telemetry file); nothing exported",
        "sitl-harness: error: empty/telemetry.csv: no telemetry rows (empty, or not a telemetry "
        "file); nothing exported",
    ]
    assert exp.stdout.splitlines() == ["good: table.csv, track.geojson"]
    assert (dirs["empty"] / "table.csv").read_bytes() == table_before  # not overwritten


def test_a_second_fly_on_the_same_out_is_refused_and_the_first_is_untouched(paper_flight):
    first, pid, run, _, second = paper_flight
    assert second.returncode == 2
    assert second.stderr.splitlines() == [
        f"sitl-harness: error: --out run: in use by another sitl-harness process (pid {pid})"
    ]
    assert first.returncode == 0, first.stderr
    s = json.loads(first.stdout)
    assert s["outcome"] == "completed"
    with open(run / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[0]["t"]) < 1.0 and rows[-1]["stage"] in ("land", "disarm")  # whole
    assert s["table_rows"] == len(rows)


def _spoil_row(path: Path, row: int) -> None:
    """Overwrite, in place and at the same length, the first character of ``row``'s second
    field with junk (what a torn write or a bad disk leaves): the file stays the same size, so
    its live writer goes on undisturbed."""
    with open(path, "r+b") as f:
        data = f.read()
        start = 0
        for _ in range(row):
            start = data.index(b"\n", start) + 1
        comma = data.index(b",", start)
        f.seek(comma + 1)
        f.write(b"Z")


def test_a_junk_row_in_the_live_csv_files_is_skipped_by_the_metrics(tmp_path: Path):
    """mission's reader of truth.csv and telemetry.csv skips a junk row (it turned the whole
    column into text and the metrics failed)."""
    proc = subprocess.Popen([*CLI, "fly", "--from", A1, "--to", A2, "--sim-speed", "10",
                             "--out", "junk", "--json", "--no-plots"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    events = tmp_path / "junk" / "events.jsonl"
    deadline = time.monotonic() + 60
    while not (events.exists() and '"stage": "hold"' in events.read_text()):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    _spoil_row(tmp_path / "junk" / "truth.csv", 500)  # mid-track at 50 Hz
    _spoil_row(tmp_path / "junk" / "telemetry.csv", 300)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    s = json.loads(out)
    for key in ("metrics_truth", "metrics_seen"):
        m = s[key]
        assert m is not None and m["n_tracking_samples"] > 100, key
        assert m["cross_track_rmse_m"] < 0.2 and m["final_error_m"] < 0.5, key


@pytest.mark.skipif(os.geteuid() == 0 and not shutil.which("setpriv"), reason="needs setpriv")
def test_read_only_out_is_one_line_naming_the_directory(flown, tmp_path: Path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    # root writes anywhere: drop the capability that lets it, as a user would not have it
    prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", "--"]
    prefix = prefix if os.geteuid() == 0 else []
    for out, line in (
        ("ro", "sitl-harness: error: --out ro: ro is not writable (Permission denied)"),
        ("ro/sub", "sitl-harness: error: --out ro/sub: ro is not writable"),
    ):
        proc = subprocess.run([*prefix, *CLI, "fly", "--from", A1, "--to", A2, "--out", out],
                              cwd=tmp_path, capture_output=True, text=True, timeout=30)  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.splitlines() == [line]
    assert list(ro.iterdir()) == []
    # export into a read-only run directory: one line, exit 1, the other run still exported
    run = shutil.copytree(flown[1], tmp_path / "ro_run")
    shutil.copytree(flown[1], tmp_path / "rw_run")
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    run.chmod(0o555)
    proc = subprocess.run([*prefix, *CLI, "export", "ro_run", "rw_run", "--no-plots"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.splitlines() == [
        "sitl-harness: error: ro_run: cannot write in ro_run: Permission denied"
    ]
    assert proc.stdout.splitlines() == ["rw_run: table.csv, track.geojson"]
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # untouched


# --- an external vehicle ------------------------------------------------------------------------


def _fly_external(tmp_path: Path, fake_args: list[str], *cli_args: str):
    """Start the fake autopilot on its own, sending to a GCS port as PX4 SITL does (udpout to
    14540), and fly ``fly A1 A2`` against it (``--connect udpin://``). Returns (proc, port)."""
    port = free_udp_port()
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "fake_autopilot", "--connect", f"udpout:127.0.0.1:{port}",
         "--speed", "10", "--exit-after-gcs-loss", "20", *fake_args],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        proc = run_cli("fly", "--from", A1, "--to", A2, "--connect", f"udpin://127.0.0.1:{port}",
                       *cli_args, cwd=tmp_path)  # fmt: skip
    finally:
        vehicle.terminate()
        vehicle.wait(10)
    return proc, port


def test_external_vehicle_px4_sitl_style_through_the_tlog_relay(tmp_path: Path):
    """An external vehicle with its home at A1; the harness records the tlog through its relay."""
    proc, port = _fly_external(
        tmp_path, ["--home", f"{A1},0"], "--out", "ext", "--quiet", "--no-plots"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""  # --quiet
    run = tmp_path / "ext"
    s = json.loads((run / "summary.json").read_text())
    assert s["ok"] and s["tlog"] == "relay" and s["connect_url"] == f"udpin://127.0.0.1:{port}"
    assert not (run / "truth.csv").exists()  # no ground truth from an external vehicle
    msgs = read_tlog(run / "flight.tlog")
    kinds = Counter(m.get_type() for m in msgs)
    assert kinds["GLOBAL_POSITION_INT"] > 100 and kinds["SET_POSITION_TARGET_LOCAL_NED"] > 100
    assert {1, GCS_SYSID} <= {m.get_srcSystem() for m in msgs if m.get_type() == "HEARTBEAT"}
    header, cols, _ = read_table(run / "table.csv")
    assert header == list(TABLE_COLUMNS)
    assert np.isnan(cols["true_lat"]).all() and np.isfinite(cols["est_lat"]).all()
    assert s["metrics_seen"]["final_error_m"] < 0.3
    # Without ground truth, the report scores what the runner saw.
    rep = run_cli("report", "ext", "--format", "json", cwd=tmp_path)
    assert rep.returncode == 0 and json.loads(rep.stdout)["rows"][0]["run"] == s["metrics_seen"]


def test_external_vehicle_far_from_a1_is_refused_before_arming(tmp_path: Path):
    """A vehicle whose home is not at A1 (here PX4 SITL's default home, Zurich: 8 800 km of
    chord from the paper's field): the ready stage refuses instead of flying the transit."""
    proc, _ = _fly_external(tmp_path, [], "--out", "far", "--no-plots", "--json")
    assert proc.returncode == 1, proc.stderr
    s = json.loads(proc.stdout)
    assert s["outcome"] == "stage_failed" and s["failed_stage"] == "ready", s
    assert re.fullmatch(
        r"A1 is 8\d{3}\.\d km from the vehicle, more than "
        r"mission\.max_start_distance_m = 100 m: put the vehicle's home at A1 or raise the limit",
        s["reason"],
    ), s["reason"]
    stages = [e["stage"] for e in map(json.loads, (tmp_path / "far" / "events.jsonl").open())
              if e["kind"] == "stage"]  # fmt: skip
    assert stages == ["connect", "ready"]  # never armed


# --- killed, terminated -------------------------------------------------------------------------


def _ignore_sigint() -> None:  # what a non-interactive shell does for a background job
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start_and_wait_for_track(
    cwd: Path, run: str, speed: str, ignore_sigint: bool = False, *extra: str
):
    proc = subprocess.Popen([*CLI, "fly", "--from", A1, "--to", A2, "--sim-speed", speed,
                             "--out", run, *extra], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=_ignore_sigint if ignore_sigint else None)  # fmt: skip
    events = cwd / run / "events.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if events.exists() and '"stage": "track"' in events.read_text():
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    else:
        proc.kill()
        pytest.fail("tracking never started")
    time.sleep(0.3)  # a few sim seconds into the track
    # The fake and the fork server it was forked from (``fake_autopilot.forkserver``).
    return proc, descendants(proc.pid)


def test_sigkill_mid_track_leaves_a_readable_tlog_and_table(tmp_path: Path):
    proc, children = _start_and_wait_for_track(tmp_path, "killed", "10")
    assert any("fake_autopilot --connect" in cmdline(c) for c in children), "no fake under the CLI"
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=10)
    deadline = time.monotonic() + 5
    while any(alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(c) for c in children), "the fake autopilot outlived its parent"
    run = tmp_path / "killed"
    msgs = read_tlog(run / "flight.tlog")
    kinds = Counter(m.get_type() for m in msgs)
    assert kinds["HEARTBEAT"] and kinds["GLOBAL_POSITION_INT"] and kinds[
        "SET_POSITION_TARGET_LOCAL_NED"
    ]  # fmt: skip
    with open(run / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100 and rows[-1]["stage"] == "track"
    first = next(i for i, r in enumerate(rows) if r["lat"])  # the vehicle's first position
    assert all(r["t"] for r in rows) and all(r["lat"] for r in rows[first:])  # rows complete
    with open(run / "truth.csv", newline="") as f:
        assert len(list(csv.reader(f))) > 100
    s = json.loads((run / "summary.json").read_text())
    assert s["outcome"] == "running" and s["parameters"]["paper"]["a2"]
    # The end products can be rebuilt from what the kill left.
    exp = run_cli("export", "killed", cwd=tmp_path)
    assert exp.returncode == 0, exp.stderr
    header, cols, stages = read_table(run / "table.csv")
    assert header == list(TABLE_COLUMNS) and len(cols["t"]) == len(rows)
    assert stages[-1] == "track" and np.isfinite(cols["true_lat"]).all()
    from matplotlib.image import imread

    assert imread(run / "track.png").shape[0] > 100
    rep = run_cli("report", "killed", cwd=tmp_path)
    assert rep.returncode == 0 and "incomplete run (killed mid-flight?)" in rep.stdout


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_mid_track_makes_safe_and_exits_130(sig: signal.Signals, tmp_path: Path):
    """SIGTERM, and SIGINT to a run started with SIGINT ignored (a background job of a
    non-interactive shell: it used to fly on, deaf to kill -INT)."""
    proc, children = _start_and_wait_for_track(
        tmp_path,
        "term",
        "10",
        sig == signal.SIGINT,
        "--no-plots",  # the plots: test_plots_...
    )
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, (out, err)
    assert err.splitlines() == ["sitl-harness: interrupted; partial records in term"]
    events = [json.loads(x) for x in (tmp_path / "term/events.jsonl").read_text().splitlines()]
    assert {"kind": "safe", "action": "land"}.items() <= next(
        e for e in events if e["kind"] == "safe"
    ).items()
    assert events[-1]["kind"] == "end" and events[-1]["status"] == "cancelled"
    s = json.loads((tmp_path / "term/summary.json").read_text())
    assert s["outcome"] == "cancelled" and s["failed_stage"] == "track"
    assert s["files"]["table"] == "table.csv" and s["command"][:2] == ["sitl-harness", "fly"]
    # Left safe: the fake's last ground truth (written until it is stopped, after the runner
    # has returned) is on the ground and disarmed.
    with open(tmp_path / "term/truth.csv", newline="") as f:
        last = list(csv.DictReader(f))[-1]
    assert last["armed"] == "0" and abs(float(last["alt"])) < 0.3, last
    assert (tmp_path / "term/table.csv").is_file()
    assert not any(alive(c) for c in children)


# --- help and progress --------------------------------------------------------------------------


def test_help_on_every_command(tmp_path: Path):
    commands = [[], ["fly"], ["scenario"], ["scenario", "list"], ["scenario", "run"], ["report"],
                ["export"]]  # fmt: skip
    procs = [subprocess.Popen([*CLI, *c, "--help"], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for c in commands]  # fmt: skip
    helps = {}
    for c, p in zip(commands, procs, strict=True):
        out, err = p.communicate(timeout=30)
        assert p.returncode == 0 and err == "", (c, err)
        assert out.startswith("usage: sitl-harness" + "".join(f" {w}" for w in c)), out
        helps[" ".join(c)] = out
    fly_help = helps["fly"]
    for opt in ("--from", "--to", "--alt", "--speed-mps", "--law", "--control", "--sim-speed",
                "--seed", "--wind", "--connect", "--out", "--quiet", "--json"):  # fmt: skip
        assert opt in fly_help


def test_scenario_list(tmp_path: Path):
    proc = run_cli("scenario", "list", "--json", cwd=tmp_path)
    assert proc.returncode == 0
    items = {i["name"]: i for i in json.loads(proc.stdout)}
    assert set(items) == set(find_scenarios())
    assert items["flight_test_3"]["length_m"] == pytest.approx(16.424, abs=1e-3)
    text = run_cli("scenario", "list", cwd=tmp_path).stdout
    assert all(name in text for name in items)


def test_live_progress_on_a_terminal(tmp_path: Path):
    master, slave = pty.openpty()
    proc = subprocess.Popen([*CLI, "fly", "--from", A1, "--to", A2, "--sim-speed", "10",
                             "--out", "tty", "--no-plots"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=slave)  # fmt: skip
    os.close(slave)
    buf = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        buf += chunk
    os.close(master)
    out = proc.stdout.read().decode()
    proc.wait(30)
    assert proc.returncode == 0
    frames = [f.strip() for f in buf.decode().split("\r") if f.strip()]
    stages = {f.split()[1] for f in frames}
    assert {"connect", "takeoff", "track", "land"} <= stages
    tracking = [f for f in frames if "along" in f]
    assert tracking, frames
    # stage, along-track %, cross-track, achieved sim speed
    assert all("%" in f and "xt " in f and " m" in f and " x" in f for f in tracking)
    pct = [float(f.split("along")[1].split("%")[0]) for f in tracking]
    assert pct == sorted(pct) and pct[-1] > 50
    assert out.startswith("fly: completed")  # the summary on stdout, not mixed with progress
