"""Whole missions over a lossy MAVLink link (15 % loss both ways, 50 ms latency, 30 ms jitter):
how many complete, why the others failed, and how often the harness had to re-send a request
that MAVSDK gave up on (``command_retry`` events).

    .venv/bin/python bench/bench_lossy_link.py [--missions 20] [--workers 2] [--speed 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

from sitl_harness import event_loop
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import load_scenario, resolve_scenario

LINK = {"SIM_LINK_LOSS": 15.0, "SIM_LINK_LAT": 0.05, "SIM_LINK_JIT": 0.03}


async def one(
    seed: int, speed: float, tmp: Path, slots: asyncio.Semaphore
) -> tuple[bool, str, list[str]]:
    async with slots:
        sc = load_scenario(resolve_scenario("soak/lines/line40_velocity"))
        sc = sc.with_overrides(**{"environment.seed": seed})
        run_dir = tmp / f"seed{seed}"
        out = await fly(sc, FlightOptions(sim_speed=speed, run_dir=run_dir, extra_params=LINK))
        events = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
        retried = [e["request"] for e in events if e["kind"] == "command_retry"]
        why = "completed" if out.ok else f"{out.result.stage.value}: {out.result.reason}"
        print(f"seed {seed:3d}  {why}  re-sent: {', '.join(retried) or '-'}", flush=True)
        return out.ok, why, retried


async def run(missions: int, workers: int, speed: float) -> None:
    slots = asyncio.Semaphore(workers)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        results = await asyncio.gather(
            *(one(seed, speed, Path(tmp), slots) for seed in range(1, missions + 1))
        )
    ok = sum(r[0] for r in results)
    reasons = Counter(r[1] for r in results if not r[0])
    resent = Counter(x for r in results for x in r[2])
    print(f"{ok}/{missions} completed at {speed:g}x in {time.monotonic() - t0:.0f} s wall")
    for why, n in reasons.most_common():
        print(f"  failed {n}x: {why}")
    print(f"requests re-sent by the harness: {sum(resent.values())} {dict(resent)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--speed", type=float, default=10.0)
    a = p.parse_args()
    event_loop.run(run(a.missions, a.workers, a.speed))


if __name__ == "__main__":
    main()
