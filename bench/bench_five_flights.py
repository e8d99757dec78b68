"""The five paper flights one after another in one process: in lockstep at full speed (the
default, one grant ahead) and, side by side in the same run, in lockstep without the grant
ahead (``--no-pipeline``) and free-running at 10x (the pre-lockstep default).

Per flight: outcome, achieved speed factor (sim s per wall s from the first to the last clock
reading of the flight), wall time of the whole flight (launch and connect included), and CPU
seconds of the fake autopilot and of the harness per sim second (the fake's CPU includes its
start-up, measured alone and printed once; fakes are forked by this process's fork server,
whose own start-up is printed once too).

    .venv/bin/python bench/bench_five_flights.py [--free-speed 10] [--rounds 1]
    SITL_UVLOOP=0 .venv/bin/python bench/bench_five_flights.py   # on asyncio's own loop
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from fake_autopilot import forkserver, launcher, native, proc, simspeed
from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness import event_loop
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import find_scenarios, load_scenario


def _children_cpu() -> float:
    """CPU seconds of the fakes that have ended: exec'd (our children) or forked by our fork
    server (its children, reaped by it before it reports their exit)."""
    t = os.times()
    server = forkserver.shared(launcher.FAKE_PRELOAD).pid
    return t.children_user + t.children_system + proc.cpu_seconds(server, reaped_children=True)


def fake_startup_cpu() -> float:
    """CPU seconds a fake autopilot costs to start and stop without flying."""
    c0 = _children_cpu()
    with launch(LaunchOptions(lockstep=True)):
        pass
    return _children_cpu() - c0


async def flight(name: str, tmp: Path, lockstep: bool, speed: float, pipeline: bool = True) -> dict:
    sc = load_scenario(find_scenarios()[name])
    c_fake, c_self, w0 = _children_cpu(), time.process_time(), time.monotonic()
    opts = FlightOptions(sim_speed=speed, lockstep=lockstep, run_dir=tmp / name,
                         pipeline=pipeline)  # fmt: skip
    out = await fly(sc, opts)
    wall = time.monotonic() - w0
    sim = max(t1 for _, t1 in out.result.stage_times.values() if math.isfinite(t1))
    return {
        "name": name,
        "status": out.result.status.value,
        "speed": out.result.achieved_speed,
        "wall": wall,
        "sim": sim,
        "fake_cpu": (_children_cpu() - c_fake) / sim,
        "harness_cpu": (time.process_time() - c_self) / sim,
        "xt_rmse": out.truth.cross_track_rmse_m if out.truth else math.nan,
    }


def show(label: str, rows: list[dict]) -> None:
    print(f"\n{label}")
    print(f"{'flight':14s} {'outcome':10s} {'speed':>8s} {'wall s':>7s} {'sim s':>6s} "
          f"{'fake cpu/sim s':>14s} {'harness cpu/sim s':>17s} {'XT RMSE m':>9s}")  # fmt: skip
    for r in rows:
        print(f"{r['name']:14s} {r['status']:10s} {r['speed']:7.1f}x {r['wall']:7.2f} "
              f"{r['sim']:6.1f} {r['fake_cpu']:14.4f} {r['harness_cpu']:17.4f} "
              f"{r['xt_rmse']:9.4f}")  # fmt: skip
    speeds = [r["speed"] for r in rows]
    print(f"median achieved speed {statistics.median(speeds):.1f}x, "
          f"{sum(r['status'] == 'completed' for r in rows)}/{len(rows)} completed, "
          f"total wall {sum(r['wall'] for r in rows):.1f} s")  # fmt: skip


async def run(free_speed: float, rounds: int) -> None:
    names = sorted(n for n in find_scenarios() if n.startswith("flight_test_"))
    print(f"fake autopilot: {native.status()}")
    print(f"harness event loop: {event_loop.name()} (SITL_UVLOOP=0: asyncio's own)")
    print(f"fake autopilot start-up and stop alone: {fake_startup_cpu():.2f} s CPU")
    server = forkserver.shared(launcher.FAKE_PRELOAD).pid
    print(f"its fork server (started by the first launch, once a process): "
          f"{proc.cpu_seconds(server):.2f} s CPU")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            locked = [await flight(n, Path(tmp) / f"l{k}", True, simspeed.MAX) for n in names]
            turns = [
                await flight(n, Path(tmp) / f"t{k}", True, simspeed.MAX, pipeline=False)
                for n in names
            ]
            free = [await flight(n, Path(tmp) / f"f{k}", False, free_speed) for n in names]
            show(f"round {k + 1}: lockstep, --sim-speed max (one grant ahead)", locked)
            show(f"round {k + 1}: lockstep, --sim-speed max --no-pipeline", turns)
            show(f"round {k + 1}: free-running at {free_speed:g}x", free)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--free-speed", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=1)
    args = p.parse_args()
    event_loop.run(run(args.free_speed, args.rounds))


if __name__ == "__main__":
    main()
