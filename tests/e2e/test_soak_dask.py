"""The soak on a Dask cluster: a real ``dask scheduler`` and two ``dask worker`` processes on
loopback (separate OS processes, as on separate hosts), started here. A worker SIGKILLed in
mid-mission has its mission flown again on the other and every run id is recorded exactly
once, with no fake autopilot left behind; bad --scheduler values are one line, exit 2."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_soak import (  # tests/e2e
    SMALL,
    _alive,
    _descendants,
    _results,
    _soak,
    _wait_for,
    check_html,
    small_matrix,
)

from sitl_harness.soak import load_matrix, plan

if importlib.util.find_spec("distributed") is None:  # installed? (importing it is ~0.3 s)
    pytest.skip("the soak on a Dask cluster needs distributed", allow_module_level=True)
pytestmark = pytest.mark.sitl

DASK = str(Path(sys.executable).with_name("dask"))


@contextlib.contextmanager
def _cluster(tmp_path: Path):
    """(address, [worker Popen, ...]); everything stopped afterwards."""
    sfile = tmp_path / "scheduler.json"
    common = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": tmp_path}
    procs = [
        subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sfile)],
            **common,
        )
    ]  # fmt: skip
    try:
        _wait_for(lambda: sfile.exists() and sfile.stat().st_size > 0, "the scheduler", procs[0])
        address = json.loads(sfile.read_text())["address"]
        workers = [
            subprocess.Popen(
                [DASK, "worker", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--scheduler-file", str(sfile)],
                **common,
            )
            for _ in range(2)
        ]  # fmt: skip
        procs += workers
        yield address, workers
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


@pytest.fixture
def cluster(tmp_path):
    """A cluster of its own, for a test that kills one of its workers."""
    with _cluster(tmp_path) as c:
        yield c


@pytest.fixture(scope="module")
def shared_cluster(tmp_path_factory):
    """One cluster for the campaigns that leave its two workers running (one that ends, one
    whose client is killed and resumed), one after the other, as a long-lived cluster serves
    them; each campaign has its own --out."""
    with _cluster(tmp_path_factory.mktemp("cluster")) as c:
        yield c


def _flying(worker: subprocess.Popen) -> dict[int, str]:
    """The mission processes (and their fakes) under a Dask worker."""
    return {pid: cmd for pid, cmd in _descendants(worker.pid).items() if "soak-r" in cmd}


def test_a_worker_killed_mid_mission_has_it_flown_again_and_recorded_once(tmp_path, cluster):
    address, workers = cluster
    matrix = small_matrix(tmp_path)
    out = tmp_path / "out"
    p = _soak(str(matrix), "--out", str(out), "--seed", "5", "--scheduler", address, "--no-plots")
    try:
        _wait_for(lambda: len(_results(out)) >= 1, "a first result", p, timeout=180)
        _wait_for(lambda: all(len(_flying(w)) >= 2 for w in workers), "both flying", p)
        victim = workers[0]
        flying = _flying(victim)
        run_ids = {c.split("soak-")[1][:7] for c in flying.values() if "soak-r" in c}
        assert len(run_ids) == 1, flying
        killed_run = run_ids.pop()
        victim.send_signal(signal.SIGKILL)
        victim.wait(10)
        stdout, stderr = p.communicate(timeout=400)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode in (0, 1), stderr[-3000:]
    res = _results(out)
    ids = [r["run_id"] for r in res]
    assert sorted(ids) == [f"r{k:06d}" for k in range(8)], ids  # each run exactly once
    again = next(r for r in res if r["run_id"] == killed_run)
    assert again["worker_pid"] == workers[1].pid  # flown again, on the other worker
    assert all(r["worker_host"] and r["worker_pid"] for r in res)
    # Its mission process and fake died with the killed worker.
    with contextlib.suppress(AssertionError):
        _wait_for(lambda: not any(map(_alive, flying)), "orphans", timeout=3)
    assert [pid for pid in flying if _alive(pid)] == []
    assert "Soak small:" in stdout and "8 runs" in stdout
    assert "workers" in stderr  # the progress line counts them


def test_failed_runs_come_back_with_their_records(tmp_path, shared_cluster):
    """A run that fails on a worker returns its whole run directory to the client's --out."""
    address, _ = shared_cluster
    # A cross-track bound no flight can hold: every faulted run fails, on the workers.
    matrix = small_matrix(
        tmp_path,
        SMALL.replace("seeds = 2", "seeds = 1")
        + "\n[criteria]\ncross_track = { continue = [0.0, 0.0], hover = [0.0, 0.0] }\n",
        "strict.toml",
    )
    out = tmp_path / "out"
    p = _soak(str(matrix), "--out", str(out), "--scheduler", address, "--runs", "4", "--quiet")
    _, stderr = p.communicate(timeout=400)
    assert p.returncode == 1, stderr[-3000:]
    failed = [r for r in _results(out) if r["status"] != "pass"]
    assert failed
    for r in failed:
        rec_dir = Path(r["records"])
        assert rec_dir.parent == out / "failures"
        for name in ("summary.json", "truth.csv", "events.jsonl"):
            assert (rec_dir / name).stat().st_size > 0, name
    # report.html: valid, every link resolves; each failure's row links its records and plots
    # (written for it at the end) and carries its --replay line.
    check_html(out / "report.html")
    page = (out / "report.html").read_text()
    for r in failed:
        for name in ("summary.json", "cross_track.png", "track.png", "truth.csv"):
            assert f'href="failures/{r["run_id"]}/{name}"' in page, name
        assert f"--seed 0 --replay {r['run_id']}</code>" in page


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("localhost:8786", "expected tcp://HOST:PORT"),
        ("tcp://127.0.0.1:99999", "expected tcp://HOST:PORT"),
        ("tcp://127.0.0.1:1", "cannot reach the Dask scheduler"),
    ],
)
def test_bad_scheduler_is_one_line_and_exit_2_before_anything_is_flown(tmp_path, value, message):
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "DASK_SCHEDULER_ADDRESS"}
    p = _soak(str(Path(__file__).parents[2] / "scenarios/soak/ci.toml"), "--out", str(out),
              "--scheduler", value, env=env)  # fmt: skip
    _, err = p.communicate(timeout=60)
    lines = err.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and message in lines[0], err
    assert not out.exists()


def test_a_client_killed_mid_campaign_resumes_to_the_same_campaign(tmp_path, shared_cluster):
    """SIGKILL of the client in mid-campaign, then --resume on the same cluster: every run of
    the plan (the uninterrupted campaign's run ids, cells and seeds) exactly once."""
    address, _ = shared_cluster
    matrix = small_matrix(tmp_path)
    out = tmp_path / "out"
    args = (str(matrix), "--out", str(out), "--seed", "5", "--scheduler", address, "--quiet",
            "--no-plots")  # fmt: skip
    p = _soak(*args)
    try:
        _wait_for(lambda: len(_results(out)) >= 2, "2 results", p, timeout=180)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert 2 <= len(_results(out)) < 8
    p2 = _soak(*args, "--resume")
    _, stderr = p2.communicate(timeout=400)
    assert p2.returncode in (0, 1), stderr[-3000:]
    res = _results(out)
    expected = {s.run_id: (s.cell.key, s.seed) for s in plan(load_matrix(matrix), 5, 8)}
    assert sorted(r["run_id"] for r in res) == sorted(expected)  # each once
    assert {r["run_id"]: (r["cell_key"], r["seed"]) for r in res} == expected
