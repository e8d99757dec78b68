"""The runner names the failing stage and leaves the vehicle safe, with its records written."""

from __future__ import annotations

import asyncio
import csv
import errno
import json
import subprocess
from pathlib import Path

import pytest

from fake_autopilot import proc
from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone
from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.records import RunRecorder
from sitl_harness.runner import ExitStatus, MissionRunner, Progress, Stage
from sitl_harness.scenario import find_scenarios, load_scenario

pytestmark = pytest.mark.sitl


def _truth(run_dir):
    with open(run_dir / "truth.csv", newline="") as f:
        return list(csv.DictReader(f))


def _mid_track(then):
    """A progress callback that calls ``then()`` once, a third of the way along the line (the
    runner calls it in sim time, so this is the same moment of the flight at any speed)."""
    done = []

    def on_progress(p: Progress) -> None:
        if not done and p.stage == "track" and p.along_pct > 33.0:
            done.append(p.t)
            then()

    return on_progress


def _scenario(**overrides):
    return load_scenario(find_scenarios()["flight_test_3"]).with_overrides(**overrides)


async def test_stage_timeout_names_the_stage_and_lands(tmp_path, sitl_config):
    sc = _scenario(**{"timeouts.climb_s": 0.5})
    out = await fly(sc, FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=tmp_path))
    assert out.result.status == ExitStatus.STAGE_FAILED
    assert out.result.stage == Stage.CLIMB
    assert "climb" in out.result.reason and "0.5 s" in out.result.reason
    last = _truth(tmp_path)[-1]
    assert last["armed"] == "0" and abs(float(last["d"])) < 0.05, "not landed and disarmed"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == "stage_failed" and summary["failed_stage"] == "climb"
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "safe" and e["action"] == "land" for e in events)


async def test_cancel_mid_track_lands_and_keeps_records(tmp_path, sitl_config):
    sc = _scenario()
    tasks: list[asyncio.Future] = []
    opts = FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=tmp_path)
    opts.progress = _mid_track(lambda: tasks[0].cancel())
    task = asyncio.ensure_future(fly(sc, opts))
    tasks.append(task)
    with pytest.raises(asyncio.CancelledError):
        await task
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == "cancelled" and summary["failed_stage"] == "track"
    rows = _truth(tmp_path)
    assert rows[-1]["armed"] == "0" and abs(float(rows[-1]["d"])) < 0.05
    assert any(r["mode"] == "Land" for r in rows), "the runner did not command a landing"
    with open(tmp_path / "telemetry.csv", newline="") as f:
        assert any(r["stage"] == "track" for r in csv.DictReader(f))


async def test_vehicle_gone_mid_track_is_a_stage_failure_not_a_hang(tmp_path, sitl_config):
    """Kill the fake autopilot while tracking: the runner reports the stage, it does not hang."""
    import os
    import signal

    sc = _scenario()
    mine: list[int] = []

    def kill_the_fake() -> None:
        # Ours: under this process (forked by its fork server), the one flying now.
        mine.extend(
            pid
            for pid in proc.descendants(os.getpid())
            if "-m fake_autopilot --connect" in proc.cmdline(pid)
        )
        for pid in mine:
            os.kill(pid, signal.SIGKILL)

    opts = FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=tmp_path)
    opts.progress = _mid_track(kill_the_fake)
    out = await asyncio.wait_for(fly(sc, opts), 30.0)
    assert len(mine) == 1, mine
    assert out.result.status == ExitStatus.STAGE_FAILED
    assert out.result.stage == Stage.TRACK
    # The runner knows its fake's process ended, and how; the make-safe path's requests say so
    # at once instead of each waiting out MAVSDK's retries on a vehicle that cannot answer.
    assert "the fake autopilot exited (killed by SIGKILL)" in out.result.reason
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e.get("kind") == "command_retry"], events
    failed = [e for e in events if e.get("kind") == "safe_failed"]
    assert len(failed) == 1 and "the fake autopilot exited" in failed[0]["reason"], events
    assert json.loads((tmp_path / "summary.json").read_text())["outcome"] == "stage_failed"


async def test_a_fake_gone_before_the_connect_fails_it_at_once_naming_how():
    """Without the exit check, MAVSDK's discovery would wait out its 30 s of wall time."""
    import math
    import time

    from sitl_harness.drone import VehicleError

    ap = launch(LaunchOptions(lockstep=True))
    try:
        ap.process.kill()
        ap.process.wait(5)
        d = Drone(math.inf, lockstep=True)
        d.vehicle_exit = ap.exit_reason
        t0 = time.monotonic()
        try:
            with pytest.raises(VehicleError, match=r"^connect: the fake autopilot exited \(killed"):
                await d.connect(ap.mavsdk_url, timeout_s=30.0)
            assert time.monotonic() - t0 < 5.0
        finally:
            await d.close()
    finally:
        ap.stop()


@pytest.fixture
def small_fs(tmp_path):
    """A 2 MiB tmpfs mounted for the test (root only), unmounted after it."""
    mnt = tmp_path / "small_fs"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for the full-disk test: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def _fill(fs: Path) -> None:
    """Write a file until the file system is full (ENOSPC), down to the last byte."""
    with open(fs / "filler", "wb", buffering=0) as f:
        for chunk in (1 << 16, 1 << 10, 1):
            try:
                while True:
                    f.write(b"\0" * chunk)
            except OSError as e:
                assert e.errno == errno.ENOSPC, e


def _assert_landed_and_disarmed(truth: Path) -> list[dict]:
    with open(truth, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[-1]["armed"] == "0" and abs(float(rows[-1]["d"])) < 0.05, "not landed, disarmed"
    assert any(r["mode"] == "Land" for r in rows), "the runner did not command a landing"
    return rows


async def test_full_disk_mid_track_lands_first_and_names_what_was_not_written(
    small_fs, tmp_path, sitl_config
):
    """The run directory fills up while tracking: the mission fails naming the write, the
    vehicle is landed and disarmed (the fake's truth log, kept off the full file system,
    shows it), and the outcome's summary lists every file that could not be written."""
    logs = tmp_path / "fake_logs"
    logs.mkdir()
    run = small_fs / "run"
    opts = FlightOptions(sim_speed=sitl_config.sim_speed, run_dir=run, fake_logs_dir=logs)
    opts.progress = _mid_track(lambda: _fill(small_fs))
    out = await asyncio.wait_for(fly(_scenario(), opts), 120.0)
    assert out.result.status == ExitStatus.RECORDS_FAILED, out.result.reason
    assert out.result.stage == Stage.TRACK
    assert "No space left on device" in out.result.reason
    assert "telemetry.csv" in out.result.reason or "events.jsonl" in out.result.reason
    _assert_landed_and_disarmed(logs / "truth.csv")
    unwritten = out.summary["unwritten"]
    assert "summary.json" in unwritten and "No space left" in unwritten["summary.json"]
    assert {"telemetry.csv", "events.jsonl"} & set(unwritten)
    assert out.summary["outcome"] == "records_failed"


class _RecorderWithABug(RunRecorder):
    """A recorder whose sample() raises after a while (not an OSError: a bug)."""

    def sample(self, row):
        super().sample(row)
        if row.get("stage") == "track" and self.rows > 0:
            raise RuntimeError("a bug in the sampler")


async def test_dead_sampler_fails_the_mission_and_lands(tmp_path, sitl_config):
    sc = _scenario()
    truth = tmp_path / "truth.csv"
    home = (sc.a1.lat_deg, sc.a1.lon_deg, sc.a1.alt_m)
    with launch(LaunchOptions(lockstep=True, home=home, truth_log=truth)) as ap:
        drone = Drone(sitl_config.sim_speed, lockstep=True)
        try:
            runner = MissionRunner(sc, drone, ap.mavsdk_url, _RecorderWithABug(tmp_path / "run"))
            result = await asyncio.wait_for(runner.run(), 120.0)
        finally:
            await drone.close()
    assert result.status == ExitStatus.HARNESS_ERROR and result.stage == Stage.TRACK
    assert "telemetry sampler died (RuntimeError: a bug in the sampler)" in result.reason
    _assert_landed_and_disarmed(truth)
    events = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert "arrived" not in kinds and kinds[-2:] == ["safe", "end"]


async def test_a_start_550_m_away_within_the_limit_is_flown_to(tmp_path, sitl_config):
    """``max_start_distance_m`` means what it says: A1 550 m from the vehicle's home, with the
    limit at 1 km, is flown to (about 2 min of transit at 5 m/s), not failed after the 30 s
    climb timeout."""
    sc = _scenario(**{"mission.max_start_distance_m": 1000.0})
    a1 = sc.a1
    home = TrackFrame(a1, GeoPoint(a1.lat_deg + 1e-3, a1.lon_deg)).to_geodetic(-550.0, 0.0, 0.0)
    truth = tmp_path / "truth.csv"
    opts = LaunchOptions(lockstep=True, home=(home[0], home[1], a1.alt_m), truth_log=truth)
    with launch(opts) as ap:
        drone = Drone(sitl_config.sim_speed, lockstep=True)
        try:
            runner = MissionRunner(sc, drone, ap.mavsdk_url, RunRecorder(tmp_path / "run"))
            result = await asyncio.wait_for(runner.run(), 240.0)
        finally:
            await drone.close()
    assert result.ok, f"{result.stage}: {result.reason}"
    t0, t1 = result.stage_times["climb"]
    assert t1 - t0 > sc.timeouts.climb_s, "a 550 m transit in under 30 s?"
    _assert_landed_and_disarmed(truth)


async def test_a_request_to_a_fake_gone_fails_at_once_naming_how(drone, sitl_config):
    """The ``drone`` fixture knows the process of the fake it launched: a request to a fake
    that has been killed fails at once with how it ended, not after MAVSDK's retries."""
    import os
    import signal
    import time

    from sitl_harness.drone import VehicleError

    if sitl_config.connect:
        pytest.skip("an external vehicle: not ours to kill")
    await drone.wait_until_ready()
    fakes = [
        p for p in proc.descendants(os.getpid()) if "-m fake_autopilot --connect" in proc.cmdline(p)
    ]
    assert len(fakes) == 1, fakes
    os.kill(fakes[0], signal.SIGKILL)
    end = time.monotonic() + 5.0
    while drone.vehicle_exit() is None and time.monotonic() < end:  # the fork server reaps it
        await asyncio.sleep(0.01)
    t0 = time.monotonic()
    with pytest.raises(
        VehicleError, match=r"^arm: the fake autopilot exited \(killed by SIGKILL\)"
    ):
        await drone.arm()
    assert time.monotonic() - t0 < 0.5


async def test_the_fakes_stderr_is_kept_in_the_run_directory(tmp_path):
    """A fake that cannot start leaves why in the run's fake_autopilot.log, as written (the
    flight names it too); a flight that goes well leaves the file, empty of errors."""
    sc = _scenario()
    out = await fly(sc, FlightOptions(run_dir=tmp_path / "bad", extra_params={"NO_SUCH": 1.0}))
    assert out.result.status == ExitStatus.STAGE_FAILED and out.result.stage == Stage.CONNECT
    assert "unknown parameter 'NO_SUCH'" in out.result.reason
    log = (tmp_path / "bad" / "fake_autopilot.log").read_text()
    assert "unknown parameter 'NO_SUCH'" in log, log
    out = await fly(sc, FlightOptions(run_dir=tmp_path / "good"))
    assert out.ok, out.result
    assert "error" not in (tmp_path / "good" / "fake_autopilot.log").read_text().lower()
