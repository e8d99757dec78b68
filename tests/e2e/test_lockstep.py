"""Lockstep end to end (docs/lockstep.md): a flight is the same file for file at any requested
speed, under load and through a stall of the harness; another seed flies differently; every
stage timeout is still sim time and still names its stage.

Real parts throughout: the fake-autopilot process in lockstep, UDP, MAVSDK.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import statistics
import time
from pathlib import Path

import pytest
from busy_loops import busy_loops
from run_once import run_once

from fake_autopilot import simspeed
from sitl_harness import event_loop
from sitl_harness.export import export_run
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.runner import ExitStatus, Progress, Stage
from sitl_harness.scenario import find_scenarios, load_scenario

pytestmark = pytest.mark.sitl

SCENARIO = "flight_test_3"  # velocity interface, the paper's soft-landing law
FILES = ("truth.csv", "telemetry.csv", "table.csv")


async def _fly(
    run_dir: Path, speed: float, seed: int | None = None, progress=None, pipeline: bool = True
) -> dict:
    sc = load_scenario(find_scenarios()[SCENARIO])
    out = await fly(sc, FlightOptions(sim_speed=speed, seed=seed, run_dir=run_dir,
                                      progress=progress, pipeline=pipeline))  # fmt: skip
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    export_run(run_dir, plots=False)
    return {"_dir": run_dir, **{name: (run_dir / name).read_bytes() for name in FILES}}


def _flown_once(tmp_path_factory, name: str, pipeline: bool) -> dict:
    """A flight at full speed shared by this module's tests, flown once per pytest run (also
    when xdist spreads them over workers: ``run_once``); its files as ``_fly`` returns them."""

    def produce(run_dir: Path) -> str:
        event_loop.run(_fly(run_dir, simspeed.MAX, pipeline=pipeline))
        return str(run_dir)

    run_dir = Path(run_once(tmp_path_factory, name, produce))
    return {"_dir": run_dir, **{f: (run_dir / f).read_bytes() for f in FILES}}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The flight at full speed: what every other run must reproduce."""
    return _flown_once(tmp_path_factory, "lockstep_reference", pipeline=True)


@pytest.fixture(scope="module")
def unpipelined(tmp_path_factory) -> tuple[dict, Path]:
    """The same flight at full speed without the grant ahead, and its run directory."""
    files = _flown_once(tmp_path_factory, "lockstep_unpipelined", pipeline=False)
    return files, files["_dir"]


def _assert_same(files: dict, reference: dict) -> None:
    for name in FILES:
        assert files[name] == reference[name], f"{name} differs from the full-speed flight"


async def test_same_seed_same_files_at_another_speed(reference, tmp_path):
    """Asked for at most 40x instead of max: byte-identical truth, telemetry and table."""
    _assert_same(await _fly(tmp_path, 40.0), reference)


def test_same_files_on_the_other_event_loop(reference, tmp_path):
    """The reference flew on the harness's loop (uvloop; asyncio's own with SITL_UVLOOP=0). The
    other loop runs the tasks in its own way and its own time, and the files are the same: sim
    time is the vehicle's."""
    import uvloop  # a dependency (pyproject)

    on_uvloop = event_loop.name() == "uvloop"
    loops: list[str] = []

    async def fly_there() -> dict:
        loops.append(type(asyncio.get_running_loop()).__module__)
        return await _fly(tmp_path, simspeed.MAX)

    other = asyncio.new_event_loop if on_uvloop else uvloop.new_event_loop
    with asyncio.Runner(loop_factory=other) as runner:
        files = runner.run(fly_there())
    assert len(loops) == 1 and loops[0].startswith("uvloop") != on_uvloop, loops
    _assert_same(files, reference)


async def test_another_seed_flies_differently(reference, tmp_path):
    other = await _fly(tmp_path, simspeed.MAX, seed=12345)
    assert other["truth.csv"] != reference["truth.csv"]
    assert other["table.csv"] != reference["table.csv"]


async def test_same_files_with_a_busy_loop_on_every_core(reference, tmp_path):
    with busy_loops(os.cpu_count() or 2):
        files = await _fly(tmp_path, simspeed.MAX)
    _assert_same(files, reference)


async def test_a_stalled_harness_does_not_bend_time(reference, tmp_path):
    """The harness's event loop blocked for 2 s of wall time mid-track (a stall of Python,
    MAVSDK's callbacks and all): sim time stops with it, so the files are unchanged."""
    stalled: list[float] = []

    def stall_mid_track(p: Progress) -> None:
        if not stalled and p.stage == "track" and p.along_pct > 40.0:
            t0 = time.monotonic()
            time.sleep(2.0)
            stalled.append(time.monotonic() - t0)

    files = await _fly(tmp_path, simspeed.MAX, progress=stall_mid_track)
    assert stalled and stalled[0] >= 2.0
    _assert_same(files, reference)


@pytest.mark.parametrize(
    ("stage", "key", "timeout_s"),
    [
        (Stage.READY, "timeouts.ready_s", 0.2),
        (Stage.TAKEOFF, "timeouts.takeoff_s", 2.0),
        (Stage.CLIMB, "timeouts.climb_s", 1.0),
        (Stage.HOLD, "timeouts.hold_s", 0.3),
        (Stage.LAND, "timeouts.land_s", 1.5),
    ],
)
async def test_every_stage_timeout_is_sim_time_and_names_the_stage(stage, key, timeout_s, tmp_path):
    overrides = {key: timeout_s, "mission.hold_s": 0.0}  # hold_s <= timeouts.hold_s
    sc = load_scenario(find_scenarios()[SCENARIO]).with_overrides(**overrides)
    out = await fly(sc, FlightOptions(run_dir=tmp_path))
    assert out.result.status == ExitStatus.STAGE_FAILED
    assert out.result.stage == stage, out.result.reason
    assert f"{timeout_s:g} s (sim)" in out.result.reason
    t0 = json.loads((tmp_path / "summary.json").read_text())["stage_times"][stage.value][0]
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    # The stage failed when its sim-time budget ran out (to one 50 ms poll): the make-safe
    # action (or, on the ground, the end) follows at once.
    t_fail = next(e["t"] for e in events if e["kind"] in ("safe", "end"))
    assert timeout_s - 1e-6 <= t_fail - t0 <= timeout_s + 0.06, (t0, t_fail)


async def test_without_the_pipeline_same_files_at_another_speed(unpipelined, reference, tmp_path):
    """The grant ahead is a choice of the flight (summary.json's ``pipeline``), not of the
    speed: without it a flight is just as reproducible, and differs from the pipelined one."""
    files, _ = unpipelined
    _assert_same(await _fly(tmp_path, 40.0, pipeline=False), files)
    assert files["truth.csv"] != reference["truth.csv"]


def _setpoint_lags(run_dir: Path) -> list[float]:
    """For each velocity setpoint the harness logged (telemetry.csv, track stage), how long
    after its row's time it first reached the vehicle (flight.tlog: the fake stamps each
    frame it receives with the sim time it is at, on the epoch its own frames' time_boot_ms
    gives)."""
    from pymavlink import mavutil

    rows = {}
    with open(run_dir / "telemetry.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r["stage"] == "track" and r["sp_vn"]:
                key = tuple(round(float(r[c]), 5) for c in ("sp_vn", "sp_ve", "sp_vd"))
                rows.setdefault(key, float(r["t"]))
    tlog = mavutil.mavlink_connection(str(run_dir / "flight.tlog"), dialect="common")
    epoch0, arrived = None, {}
    while (m := tlog.recv_match()) is not None:
        if epoch0 is None and m.get_type() == "ATTITUDE":
            epoch0 = m._timestamp - m.time_boot_ms * 1e-3
        elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and epoch0 is not None:
            arrived.setdefault((round(m.vx, 5), round(m.vy, 5), round(m.vz, 5)),
                               m._timestamp - epoch0)  # fmt: skip
    return [arrived[k] - t for k, t in rows.items() if k in arrived]


async def test_the_pipeline_applies_a_setpoint_one_control_period_later(reference, unpipelined):
    """With the grant ahead, the vehicle flies period k+1 while the law computes from the state
    at k, so that setpoint reaches it one control period (50 ms here) later than without."""
    pipelined_dir = reference["_dir"]
    lags = {
        "pipeline": _setpoint_lags(pipelined_dir),
        "none": _setpoint_lags(unpipelined[1]),
    }
    for name, lag in lags.items():
        assert len(lag) > 150, (name, len(lag))  # ~200 setpoints in the track stage
    med = {name: statistics.median(lag) for name, lag in lags.items()}
    period = 1.0 / load_scenario(find_scenarios()[SCENARIO]).mission.control_rate_hz
    assert med["pipeline"] - med["none"] == pytest.approx(period, abs=0.0045), med
    for name, lag in lags.items():  # each as late as the others, to a 4 ms step (a setpoint
        # repeated in two periods, as at the end of the line, is matched to the first)
        near = [x for x in lag if abs(x - med[name]) < 0.0045]
        assert len(near) >= 0.95 * len(lag), (name, sorted(lag)[:5], sorted(lag)[-5:])
