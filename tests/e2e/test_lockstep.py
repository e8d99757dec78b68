"""Lockstep end to end (docs/lockstep.md): a flight is the same file for file at any requested
speed, under load and through a stall of the harness; another seed flies differently; every
stage timeout is still sim time and still names its stage.

Real parts throughout: the fake-autopilot process in lockstep, UDP, MAVSDK.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from pathlib import Path

import pytest
from busy_loops import busy_loops

from fake_autopilot import simspeed
from sitl_harness import event_loop
from sitl_harness.export import export_run
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.runner import ExitStatus, Progress, Stage
from sitl_harness.scenario import find_scenarios, load_scenario

pytestmark = pytest.mark.sitl

SCENARIO = "flight_test_3"  # velocity interface, the paper's soft-landing law
FILES = ("truth.csv", "telemetry.csv", "table.csv")


async def _fly(run_dir: Path, speed: float, seed: int | None = None, progress=None) -> dict:
    sc = load_scenario(find_scenarios()[SCENARIO])
    out = await fly(sc, FlightOptions(sim_speed=speed, seed=seed, run_dir=run_dir,
                                      progress=progress))  # fmt: skip
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    export_run(run_dir, plots=False)
    return {name: (run_dir / name).read_bytes() for name in FILES}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The flight at full speed: what every other run must reproduce."""
    return event_loop.run(_fly(tmp_path_factory.mktemp("ref"), simspeed.MAX))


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
