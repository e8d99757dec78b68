"""The soak command end to end: a real CI soak (20 missions, 2 workers), an interrupted soak
resumed without redoing or losing runs, bad inputs, and the matrix/criteria/report pieces.

Every soak here runs as its own process (``python -m sitl_harness.soak``), as a user runs it.
The big campaign is ``@pytest.mark.soak`` (deselected by default; ``pytest -m soak``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from run_once import run_once  # tests/e2e

from sitl_harness.soak import (
    Criteria,
    SoakError,
    build_report,
    load_matrix,
    main,
    parse_duration,
    plan,
    render_report,
)

REPO = Path(__file__).resolve().parents[2]
CI_MATRIX = REPO / "scenarios" / "soak" / "ci.toml"
pytestmark = pytest.mark.sitl
sys.path.insert(0, str(REPO / "tests" / "unit"))  # html_check, shared with the unit tests
from html_check import check_html  # noqa: E402


def _soak(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl_harness.soak", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _results(out: Path) -> list[dict]:
    """Every readable record, in file order (duplicates kept: the tests count them)."""
    path = out / "results.jsonl"
    if not path.exists():
        return []
    recs = []
    for x in path.read_bytes().splitlines():
        try:
            rec = json.loads(x)
        except ValueError:
            continue
        if isinstance(rec, dict):
            recs.append(rec)
    return recs


def _processes_mentioning(text: str) -> list[str]:
    """Command lines of live processes that mention ``text`` (our run directories)."""
    found = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append(cmd)
    return found


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] != "Z"


def _descendants(root: int) -> dict[int, str]:
    """Live descendants of ``root``: pid -> command line."""
    parent = {}
    for d in os.listdir("/proc"):
        st = _stat(int(d)) if d.isdigit() else None
        if st and st[0] != "Z":
            parent[int(d)] = int(st[1])
    found: dict[int, str] = {}
    frontier = {root}
    while frontier:
        frontier = {pid for pid, pp in parent.items() if pp in frontier and pid not in found}
        for pid in frontier:
            with contextlib.suppress(OSError):
                found[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return found


# -- the CI soak ------------------------------------------------------------------------------


def test_ci_soak_20_missions_2_workers(tmp_path):
    out = tmp_path / "ci"
    p = _soak(str(CI_MATRIX), "--workers", "2", "--out", str(out))
    stdout, stderr = p.communicate(timeout=400)
    res = _results(out)
    failed = [(r["run_id"], r["cell_key"], r["reasons"]) for r in res if r["status"] != "pass"]
    assert p.returncode == 0, f"exit {p.returncode}; failed: {failed}\n{stderr[-2000:]}"
    assert len(res) == 20 and len({r["run_id"] for r in res}) == 20
    assert not failed
    # A run lost to harness starvation (machine load) is flown again once, and says so.
    for r in res:
        if r.get("starvation_retries"):
            assert r["first_attempt"]["reasons"][0].startswith("harness: offboard setpoints")
    # Every mission flew its own fake autopilot (on whatever port the kernel gave it: it may
    # give a freed port again) and left nothing behind.
    assert all(isinstance(r["fake_port"], int) and r["fake_port"] > 0 for r in res)
    assert not any(r.get("leaks") for r in res)
    assert _processes_mentioning(str(out)) == []
    # Progress went to stderr as runs finished; the report to stdout and report.md; plots.
    assert "[soak] 20/20 done" in stderr
    # The progress line: done/total, pass rate, missions/h, ETA, and the workers connected.
    last = [x for x in stderr.splitlines() if x.startswith("[soak] 20/20 done")][-1]
    assert re.fullmatch(
        r"\[soak\] 20/20 done, pass 100% \(20\), crash 0, hang 0, \d+ running, 2 workers, "
        r"\d+/h, ETA 0m00s",
        last,
    ), last
    assert "Soak ci: 20/20 passed" in stdout
    md = (out / "report.md").read_text()
    assert "| cell | runs | pass |" in md and "no leak" in md
    for png in ("pass_rate.png", "cross_track_vs_duration.png", "recovery.png"):
        assert (out / "plots" / png).stat().st_size > 5000
    tags = check_html(out / "report.html")  # valid, every link resolves
    assert tags["svg"] == 8  # heatmap and box plots: 2 interfaces x 2 policies
    assert 'href="plots/pass_rate.png"' in (out / "report.html").read_text()
    # Faulted runs carry the measured fault window and the metrics of the report.
    off = [r for r in res if r["fault"] == "off"]
    assert off and all(abs(r["metrics"]["fault_s"] - 5.0) < 0.5 for r in off)
    assert all(r["metrics"]["xt_fault_max_m"] <= r["metrics"]["bound_m"] for r in off)
    assert all(r["metrics"]["recover_s"] is not None for r in off)
    outage = [r for r in res if r["fault"] == "link_outage"]
    assert outage and all(r["outcome"] == "failsafe" for r in outage)  # explained: link loss
    assert all(r["failsafe_explained"] == "link loss" for r in outage)
    man = json.loads((out / "soak.json").read_text())
    assert man["runs"] == 20 and man["seed"] == 0


# -- interrupted, then resumed ---------------------------------------------------------------

SMALL = """
[soak]
name = "small"
sim_speed = "max"
workers = 2
run_timeout_s = 90.0
seeds = 2

[matrix]
scenario = ["line20_velocity"]  # SHORT_LINE, beside the matrix
fault = ["none", "off"]
onset = ["along:0.3"]
duration_s = [3.0]
policy = ["continue", "hover"]
"""

# The soak's machinery (resume, kills, locks, shipping records back) does not need the 40 m
# line of the real campaigns: the same mission on a 20 m line at 3 m flies about half the sim
# time (track 8 s instead of 16, takeoff and landing shorter), and the fault (along:0.3, 3 s)
# still starts and ends on the line.
SHORT_LINE = """
[scenario]
name = "line20_velocity"
description = "20 m line to the north-east at 2.5 m/s, velocity control (soak tests)"

[paper]
a1 = [47.397742, 8.545594]
a2 = [47.397869192, 8.545781326]  # 20.0 m at a bearing of 45 deg

[mission]
altitude_m = 3.0
speed_m_s = 2.5
control = "velocity"
acceptance_radius_m = 0.3
control_rate_hz = 20.0
hold_s = 1.0

[guidance]
variant = "soft_landing"
omega_rad_s = 0.5
delta_rad_s = 0.6
phi_rad = 0.2
eps_m = 1.0
tilt_max_deg = 30.0

[environment]
gps_noise_m = 0.05
gps_noise_tau_s = 5.0
gps_rate_hz = 10.0
seed = 0

[timeouts]
hold_s = 20.0

[gps_loss]
policy = "continue"
"""


def small_matrix(tmp_path: Path, text: str = SMALL, name: str = "small.toml") -> Path:
    """The small soak matrix (``text``) at ``tmp_path/name``, its short line beside it."""
    (tmp_path / "line20_velocity.toml").write_text(SHORT_LINE)
    matrix = tmp_path / name
    matrix.write_text(text)
    return matrix


def test_interrupted_soak_resumes_without_redoing_or_losing_runs(tmp_path):
    matrix = small_matrix(tmp_path)
    out = tmp_path / "out"
    plain = ("--seed", "5", "--no-plots")  # the plots: test_ci_soak_20_missions_2_workers
    p = _soak(str(matrix), "--out", str(out), *plain)
    try:
        deadline = time.monotonic() + 120
        while len(_results(out)) < 3:
            assert p.poll() is None, p.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "no results"
            time.sleep(0.1)
        p.send_signal(signal.SIGINT)
        _, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, stderr[-2000:]
    assert "continue with --resume" in stderr
    first = (out / "results.jsonl").read_bytes()
    done = _results(out)
    assert 3 <= len(done) < 8
    assert _processes_mentioning(str(out)) == [], "workers or fake autopilots left running"
    # A kill while a line was being written leaves a torn tail: it is skipped (not trusted),
    # reported, and closed with a newline so the next record starts on its own line.
    torn = b'{"run_id": "r000007", "status": "pa'
    with open(out / "results.jsonl", "ab") as f:
        f.write(torn)
    p2 = _soak(str(matrix), "--out", str(out), *plain, "--resume")
    stdout, stderr = p2.communicate(timeout=300)
    assert p2.returncode in (0, 1), stderr[-2000:]
    assert "skipped 1 unreadable line(s)" in stderr
    after = (out / "results.jsonl").read_bytes()
    assert after.startswith(first + torn + b"\n"), "a finished run was lost or rewritten"
    res = _results(out)
    ids = [r["run_id"] for r in res]
    assert sorted(ids) == [f"r{k:06d}" for k in range(8)], ids  # each run exactly once
    assert [r["run_id"] for r in res[: len(done)]] == [r["run_id"] for r in done]
    assert "Soak small:" in stdout and "8 runs" in stdout
    # --no-plots: the report without its pictures, every link of report.html still resolving.
    assert (out / "report.md").is_file() and not (out / "plots").exists()
    check_html(out / "report.html")
    # Resuming again has nothing left to fly: it only reports.
    p3 = _soak(str(matrix), "--out", str(out), *plain, "--resume")
    p3.communicate(timeout=60)
    assert p3.returncode in (0, 1) and len(_results(out)) == 8
    # A resume with another seed (another soak) is refused.
    p4 = _soak(str(matrix), "--out", str(out), "--seed", "6", "--resume")
    _, err4 = p4.communicate(timeout=60)
    assert p4.returncode == 2 and "--seed 5" in err4


def _wait_for(cond, what: str, p: subprocess.Popen | None = None, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while not cond():
        if p is not None:
            assert p.poll() is None, p.communicate()[1][-2000:]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_sigkilled_soak_leaves_nothing_flying_and_resumes_each_run_once(tmp_path):
    """SIGKILL of the soak process: its workers and their fake autopilots die with it (no
    orphan re-parented to init keeps flying), and --resume flies every run id exactly once."""
    matrix = small_matrix(tmp_path)
    out = tmp_path / "out"
    p = _soak(str(matrix), "--out", str(out), "--seed", "5", "--quiet", "--no-plots")
    try:
        _wait_for(lambda: len(_results(out)) >= 2, "2 results", p)
        # Just after a result: a worker has started its next mission, which has seconds to go.
        n = len(_results(out))
        _wait_for(lambda: len(_results(out)) > n, "another result", p)
        _wait_for(lambda: len(_descendants(p.pid)) >= 2, "a worker and its fake", p)
        flying = _descendants(p.pid)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    done = _results(out)
    assert 2 <= len(done) < 8
    # Death signals are delivered at once; a fake gets 2 s for its SIGTERM shutdown.
    with contextlib.suppress(AssertionError):
        _wait_for(lambda: not any(map(_alive, flying)), "orphans to die", timeout=2)
    left = [(pid, cmd) for pid, cmd in flying.items() if _alive(pid)]
    assert left == [], "workers or fake autopilots left flying"
    assert _processes_mentioning(str(out)) == []
    p2 = _soak(str(matrix), "--out", str(out), "--seed", "5", "--resume", "--quiet", "--no-plots")
    _, stderr = p2.communicate(timeout=300)
    assert p2.returncode in (0, 1), stderr[-2000:]
    ids = [r["run_id"] for r in _results(out)]
    assert sorted(ids) == [f"r{k:06d}" for k in range(8)], ids  # each run exactly once
    assert _processes_mentioning(str(out)) == []


def _shipped_soak(tmp_path: Path) -> dict:
    matrix = small_matrix(tmp_path)
    out = tmp_path / "out"
    p = _soak(str(matrix), "--out", str(out), "--runs", "3", "--keep-passing", "client",
              "--quiet")  # fmt: skip
    second = []
    try:
        _wait_for(lambda: (out / "soak.json").exists(), "the first soak to start", p)
        for extra in ([], ["--resume"]):
            p2 = _soak(str(matrix), "--out", str(out), "--quiet", *extra)
            _, err = p2.communicate(timeout=60)
            second.append({"extra": extra, "returncode": p2.returncode, "stderr": err})
        _, err1 = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return {"returncode": p.returncode, "pid": p.pid, "stderr": err1, "out": str(out),
            "second": second}  # fmt: skip


@pytest.fixture(scope="module")
def shipped_soak(tmp_path_factory):
    """One small soak, ``--runs 3 --keep-passing client`` on the embedded cluster, and while it
    runs a second soak on its ``--out`` (fresh, then ``--resume``): one campaign for the two
    tests of what it leaves (its passing runs shipped back; the second soaks refused, its records
    untouched by them), flown once per pytest run (also under xdist, run_once). Returns the
    soak's exit code, pid, stderr and --out, and each second soak's arguments, code and stderr."""
    r = run_once(tmp_path_factory, "shipped_soak", _shipped_soak)
    r["out"] = Path(r["out"])
    return r


def test_a_second_soak_on_the_same_out_is_refused_in_one_line(shipped_soak):
    """While a soak runs on --out DIR, another soak on DIR (fresh or --resume) gets one line
    and exit 2, and the first one's records are untouched by it."""
    r = shipped_soak
    assert [x["extra"] for x in r["second"]] == [[], ["--resume"]]
    for x in r["second"]:
        err = x["stderr"]
        lines = err.strip().splitlines()
        assert x["returncode"] == 2, err[-2000:]
        assert len(lines) == 1 and "in use by another soak" in lines[0], err
        assert f"pid {r['pid']}" in lines[0]
    assert r["returncode"] in (0, 1), r["stderr"][-2000:]
    ids = [x["run_id"] for x in _results(r["out"])]
    assert sorted(ids) == ["r000000", "r000001", "r000002"], ids


def test_passing_runs_shipped_back_on_the_embedded_cluster(shipped_soak):
    """--keep-passing client: each passing run's whole directory comes back to --out/passed,
    named in its record; the HTML report stands beside report.md."""
    out = shipped_soak["out"]
    assert shipped_soak["returncode"] == 0, shipped_soak["stderr"][-2000:]
    res = _results(out)
    assert sorted(r["run_id"] for r in res) == ["r000000", "r000001", "r000002"]
    for r in res:
        assert r["status"] == "pass" and r["records"] == str(out / "passed" / r["run_id"])
        for name in ("summary.json", "truth.csv", "events.jsonl", "telemetry.csv"):
            assert (out / "passed" / r["run_id"] / name).stat().st_size > 0, name
    assert not (out / "failures").exists() and not (out / "work").exists()
    check_html(out / "report.html")
    assert _processes_mentioning(str(out)) == []


def test_a_corrupt_line_in_the_middle_is_skipped_not_truncating(tmp_path):
    """A corrupt line in the middle of results.jsonl is skipped and reported; the records
    after it still count (nothing is flown again, nothing deleted)."""
    matrix = small_matrix(tmp_path)
    m = load_matrix(matrix)
    out = tmp_path / "out"
    out.mkdir()
    manifest = {"version": 1, "matrix_digest": m.digest, "seed": 5, "runs": 4,
                "duration_s": None, "elapsed_s": 1.0}  # fmt: skip
    (out / "soak.json").write_text(json.dumps(manifest))
    lines = []
    for spec in plan(m, 5, 4):
        rec = {"run_id": spec.run_id, "k": spec.k, "seed": spec.seed, **spec.cell.to_dict(),
               "status": "pass", "reasons": [], "metrics": {}}  # fmt: skip
        lines.append(json.dumps(rec).encode() + b"\n")
    lines.insert(2, b'{"run_id": "r000002", "stat\xff\n')  # torn by a crash, then appended
    data = b"".join(lines)
    (out / "results.jsonl").write_bytes(data)
    p = _soak(str(matrix), "--out", str(out), "--seed", "5", "--resume")
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr[-2000:]
    assert (out / "results.jsonl").read_bytes() == data  # not truncated, nothing re-flown
    # Nothing to fly: no cluster session (it would log a sample at runs 0), only the report's.
    samples = [json.loads(x) for x in (out / "resources.jsonl").read_text().splitlines()]
    assert [x["runs"] for x in samples] == [-1]
    assert "skipped 1 unreadable line(s) (line 3)" in stderr
    assert "Soak small: 4/4 passed" in stdout
    assert "1 unreadable line(s) skipped (line 3)" in stdout


def test_a_second_replay_into_the_same_directory_is_refused_in_one_line(tmp_path, capsys):
    """A replay holds its --out's run-directory lock while it flies: another replay there
    (here: the lock held by this process, as a first replay holds it) gets one line, exit 2,
    and writes nothing."""
    from sitl_harness.records import RunDirLock

    out = tmp_path / "replay"
    out.mkdir()
    lock = RunDirLock(out)
    try:
        rc = main([str(CI_MATRIX), "--replay", "r000003", "--out", str(out)])
    finally:
        lock.release()
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert f"in use by another sitl-harness process (pid {os.getpid()})" in lines[0]
    assert lines[0].startswith("sitl-harness soak: error: ") and "Traceback" not in err
    assert [p.name for p in out.iterdir()] == [".sitl-harness.lock"]


# -- bad inputs ----------------------------------------------------------------------------------


def _bad_matrix(tmp_path: Path, text: str) -> str:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["/nonexistent/m.toml"], "cannot read the matrix file"),
        (["@bad:[soak"], "invalid TOML"),
        (["@bad:[soak]\nname='x'\n[matrix]\nscenario=['soak/lines/line40_velocity']\nfoo=1"],
         "matrix.foo: unknown key"),
        (["@bad:[matrix]\nscenario=['no_such_scenario']"], "unknown scenario"),
        (["@bad:[matrix]\nscenario=['soak/lines/line40_velocity']\nfault=['warp']"],
         "matrix.fault[0]: must be one of 'none'"),
        (["@bad:[matrix]\nscenario=['soak/lines/line40_velocity']\nonset=['along:2']"],
         "out of range"),
        (["@bad:[matrix]\nscenario=['soak/lines/line40_velocity']\nfault=['jump']\n"
          "[fault_knobs]\njump={jump_m=-3}"], "jump_m: must be in"),
        (["@bad:[matrix]\nscenario=['soak/lines/line40_velocity']\n[params]\nNO_SUCH=1"],
         "unknown parameter"),
        (["@ci", "--runs", "0"], "--runs must be in"),
        (["@ci", "--runs", "5", "--duration", "1h"], "not allowed with argument"),
        (["@ci", "--duration", "2 weeks"], "bad duration"),
        (["@ci", "--workers", "many"], "--workers must be an integer"),
        (["@ci", "--resume"], "--resume needs --out"),
        (["@ci", "--resume", "--out", "@tmp/none"], "nothing to resume"),
        (["@ci", "--out", "@tmp/full"], "exists and is not empty"),
        (["@ci", "--replay", "17"], "expected a run id"),
        (["@ci", "--replay", "r000001", "--out", "@tmp/full"], "exists and is not empty"),
        (["@ci", "--keep-passing", "cloud"], "invalid choice: 'cloud'"),
        (["@ci", "--sim-speed", "1000"], "sim speed must be in"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    argv = []
    for a in args:
        if a.startswith("@bad:"):
            a = _bad_matrix(tmp_path, a[5:])
        elif a == "@ci":
            a = str(CI_MATRIX)
        elif a.startswith("@tmp/"):
            a = str(tmp_path / a[5:])
        argv.append(a)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl-harness soak: error: "), err
    assert message in lines[0]
    assert "Traceback" not in err
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["x"]  # nothing written there


# -- the pieces, without flying --------------------------------------------------------------


def test_matrix_cells_plan_and_seeds():
    m = load_matrix(CI_MATRIX)
    assert len(m.cells) == 20 and m.full_runs == 20 and m.sim_speed == math.inf
    keys = [c.key for c in m.cells]
    assert len(set(keys)) == 20
    assert sum(c.fault == "none" for c in m.cells) == 4  # one baseline per scenario x policy
    runs = list(plan(m, 7, 45))
    assert [r.run_id for r in runs[:3]] == ["r000000", "r000001", "r000002"]
    assert {r.seed for r in runs[:20]} == {7} and {r.seed for r in runs[20:40]} == {8}
    assert runs[21].cell == runs[1].cell and runs[40].seed == 9
    assert {r.cell.index for r in runs[:20]} == set(range(20))  # a full pass visits every cell


def test_duration_parsing():
    assert parse_duration("2h") == 7200 and parse_duration("90m") == 5400
    assert parse_duration("1h30m") == 5400 and parse_duration("45s") == 45
    assert parse_duration("600") == 600
    for bad in ("", "h", "-5", "3d", "1x"):
        with pytest.raises(Exception, match="duration"):
            parse_duration(bad)


def test_criteria_bound_is_set_by_policy_and_duration():
    c = Criteria()
    assert c.bound_m("continue", 0.0) == 1.0 and c.bound_m("continue", 10.0) == 3.5
    assert c.bound_m("land", 5.0) == pytest.approx(3.0)
    assert Criteria.from_dict(c.to_dict()) == c


def test_matrix_criteria_override(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(
        "[matrix]\nscenario=['soak/lines/line40_velocity']\nfault=['off']\n"
        "[criteria]\nmax_touchdown_m_s=0.9\ncross_track={hover=[0.5, 0.1]}\n"
    )
    m = load_matrix(p)
    assert m.criteria.max_touchdown_m_s == 0.9
    assert m.criteria.bound_m("hover", 5.0) == pytest.approx(1.0)
    assert m.criteria.bound_m("continue", 5.0) == pytest.approx(2.25)  # default kept
    with pytest.raises(SoakError, match=r"cross_track\.sideways: unknown policy"):
        p.write_text(
            "[matrix]\nscenario=['soak/lines/line40_velocity']\n"
            "[criteria]\ncross_track={sideways=[1, 1]}\n"
        )
        load_matrix(p)


def test_report_from_results_file(tmp_path):
    """The report reads results.jsonl (streaming) and lists every failure with its seed and
    the command that flies it again."""
    m = load_matrix(CI_MATRIX)
    out = tmp_path / "out"
    out.mkdir()
    recs = []
    for k, spec in enumerate(plan(m, 3, 6)):
        ok = k != 4
        recs.append({
            "run_id": spec.run_id, "k": k, "seed": spec.seed, **spec.cell.to_dict(),
            "status": "pass" if ok else "fail",
            "reasons": [] if ok else ["cross-track 3.00 m during the fault > bound 2.25 m"],
            "failsafes": [], "outcome": "completed",
            "metrics": {"xt_fault_max_m": 0.1 * k, "recover_s": 1.0, "final_error_m": 0.05},
            "worker_wall_s": 3.0, "cpu_s": 2.5, "worker_maxrss_kb": 60000,
        })  # fmt: skip
    (out / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs) + '{"torn')
    rep = build_report(out, m, 3)
    assert rep["totals"] == {
        "runs": 6, "passed": 5, "failed_runs": 1, "crashes": 0, "hangs": 0, "leaks": 0,
        "starvation_reflown": 0,
    }  # fmt: skip
    text = render_report(rep, "text")
    assert "Soak ci: 5/6 passed" in text
    assert f"r000004 (seed 3, {recs[4]['cell_key']}): fail: cross-track" in text
    assert "--seed 3 --replay r000004" in text
    md = render_report(rep, "markdown")
    assert md.startswith("# Soak ci: 5/6 passed") and "| cell | runs | pass |" in md
    assert json.loads(render_report(rep, "json"))["totals"]["passed"] == 5


# -- the big campaign (not in CI) ---------------------------------------------------------------


@pytest.mark.soak
def test_big_dropout_soak(tmp_path):
    """200 missions of the big GPS-dropout matrix (``pytest -m soak``; bench/bench_soak.py
    times it)."""
    out = tmp_path / "big"
    p = _soak(str(REPO / "scenarios/soak/dropout.toml"), "--runs", "200", "--out", str(out))
    _, stderr = p.communicate(timeout=3 * 3600)
    assert p.returncode in (0, 1), stderr[-2000:]
    res = _results(out)
    assert len(res) == 200
    assert not [r for r in res if r["status"] in ("crash", "hang")]
    assert not [r for r in res if r.get("leaks")]
    rep = build_report(out, load_matrix(REPO / "scenarios/soak/dropout.toml"), 0)
    assert rep["resources"]["ok"], rep["resources"]
