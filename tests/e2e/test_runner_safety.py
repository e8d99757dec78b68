"""The runner names the failing stage and leaves the vehicle safe, with its records written."""

from __future__ import annotations

import asyncio
import csv
import json

import pytest

from sitl_harness.mission import FlightOptions, fly
from sitl_harness.runner import ExitStatus, Progress, Stage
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
    out = await fly(sc, FlightOptions(sim_speed=sitl_config.speed, run_dir=tmp_path))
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
    opts = FlightOptions(sim_speed=sitl_config.speed, run_dir=tmp_path)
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
        for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmd = f.read().split(b"\0")
                with open(f"/proc/{pid}/stat") as f:
                    ppid = int(f.read().split()[3])
            except OSError:
                continue
            if ppid == os.getpid() and b"fake_autopilot" in cmd:
                mine.append(pid)
        for pid in mine:
            os.kill(pid, signal.SIGKILL)

    opts = FlightOptions(sim_speed=sitl_config.speed, run_dir=tmp_path)
    opts.progress = _mid_track(kill_the_fake)
    out = await asyncio.wait_for(fly(sc, opts), 30.0)
    assert len(mine) == 1, mine
    assert out.result.status == ExitStatus.STAGE_FAILED
    assert out.result.stage == Stage.TRACK
    assert "no timestamp from the vehicle" in out.result.reason
    assert json.loads((tmp_path / "summary.json").read_text())["outcome"] == "stage_failed"
