"""Issue 3 speed target: the five paper flights at sim speed >= 10 finish in well under two
minutes. Prints wall time and achieved speed factor per flight.

    .venv/bin/python bench/bench_five_flights.py [--speed 20]
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from pathlib import Path

from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import find_scenarios, load_scenario


async def run(speed: float) -> None:
    names = sorted(n for n in find_scenarios() if n.startswith("flight_test_"))
    total0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            sc = load_scenario(find_scenarios()[name])
            out = await fly(sc, FlightOptions(sim_speed=speed, run_dir=Path(tmp) / name))
            m = out.truth
            xt = f"{m.cross_track_rmse_m:.3f}" if m else "-"
            print(f"{name:15s} {out.result.status.value:10s} wall {out.wall_s:5.2f} s  "
                  f"speed {out.result.achieved_speed:5.2f}x  xtrack RMSE {xt} m")  # fmt: skip
    print(f"total wall {time.monotonic() - total0:.1f} s for {len(names)} flights at {speed}x")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--speed", type=float, default=20.0)
    asyncio.run(run(p.parse_args().speed))


if __name__ == "__main__":
    main()
