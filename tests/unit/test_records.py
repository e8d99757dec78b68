"""Flight records, the tlog relay, the end-of-run exports and the CLI's input parsers.

Real files, real sockets, real pymavlink decoding; no flight (those are in tests/e2e/test_cli.py).
"""

from __future__ import annotations

import argparse
import builtins
import csv
import itertools
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from fake_autopilot.battery import Battery
from fake_autopilot.vehicle import QuadParams
from sitl_harness import argtypes, records
from sitl_harness.cli.connect_url import parse_connect_url
from sitl_harness.cli.execute import Plan
from sitl_harness.cli.fly import common_plan
from sitl_harness.cli.main import build_parser, join_negative_values
from sitl_harness.cli.ui import Ui
from sitl_harness.cli.usage import DEFAULT_SIM_SPEED, UsageError
from sitl_harness.export import (
    TABLE_COLUMNS,
    line_geometry,
    merge_table,
    stage_times_from_events,
    write_geojson,
    write_table,
)
from sitl_harness.feasibility import BATTERY_RESERVE, battery_range_m
from sitl_harness.guidance import gains_for_speed
from sitl_harness.mission import line_scenario
from sitl_harness.records import (
    LOCK_FILE,
    RUN_FILES,
    TELEMETRY_COLUMNS,
    RelayError,
    RunDirBusy,
    RunDirLock,
    RunRecorder,
    TlogFile,
    TlogRelay,
    atomic_file,
    clear_run_files,
    is_temp_file,
    read_csv_columns,
    split_mavlink_frames,
    write_json_atomic,
)

A1 = (10.250546006300228, 105.96175657854099)
A2 = (10.2503975401149, 105.961759260749)


def _frames(n: int, sysid: int = 1) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for i in range(n):
        msg = (
            mav.heartbeat_encode(2, 12, 0, i, 3)
            if i % 2 == 0
            else mav.global_position_int_encode(i, 102505460, 1059617566, 5000, 5000, 0, 0, 0, 0)
        )
        out.append(msg.pack(mav))
    return out


def _read_tlog(path: Path) -> list:
    m = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    while (msg := m.recv_match()) is not None:
        msgs.append(msg)
    return msgs


# --- framing and tlog ---------------------------------------------------------------------------


def test_split_frames_recovers_each_frame_of_a_datagram():
    frames = _frames(5)
    assert split_mavlink_frames(b"".join(frames)) == frames
    # Junk before a frame is skipped; a truncated tail is kept, not silently lost.
    assert split_mavlink_frames(b"\x00\x01" + frames[0]) == [frames[0]]
    assert split_mavlink_frames(frames[0] + frames[1][:5]) == [frames[0], frames[1][:5]]


def test_split_frames_handles_mavlink1_and_signed_v2():
    v1 = bytes([0xFE, 2, 0, 1, 1, 0, 7, 7, 0xAA, 0xBB])  # len 2: 6 header + 2 payload + 2 crc
    signed = bytes([0xFD, 1, 0x01, 0, 0, 1, 1, 0, 0, 0, 9]) + b"\x00\x00" + b"S" * 13
    assert split_mavlink_frames(v1 + signed) == [v1, signed]


def test_tlog_file_is_read_by_pymavlink_with_its_timestamps(tmp_path: Path):
    path = tmp_path / "x.tlog"
    tlog = TlogFile(path)
    frames = _frames(4)
    tlog.write_datagram(frames[0] + frames[1], t_unix=1_700_000_000.25)
    tlog.write_datagram(frames[2], t_unix=1_700_000_001.5)
    tlog.flush()
    msgs = _read_tlog(path)  # readable while still open: flushed
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "GLOBAL_POSITION_INT", "HEARTBEAT"]
    assert msgs[0]._timestamp == pytest.approx(1_700_000_000.25, abs=1e-6)
    assert msgs[2]._timestamp == pytest.approx(1_700_000_001.5, abs=1e-6)
    tlog.close()


# --- the recorder -------------------------------------------------------------------------------


def test_recorder_rows_and_events_are_on_disk_before_close(tmp_path: Path):
    rec = RunRecorder(tmp_path / "run")
    rec.sample({"t": 1.0, "stage": "track", "lat": 10.25, "l": math.nan, "unknown": 3})
    rec.sample({"t": 1.05, "stage": "track", "lat": 10.2500001})
    rec.event(1.0, "stage", stage="track")
    # Not closed: what a kill would leave behind.
    with open(tmp_path / "run" / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(TELEMETRY_COLUMNS)
    assert [r["t"] for r in rows] == ["1", "1.05"]
    assert rows[0]["l"] == "" and rows[0]["lat"] == "10.25"
    assert rows[1]["alt"] == "" and len(rows[1]) == len(TELEMETRY_COLUMNS)  # missing: empty
    events = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    assert json.loads(events[0]) == {"t": 1.0, "kind": "stage", "stage": "track"}
    rec.write_summary({"outcome": "running"})
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == {"outcome": "running"}
    assert not list((tmp_path / "run").glob("*.tmp"))
    rec.close()


def test_recorder_without_a_directory_records_nothing(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a recorder that wrote relative paths would write here
    opened: list[str] = []
    real_open, real_os_open = builtins.open, os.open

    def spy_open(path, *a, **k):
        opened.append(str(path))
        return real_open(path, *a, **k)

    def spy_os_open(path, *a, **k):
        opened.append(str(path))
        return real_os_open(path, *a, **k)

    with monkeypatch.context() as m:
        m.setattr(builtins, "open", spy_open)
        m.setattr(os, "open", spy_os_open)
        rec = RunRecorder(None)
        rec.sample({"t": 0.0, "stage": "track", "lat": 1.0})
        rec.event(0.0, "stage", stage="track")
        rec.write_summary({"outcome": "completed"})
        rec.close()
    assert rec.rows == 1 and rec.truth_path is None and rec.tlog_path is None
    assert opened == [] and list(tmp_path.iterdir()) == []  # no file, not even a temporary one


def test_atomic_file_unique_temp_fsynced_and_nothing_left_on_error(tmp_path: Path, monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text("old")
    synced: list[int] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    # two writers open at once never share a temporary file
    with atomic_file(target) as a, atomic_file(target) as b:
        assert a.name != b.name
        temps = sorted(p.name for p in tmp_path.iterdir() if is_temp_file(p))
        assert len(temps) == 2 and all(t.startswith(".summary.json.") for t in temps)
        a.write("from a")
        b.write("from b")
    assert target.read_text() == "from a"  # b is closed first, a replaces it: whole files
    assert len(synced) == 4  # each file and the directory after each rename
    with pytest.raises(RuntimeError), atomic_file(target) as f:
        f.write("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "from a"  # the old file is kept
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left
    write_json_atomic(target, {"x": 1})
    assert json.loads(target.read_text()) == {"x": 1}
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_run_dir_lock_is_exclusive_and_dies_with_its_holder(tmp_path: Path):
    first = RunDirLock(tmp_path)
    with pytest.raises(RunDirBusy, match=f"pid {os.getpid()}"):
        RunDirLock(tmp_path)
    first.release()
    RunDirLock(tmp_path).release()
    # a holder killed with SIGKILL leaves the file, not the lock
    code = f"from sitl_harness.records import RunDirLock; RunDirLock(__import__('pathlib').Path({str(tmp_path)!r})); print('held', flush=True); __import__('time').sleep(60)"  # noqa: E501
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "held\n"
        with pytest.raises(RunDirBusy, match=f"pid {child.pid}"):
            RunDirLock(tmp_path)
    finally:
        child.kill()
        child.wait()
    RunDirLock(tmp_path).release(remove=True)
    assert not (tmp_path / LOCK_FILE).exists()


def test_clear_run_files_removes_only_run_files(tmp_path: Path):
    for name in [*RUN_FILES, "notes.txt"]:
        (tmp_path / name).write_text("x")
    clear_run_files(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


# --- the relay ----------------------------------------------------------------------------------


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def test_relay_forwards_both_ways_and_records_everything(tmp_path: Path):
    tlog = tmp_path / "flight.tlog"
    relay = TlogRelay("udpin", "127.0.0.1", 0, tlog)
    vehicle, gcs = _udp(), _udp()
    try:
        relay_port = int(relay.mavsdk_url.rsplit(":", 1)[1])
        up, down = _frames(2, sysid=1), _frames(2, sysid=245)
        vehicle.sendto(up[0], ("127.0.0.1", relay.listen_port))  # learn the vehicle
        time.sleep(0.2)
        gcs.sendto(down[0] + down[1], ("127.0.0.1", relay_port))  # learn the GCS, forward
        assert vehicle.recvfrom(2048)[0] == down[0] + down[1]
        vehicle.sendto(up[1], ("127.0.0.1", relay.listen_port))
        assert gcs.recvfrom(2048)[0] == up[1]
    finally:
        relay.close()
        vehicle.close()
        gcs.close()
    msgs = _read_tlog(tlog)
    assert len(msgs) == 4  # the vehicle's first datagram is recorded though nobody got it
    assert {m.get_srcSystem() for m in msgs} == {1, 245}


def test_relay_reports_a_port_in_use():
    holder = _udp()
    try:
        with pytest.raises(RelayError, match="already in use"):
            TlogRelay("udpin", "127.0.0.1", holder.getsockname()[1], None)
    finally:
        holder.close()


# --- exports ------------------------------------------------------------------------------------


def test_read_csv_skips_junk_rows_of_every_kind(tmp_path: Path):
    p = tmp_path / "t.csv"
    p.write_bytes(
        b"t,stage,x,gps_fault\n"
        b"0.0,ready,1,\n"
        b"0.05,tr\x00\x00ack,2,\n"  # NUL bytes (a torn write after a crash)
        b"0.1,track,\xff\xfe,\n"  # not UTF-8
        b"0.15,track,abc,\n"  # junk in a number column
        b"0.2,track,3,stuck\n"  # text in a text column is fine
        b'0.25,"track,4\n'  # an unterminated quote
        b"0.3,track,5,\n"
    )
    cols = read_csv_columns(p)
    assert cols["t"].tolist() == [0.0, 0.2, 0.3]
    assert list(cols["stage"]) == ["ready", "track", "track"]
    assert cols["x"].tolist() == [1.0, 3.0, 5.0] and list(cols["gps_fault"]) == ["", "stuck", ""]
    p.write_bytes(b"\xff\xd8\xff\xe0 binary \x00\x01")
    assert read_csv_columns(p) == {}
    p.write_bytes(b"")
    assert read_csv_columns(p) == {}


def test_read_csv_skips_a_line_cut_short_by_a_kill(tmp_path: Path):
    p = tmp_path / "t.csv"
    p.write_text("t,stage,x\n0.0,ready,1\n0.05,track,\n0.1,tr")
    cols = read_csv_columns(p)
    assert cols["t"].tolist() == [0.0, 0.05]
    assert list(cols["stage"]) == ["ready", "track"]
    assert cols["x"][0] == 1.0 and math.isnan(cols["x"][1])


def _read_line_by_line(path: Path, columns: set[str] | None = None) -> dict[str, list]:
    """The reference: every line parsed on its own (what ``read_csv_columns`` promises); with
    ``columns``, only they are read and only junk in them skips a row."""
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        lines = [x for x in f if "\0" not in x and "\ufffd" not in x]
    rows = []
    for line in lines:
        try:
            rows.extend(csv.reader([line]))
        except csv.Error:
            continue
    if not rows or not rows[0]:
        return {}
    header = rows[0]
    wanted = set(header) if columns is None else columns
    kept = []
    for r in rows[1:]:
        if len(r) != len(header):
            continue
        try:
            kept.append([
                x if k in {"stage", "mode", "gps_fault", "link_fault"} or k not in wanted
                else (math.nan if x == "" else float(x))
                for k, x in zip(header, r, strict=True)
            ])  # fmt: skip
        except ValueError:
            continue
    return {k: [r[i] for r in kept] for i, k in enumerate(header) if k in wanted}


def _same_columns(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for k, col in got.items():
        assert len(col) == len(want[k])
        if col.dtype == object:
            assert list(col) == want[k]
        else:
            assert np.array_equal(col, np.array(want[k], dtype=float), equal_nan=True)


def test_read_csv_is_line_by_line_parsing_on_any_junk(tmp_path: Path):
    """One reader over the whole file (fast) must give what parsing each line alone gives:
    quotes that run into the next line, stray carriage returns, empty cells, junk."""
    rng = np.random.default_rng(7)
    pieces = ["0", "1.5", "", "nan", '"', ",", "\n", "\r", "x", " ", '"a,b"', "\r\n", "-2e3",
              "track", "\x00", "\ufffd"]  # fmt: skip
    p = tmp_path / "t.csv"
    rows_seen = 0
    for _ in range(1500):
        head = ["t,stage,x,gps_fault\n", "a,b\n", "t,x,y,mode\n", ""][rng.integers(4)]
        body = "".join(pieces[i] for i in rng.integers(len(pieces), size=rng.integers(60)))
        p.write_text(head + body, encoding="utf-8")
        got = read_csv_columns(p)
        _same_columns(got, _read_line_by_line(p))
        rows_seen += len(next(iter(got.values()), []))
    assert rows_seen > 100  # the cases parse rows, not only refusals (136 with this seed)


def test_read_csv_in_one_pass_is_line_by_line_parsing(tmp_path: Path):
    """A clean file is read by numpy at once: it must give what each line parsed alone gives,
    for every way a cell can be written (numpy and float must refuse the same numbers), empty
    cells, both line ends, rows too short or too long, a last row cut, some columns read."""
    rng = np.random.default_rng(11)
    cells = ["0", "1.5", "", "nan", "-2e3", "track", "x", " ", "1_0", "+1", "inf", "-Infinity",
             "0x10", "1e999", " 2 ", "1.", ".5", "1e", "--1", "\t3", "٣", "nan(1)", "1j",
             "1,5", "7\r8", "", "3", "4.25"]  # fmt: skip
    p = tmp_path / "t.csv"
    at_once = 0
    for _ in range(3000):
        head = ["t,stage,x,gps_fault", "a,b", "t,x,y,mode", "t"][rng.integers(4)]
        width = head.count(",") + 1
        end = ["\n", "\r\n"][rng.integers(2)]
        rows = []
        for _ in range(rng.integers(6)):
            n = width + (0 if rng.random() < 0.9 else rng.choice([-1, 1]))
            weights = [0.3 if c in ("0", "1.5", "", "3", "4.25", "track") else 0.05 for c in cells]
            pick = rng.choice(len(cells), size=max(n, 0), p=np.array(weights) / sum(weights))
            rows.append(",".join(cells[i] for i in pick))
        text = head + end + "".join(r + end for r in rows)
        if rows and rng.random() < 0.2:
            text = text[: -rng.integers(1, 4)]  # a last row cut
        p.write_text(text, encoding="utf-8", newline="")
        columns = [None, {"t", "x"}, {"mode", "y"}, {"b"}][rng.integers(4)]
        _same_columns(read_csv_columns(p, columns=columns), _read_line_by_line(p, columns))
        at_once += records._columns_at_once(text, records.TEXT_COLUMNS, columns) is not None
    assert at_once > 300  # the fast path was taken, not only refused (839 with this seed)


def test_read_csv_of_some_columns_skips_a_row_only_for_junk_in_them(tmp_path: Path):
    p = tmp_path / "t.csv"
    p.write_text("t,x,y,mode\n0.0,1,2,Hold\n0.1,junk,3,Hold\n0.2,4,,Land\n0.3,5,6\n")
    cols = read_csv_columns(p, columns=("t", "y", "mode"))
    assert list(cols) == ["t", "y", "mode"]
    assert cols["t"].tolist() == [0.0, 0.1, 0.2] and list(cols["mode"]) == ["Hold", "Hold", "Land"]
    assert cols["y"][:2].tolist() == [2.0, 3.0] and math.isnan(cols["y"][2])
    assert read_csv_columns(p)["t"].tolist() == [0.0, 0.2]  # all read: junk in x skips 0.1


def test_read_csv_keeps_a_quoted_comma(tmp_path: Path):
    p = tmp_path / "t.csv"
    p.write_text('t,link_fault,x\n0.0,"loss 10%, latency",1\n0.1,,2\n')
    cols = read_csv_columns(p)
    assert list(cols["link_fault"]) == ["loss 10%, latency", ""] and cols["x"].tolist() == [1, 2]


def _synthetic_run(tmp_path: Path):
    """A run dir with telemetry at 20 Hz and truth at 50 Hz, offsets known."""
    sc = line_scenario(A1, A2, "synthetic", faults=[{"kind": "off", "at_s": 2.0,
                                                     "duration_s": 1.0}])  # fmt: skip
    fr = sc.frame
    run = tmp_path / "run"
    run.mkdir()
    t_tel = np.arange(0.0, 5.0, 0.05) + 0.013
    t_truth = np.arange(0.0, 5.2, 0.02)
    along = lambda t: 2.0 * t  # noqa: E731
    with open(run / "telemetry.csv", "w", newline="") as f:
        w = csv.DictWriter(f, TELEMETRY_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for t in t_tel:
            n, e = fr.point_at(along(t), 0.5)
            lat, lon, _ = fr.to_geodetic(n, e, 0.0)
            w.writerow({"t": t, "stage": "track" if t > 1 else "climb", "lat": lat, "lon": lon,
                        "alt": 5.0, "rel_alt": 5.0, "n": n, "e": e, "roll_deg": 1.0,
                        "along_m": along(t), "cross_m": 0.5,
                        "e_sat": 0.5, "delta_deg": -2.0, "sp_roll": 3.0, "gps_fix": 3})  # fmt: skip
    with open(run / "truth.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "lat", "lon", "alt", "d", "roll", "pitch", "yaw", "eph", "mode"])
        for t in t_truth:
            n, e = fr.point_at(along(t), 0.25)
            lat, lon, _ = fr.to_geodetic(n, e, 0.0)
            w.writerow([f"{t:.3f}", f"{lat:.9f}", f"{lon:.9f}", "5.0", "-5.0",
                        f"{t:.5f}", "0.1", "0", "0.4", "Offboard"])  # fmt: skip
    return sc, run, t_tel


def test_merge_table_pairs_each_sample_with_the_nearest_truth(tmp_path: Path):
    sc, run, t_tel = _synthetic_run(tmp_path)
    cols = merge_table(run, sc)
    assert list(cols) == list(TABLE_COLUMNS)
    assert len(cols["t"]) == len(t_tel)
    assert np.nanmax(np.abs(cols["truth_dt"])) <= 0.01 + 1e-9
    # truth roll is t rad in the file: nearest sample, converted to degrees
    np.testing.assert_allclose(cols["true_roll_deg"], np.degrees(t_tel + cols["truth_dt"]),
                               atol=1e-3)  # fmt: skip
    np.testing.assert_allclose(cols["true_cross_m"], 0.25, atol=2e-3)
    np.testing.assert_allclose(cols["est_cross_m"], 0.5, atol=2e-3)
    np.testing.assert_allclose(cols["true_along_m"], 2.0 * (t_tel + cols["truth_dt"]), atol=2e-3)
    assert (cols["est_d"] == -5.0).all() and (cols["eph"] == 0.4).all()
    assert (cols["e"] == 0.5).all() and (cols["sp_roll_deg"] == 3.0).all()
    assert set(cols["mode"]) == {"Offboard"}
    active = cols["fault_active"] == 1.0
    assert active.any() and (cols["t"][active] >= 2.0).all() and (cols["t"][active] < 3.0).all()
    write_table(run / "table.csv", cols)
    with open(run / "table.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(t_tel) and list(rows[0]) == list(TABLE_COLUMNS)


def test_merge_table_without_truth_leaves_truth_columns_empty(tmp_path: Path):
    sc, run, _ = _synthetic_run(tmp_path)
    (run / "truth.csv").unlink()
    cols = merge_table(run, sc)
    assert np.isnan(cols["true_lat"]).all() and np.isfinite(cols["est_lat"]).all()


def test_geojson_is_valid_rfc7946(tmp_path: Path):
    sc, run, _ = _synthetic_run(tmp_path)
    cols = merge_table(run, sc)
    stages = {"climb": [0.0, 1.0], "track": [1.0, 5.0]}
    write_geojson(run / "track.geojson", sc, cols, stages)
    doc = json.loads((run / "track.geojson").read_text())
    _assert_geojson(doc)
    roles = [f["properties"]["role"] for f in doc["features"]]
    assert roles.count("planned") == 1 and "flown_truth" in roles and "flown_estimate" in roles
    planned = next(f for f in doc["features"] if f["properties"]["role"] == "planned")
    assert planned["geometry"]["coordinates"] == [[A1[1], A1[0]], [A2[1], A2[0]]]
    assert {f["properties"].get("stage") for f in doc["features"]} >= {"climb", "track"}


def test_geojson_across_the_antimeridian_is_cut_there(tmp_path: Path):
    a1, a2 = (-16.5, 179.99995), (-16.5002, -179.99993)
    sc = line_scenario(a1, a2, "fiji")
    run = tmp_path / "run"
    run.mkdir()
    fr = sc.frame
    t = np.arange(0.0, 10.0, 0.05)
    n, e = fr.point_at_many(np.clip(2.5 * t, 0.0, fr.length_m))
    lat, lon, _ = fr.to_geodetic_many(n, e, 0.0)
    with open(run / "telemetry.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "stage", "lat", "lon", "alt"])
        w.writerows([f"{t[i]:.2f}", "track", f"{lat[i]:.9f}", f"{lon[i]:.9f}", "5"]
                    for i in range(len(t)))  # fmt: skip
    cols = merge_table(run, sc)
    doc = write_geojson(run / "track.geojson", sc, cols, {"track": [0.0, 10.0]})
    _assert_geojson(doc)
    by_role = {f["properties"]["role"]: f["geometry"] for f in doc["features"]}
    for role in ("planned", "flown_estimate"):
        g = by_role[role]
        assert g["type"] == "MultiLineString" and len(g["coordinates"]) == 2, role
        east, west = g["coordinates"]
        assert east[-1][0] == 180.0 and west[0][0] == -180.0 and east[-1][1:] == west[0][1:]
        assert all(p[0] > 0 for p in east) and all(p[0] < 0 for p in west)
        # the cut is on the great circle: where the frame's line meets 180 deg
        cut_lat = east[-1][1]
        along = np.linspace(0.0, fr.length_m, 20001)
        la, lo, _ = fr.to_geodetic_many(*fr.point_at_many(along), 0.0)
        k = int(np.argmin(np.abs(np.abs(lo) - 180.0)))
        assert cut_lat == pytest.approx(la[k], abs=2e-7)
    assert by_role["planned"]["coordinates"][0][0] == [a1[1], a1[0]]
    # samples exactly on the antimeridian (coordinates are rounded: 180.0 happens)
    on = line_geometry([[179.9, 0.0], [180.0, 0.1], [-180.0, 0.2], [-179.9, 0.3]])
    assert on["type"] == "MultiLineString"
    assert all(
        abs(q[0] - p[0]) <= 180 for ln in on["coordinates"] for p, q in itertools.pairwise(ln)
    )
    plain = [[1.0, 2.0], [3.0, 4.0]]
    assert line_geometry(plain) == {"type": "LineString", "coordinates": plain}


def _assert_geojson(doc: dict) -> None:
    """The RFC 7946 rules a map viewer relies on."""
    assert doc["type"] == "FeatureCollection" and isinstance(doc["features"], list)
    for f in doc["features"]:
        assert f["type"] == "Feature" and isinstance(f["properties"], dict)
        g = f["geometry"]
        assert g["type"] in ("Point", "LineString", "MultiLineString")
        lines = {"Point": [], "LineString": [g["coordinates"]]}.get(g["type"], g["coordinates"])
        for line in lines:
            assert len(line) >= 2
            # RFC 7946 §3.1.9: no segment crosses the antimeridian (it is cut there)
            assert all(abs(q[0] - p[0]) <= 180 for p, q in itertools.pairwise(line))
        positions = [g["coordinates"]] if g["type"] == "Point" else list(itertools.chain(*lines))
        for pos in positions:
            assert 2 <= len(pos) <= 3 and all(isinstance(v, float | int) for v in pos)
            assert -180 <= pos[0] <= 180 and -90 <= pos[1] <= 90


def test_stage_times_from_events_of_a_killed_run():
    ev = [{"t": 0.0, "kind": "stage", "stage": "connect"}, {"t": 1.0, "kind": "status"},
          {"t": 2.0, "kind": "stage", "stage": "track"}]  # fmt: skip
    st = stage_times_from_events(ev)
    assert st["connect"] == [0.0, 2.0] and st["track"][0] == 2.0 and math.isnan(st["track"][1])


# --- CLI input parsing --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, lat, lon", [("10.25,105.96", 10.25, 105.96), (" -33.86 , 151.21 ", -33.86, 151.21),
                       ("90,-180", 90.0, -180.0), ("1e1,2", 10.0, 2.0)],
)  # fmt: skip
def test_parse_latlon_accepts(text: str, lat: float, lon: float):
    assert argtypes.latlon(text) == (lat, lon)


@pytest.mark.parametrize(
    "text, fragment",
    [("90.0001,0", "outside [-90, 90]"), ("0,180.5", "outside [-180, 180]"),
     ("nan,0", "finite"), ("0,-inf", "finite"), ("a,b", "not a number"), ("1", "LAT,LON"),
     ("1,2,3", "LAT,LON"), ("1,", "LAT,LON"), ("", "LAT,LON"), ("1;2", "LAT,LON")],
)  # fmt: skip
def test_parse_latlon_rejects(text: str, fragment: str):
    with pytest.raises(argparse.ArgumentTypeError, match=fragment.replace("[", r"\[")):
        argtypes.latlon(text)


@pytest.mark.parametrize(
    "parse, text, message",
    [(argtypes.altitude, "120.5", "altitude must be > 0 and <= 120 m (the ceiling), got 120.5"),
     (argtypes.altitude, "0", "altitude must be > 0 and <= 120 m (the ceiling), got 0"),
     (argtypes.speed, "12.5", "speed must be > 0 and <= 12 m/s (the vehicle's limit), got 12.5"),
     (argtypes.timeout, "-1", "timeout must be in (0, 3600] s, got -1"),
     (argtypes.start_distance, "1e6", "distance must be in (0, 100000] m, got 1e+06")],
)  # fmt: skip
def test_bounded_numbers_say_the_rule(parse, text: str, message: str):
    with pytest.raises(argparse.ArgumentTypeError) as e:
        parse(text)
    assert str(e.value) == message
    assert parse("0.5") == 0.5


def test_fly_scenario_run_and_soak_share_sim_speed_seed_and_format():
    p = build_parser()
    fly = ["fly", "--from", "1,2", "--to", "1,3"]
    soak = ["soak", "m.toml"]
    for argv in (fly, ["scenario", "run", "x"], soak):
        args = p.parse_args([*argv, "--sim-speed", "max", "--seed", "7"])
        assert (args.sim_speed, args.seed) == (math.inf, 7)
        with pytest.raises(UsageError, match=r"--seed: seed must be in \[0, 2\^63\), got -1"):
            p.parse_args([*argv, "--seed=-1"])
        with pytest.raises(UsageError, match=r"--sim-speed: sim speed must be in \[0.05, 200\]"):
            p.parse_args([*argv, "--sim-speed", "0"])
    assert p.parse_args(fly).seed is None  # the scenario's, or 0
    assert p.parse_args(soak).seed == 0
    for argv in (soak, ["report", "r"], ["scenario", "run", "x"]):
        assert p.parse_args(argv).format == "text"
        assert p.parse_args([*argv, "--format", "markdown"]).format == "markdown"
        with pytest.raises(UsageError, match="--format: invalid choice: 'html'"):
            p.parse_args([*argv, "--format", "html"])


def test_negative_values_are_joined_to_their_option():
    argv = ["fly", "--from", "-33.86,151.21", "--to", "-33.87,151.2", "--wind", "-3,0", "--quiet"]
    assert join_negative_values(argv) == [
        "fly", "--from=-33.86,151.21", "--to=-33.87,151.2", "--wind=-3,0", "--quiet"
    ]  # fmt: skip
    # abbreviations argparse accepts, and every value option; "--" ends the options
    argv = ["fly", "--fro", "-.5,-179.9", "--t", "-0.6,179.9", "--max-start", "-1", "--", "-1,2"]
    assert join_negative_values(argv) == [
        "fly", "--fro=-.5,-179.9", "--t=-0.6,179.9", "--max-start=-1", "--", "-1,2"
    ]  # fmt: skip
    argv = ["fly", "--fro", "-33.86,151.21", "--to", "-33.87,-151.2", "--wind", "-1.5,0"]
    args = build_parser().parse_args(join_negative_values(argv))
    assert args.from_ == (-33.86, 151.21) and args.to == (-33.87, -151.2)
    assert args.wind == (-1.5, 0.0, 0.0)


@pytest.mark.parametrize("name", ["../../../outside", "a/b", "a\\b", "..", ".", "x\0y", " "])
def test_run_names_stay_one_path_component(name: str):
    with pytest.raises(argparse.ArgumentTypeError, match="name must"):
        argtypes.run_name(name)
    assert argtypes.run_name("flight-3_ok.v2") == "flight-3_ok.v2"


@pytest.mark.parametrize(
    "url, ok",
    [("udpin://0.0.0.0:14540", True), ("udp://:14540", True), ("udpout://127.0.0.1:14580", True),
     ("tcpout://localhost:5760", True), ("udpin://0.0.0.0:0", False), ("udpin://0.0.0.0", False),
     ("udpin://0.0.0.0:70000", False), ("http://x:1", False), ("14540", False),
     ("serial:///dev/no-such-tty:57600", False), ("udpout://:14540", False)],
)  # fmt: skip
def test_connect_url_syntax(url: str, ok: bool):
    if ok:
        assert parse_connect_url(url).port > 0
    else:
        with pytest.raises(UsageError, match="--connect"):
            parse_connect_url(url)


def test_a_url_without_host_listens_on_loopback_only(tmp_path: Path):
    assert parse_connect_url("udpin://:14540").host == "127.0.0.1"
    assert parse_connect_url("udpin://0.0.0.0:14540").host == "0.0.0.0"  # asked for
    relay = TlogRelay("udpin", "", 0, None)
    try:
        assert relay.listen_address[0] == "127.0.0.1"
    finally:
        relay.close()


def test_battery_range_follows_the_vehicle_model():
    p = QuadParams()
    # Independent estimate: hover endurance from the battery model, less the reserve and the
    # time off the line, scaled by the power ratio of cruise to hover.
    bat, hover_s = Battery(p), 0
    while bat.soc > 0:
        bat.step(1.0, p.weight_n)
        hover_s += 1
    assert 10.5 * 60 < hover_s < 12.5 * 60  # the docstring's ~11.5 min
    v, alt = 2.0, 5.0
    cruise = math.hypot(p.weight_n, p.horizontal_drag_n(v))
    ratio = Battery(p).electrical_power_w(p.weight_n) / Battery(p).electrical_power_w(cruise)
    off_line = alt / 1.5 + alt / 0.7 + 2.0 + 60.0
    expect = v * ((1 - BATTERY_RESERVE) * hover_s - off_line) * ratio
    got = battery_range_m(v, alt)
    assert got == pytest.approx(expect, rel=0.05)
    # Higher, windier, or a longer hold: shorter range. Faster: farther (less time hovering).
    assert battery_range_m(v, 100.0) < got
    assert battery_range_m(v, alt, wind_m_s=8.0) < got
    assert battery_range_m(v, alt, hold_s=120.0) < got
    assert battery_range_m(6.0, alt) > got


def test_fly_gains_meet_the_reaching_condition_at_every_speed():
    for v in (0.1, 0.5, 2.0, 5.0, 8.0, 12.0):
        omega, delta = gains_for_speed(v)
        w_max = 9.80665 * math.tan(math.radians(30.0)) / v
        assert 0 < omega < w_max and omega + delta <= w_max
        line_scenario(A1, A2, speed_m_s=v, guidance={"omega_rad_s": omega, "delta_rad_s": delta})
    assert gains_for_speed(2.0) == (0.5, 0.6)  # the flight tests' gains where they fit


def test_planning_takes_the_sim_speed_and_creates_nothing(tmp_path: Path, capsys):
    def plan(*extra: str, ui: Ui) -> Plan:
        argv = ["fly", "--from", "10.25,105.96", "--to", "10.2501,105.96", "--out",
                str(tmp_path / "r"), *extra]  # fmt: skip
        args = build_parser().parse_args(argv)
        return common_plan(args, [line_scenario((10.25, 105.96), (10.2501, 105.96))],
                                ["x"], argv, ui)  # fmt: skip

    assert plan("--sim-speed", "30", ui=Ui()).sim_speed == 30.0
    assert plan("--sim-speed", "max", ui=Ui()).sim_speed == math.inf
    assert plan(ui=Ui()).sim_speed == DEFAULT_SIM_SPEED == math.inf  # lockstep, full speed
    assert capsys.readouterr().err == ""  # lockstep: no speed is unsafe, nothing to warn of
    assert not (tmp_path / "r").exists()  # planning validates, it does not create
