"""The fake-autopilot process itself: bad arguments, ports, signals, readiness."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time

import pytest

from fake_autopilot.launcher import LaunchError, LaunchOptions, launch

FAKE = [sys.executable, "-m", "fake_autopilot"]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*FAKE, *args], capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--home", "91,8,400"], "latitude 91.0 outside [-90, 90]"),
        (["--home", "47,181,400"], "longitude 181.0 outside [-180, 180]"),
        (["--home", "nan,8,400"], "must be finite"),
        (["--home", "47,8"], "expected LAT,LON,ALT_AMSL"),
        (["--home", "a,b,c"], "not numbers"),
        (["--speed", "0"], "sim speed must be in"),
        (["--speed", "fast"], "not a number"),
        (["--connect", "tcp:1.2.3.4:5"], "expected udpout:HOST:PORT"),
        (["--connect", "udpout:10.0.0.7:14540"], "not on loopback"),
        (["--connect", "udpout:127.0.0.1:99999"], "out of range"),
        (["--param", "NO_SUCH=1"], "unknown parameter 'NO_SUCH'"),
        (["--param", "MPC_TILTMAX_AIR=120"], "outside [20.0, 89.0]"),
        (["--param", "SYS_FAILURE_EN=0.5"], "integer parameter"),
        (["--no-such-flag"], "unrecognized arguments"),
    ],
)
def test_bad_arguments_one_line_exit_2(args, words):
    r = _run(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert words in lines[0]
    assert "Traceback" not in r.stderr


def test_params_file_errors_name_the_line(tmp_path):
    f = tmp_path / "bad.params"
    f.write_text("# comment\nMIS_TAKEOFF_ALT 3\nCOM_OF_LOSS_T banana\n")
    r = _run("--params", str(f))
    assert r.returncode == 2
    assert f"{f}:3: COM_OF_LOSS_T: not a number" in r.stderr


def test_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = _run("--connect", f"udpin:127.0.0.1:{port}")
    assert r.returncode == 2
    assert f"cannot open udpin:127.0.0.1:{port}" in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_exit_on_signal(sig, tmp_path):
    truth = tmp_path / "truth.csv"
    p = subprocess.Popen(
        [*FAKE, "--connect", "udpin:127.0.0.1:0", "--ready-json", "--speed", "10",
         "--truth-log", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ready = json.loads(p.stdout.readline())
    assert ready["ready"] and ready["port"] > 0
    time.sleep(0.5)
    p.send_signal(sig)
    assert p.wait(10) == 0
    assert "Traceback" not in p.stderr.read()
    rows = truth.read_text().splitlines()
    assert rows[0].startswith("t,lat,lon,alt") and len(rows) > 10


def test_launcher_reports_the_process_error():
    with pytest.raises(LaunchError, match="outside"):
        launch(LaunchOptions(params={"MPC_TILTMAX_AIR": 150.0}))


def test_launcher_child_dies_with_parent(tmp_path):
    code = (
        "from fake_autopilot.launcher import launch, LaunchOptions; import os, sys;"
        "ap = launch(LaunchOptions()); print(ap.pid, flush=True); os._exit(0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    pid = int(out.stdout.strip())
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split()[2] == "Z":
                    break
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"fake autopilot {pid} outlived its parent")


@pytest.mark.parametrize("option", ["--params", "--faults"])
@pytest.mark.parametrize(
    "content",
    [b"\x89PNG\r\n\x1a\n\x00\x00\rIHDR\xff\xfe", b"MIS_TAKEOFF_ALT 3\n\x00\x01", b"[" * 100_000],
    ids=["binary", "nul", "deep"],
)
def test_unreadable_files_one_line_exit_2(tmp_path, option, content):
    f = tmp_path / "input"
    f.write_bytes(content)
    r = _run(option, str(f))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_help_says_what_the_options_take():
    r = _run("--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "--faults FILE" in text and "a JSON file" in text
    assert "without --signing-key anyone who can reach the port can arm" in text
    assert "datagrams from others are ignored" in text


@pytest.mark.parametrize(
    "args",
    [["--signing-key", "abc"], ["--signing-key", "zz" * 32], ["--signing-key-file", "/no/such"]],
)
def test_bad_signing_key_one_line_exit_2(args):
    r = _run(*args)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "signing-key" in r.stderr
    assert "Traceback" not in r.stderr


def test_exit_after_gcs_loss_counts_from_start():
    """No GCS ever heard: the process still exits (a launcher that died before connecting)."""
    p = subprocess.Popen(
        [*FAKE, "--connect", "udpin:127.0.0.1:0", "--ready-json", "--speed", "10",
         "--exit-after-gcs-loss", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert json.loads(p.stdout.readline())["ready"]
        t0 = time.monotonic()
        assert p.wait(10) == 0
        assert time.monotonic() - t0 >= 0.9
        assert "no GCS heartbeat for 1 s" in p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_a_negative_home_latitude_by_hand_is_data():
    """``--home -33.86,151.21,20`` (two words, south of the equator) is a coordinate, not an
    unknown option: the process starts there."""
    p = subprocess.Popen(
        [*FAKE, "--connect", "udpin:127.0.0.1:0", "--ready-json", "--home", "-33.86,151.21,20",
         "--exit-after-gcs-loss", "5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = p.stdout.readline()
        assert json.loads(line)["ready"], p.stderr.read()
    finally:
        p.terminate()
        p.wait(10)


async def test_a_full_disk_ends_the_logs_not_the_flight():
    """Truth log and tlog on /dev/full (every write: ENOSPC): the fake keeps flying and answers."""
    from sitl_harness.drone import Drone

    opts = LaunchOptions(lockstep=True, truth_log="/dev/full", tlog="/dev/full")
    with launch(opts) as ap:
        d = Drone(math.inf, lockstep=True)  # as fast as it computes: the disk is the point
        await d.connect(ap.mavsdk_url)
        try:
            await d.wait_until_ready(30.0)
            await d.arm()
            await d.takeoff(2.5)
            assert d.tel.in_air and abs(d.tel.rel_alt - 2.5) < 0.3
            assert ap.alive()
        finally:
            await d.close()
        assert "no more" in ap.stderr_text()


NESTED_STOP = """
import signal, sys, threading
from fake_autopilot.autopilot import AutopilotConfig, FakeAutopilot

ap = FakeAutopilot(AutopilotConfig(connect="udpin:127.0.0.1:0", lockstep=True))
signal.signal(signal.SIGUSR1, lambda *_: ap.stop())  # as SIGTERM's handler does

def tracer(frame, event, arg):
    # A second signal arrives inside stop(): with a threading.Event, inside Event.set while
    # it holds its lock (at notify_all), where the nested stop() waited for it forever; now
    # at stop()'s first call into Python code (contextlib.suppress).
    if event == "call" and frame.f_code.co_name in ("notify_all", "__init__"):
        sys.settrace(None)
        signal.raise_signal(signal.SIGUSR1)
    return tracer

sys.settrace(tracer)
ap.stop()
sys.settrace(None)
ap.run()  # returns at once: stopped
print("stopped")
"""


def test_a_signal_inside_stop_does_not_deadlock_the_fake():
    """PDEATHSIG's SIGTERM and a second signal close together: a lockstep fake left by a killed
    harness was found blocked for ever on the lock of its own stop flag."""
    out = subprocess.run(
        [sys.executable, "-c", NESTED_STOP], capture_output=True, text=True, timeout=20
    )
    assert out.returncode == 0 and out.stdout.strip() == "stopped", out.stderr[-2000:]
