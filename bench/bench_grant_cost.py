"""What one lockstep grant costs: a vehicle on the ground granted ``--sim-seconds`` with the
grant forced to each size; CPU per sim second of the harness and of the fake against grants per
sim second.

    .venv/bin/python bench/bench_grant_cost.py [--sim-seconds 120] [--grants 0.05 0.2 1.0]

The runner's 20 Hz consumers (sampler, law, wait polls) set the real grant at 0.05 s; the
slope between sizes is the cost of a grant round trip (MAVSDK's send, the marker's way back).
"""

from __future__ import annotations

import argparse
import math
import time

from fake_autopilot import proc
from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness import event_loop, lockstep
from sitl_harness.drone import Drone


async def run(sim_s: float, grant_s: float) -> tuple[float, float, float]:
    """(achieved speed, harness and fake CPU ms per sim second) with grants of ``grant_s``."""
    lockstep.MAX_GRANT_S = lockstep.IDLE_GRANT_S = grant_s
    ap = launch(LaunchOptions(lockstep=True, seed=1))
    d = Drone(math.inf, lockstep=True)
    try:
        await d.connect(ap.mavsdk_url)
        await d.wait_until_ready()
        c0, f0, w0 = time.process_time(), proc.cpu_seconds(ap.pid), time.monotonic()
        await d.clock.sleep(sim_s)
        cpu, fake = time.process_time() - c0, proc.cpu_seconds(ap.pid) - f0
        wall = time.monotonic() - w0
    finally:
        await d.close()
        ap.stop()
    return sim_s / wall, cpu / sim_s * 1000.0, fake / sim_s * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=120.0)
    ap.add_argument("--grants", type=float, nargs="+", default=[0.05, 0.2, 1.0])
    args = ap.parse_args()
    rows = [(g, *event_loop.run(run(args.sim_seconds, g))) for g in args.grants]
    print(f"{'grant s':>8} {'grants/sim s':>13} {'speed':>7} {'harness ms/sim s':>17} {'fake':>6}")
    for g, speed, ms, fake in rows:
        print(f"{g:8.2f} {1 / g:13.1f} {speed:6.0f}x {ms:17.2f} {fake:6.2f}")
    (g0, _, h0, f0), (g1, _, h1, f1) = rows[0], rows[-1]
    if g0 != g1:
        per = 1 / g0 - 1 / g1
        print(f"CPU per grant: harness {(h0 - h1) / per:.3f} ms, fake {(f0 - f1) / per:.3f} ms")


if __name__ == "__main__":
    main()
