"""Issue 2 speed target: at --speed 20 the fake autopilot keeps sim time within 5 % of 20x wall
time while a MAVSDK client streams offboard setpoints at 20 Hz of sim time and reads >= 4
telemetry streams.

    .venv/bin/python bench/bench_speed.py [--speed 20] [--sim-seconds 120]

Sim time is read the way the harness reads it: ATTITUDE time_boot_ms through MAVSDK.
"""

from __future__ import annotations

import argparse
import math
import time

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness import event_loop
from sitl_harness.drone import Drone


async def run(speed: float, sim_seconds: float) -> dict[str, float]:
    with launch(LaunchOptions(sim_speed=speed, seed=1)) as ap:
        d = Drone(speed)
        await d.connect(ap.mavsdk_url)
        await d.set_rates_for(20.0)
        await d.wait_until_ready()
        await d.set_takeoff_altitude(5.0)
        await d.arm()
        await d.takeoff()
        await d.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
        await d.start_offboard()
        # Stream setpoints at 20 Hz of sim time: a 10 m circle, so the vehicle really flies.
        samples: list[tuple[float, float]] = []
        sent = 0
        t0 = d.clock.now()
        t_next = t0
        while d.clock.now() - t0 < sim_seconds:
            t_next += 0.05
            await d.clock.sleep_until(t_next)
            w = 0.3 * (t_next - t0)
            await d.set_velocity_ned(3 * math.cos(w), 3 * math.sin(w), 0.0, math.degrees(w))
            sent += 1
            samples.append((time.monotonic(), d.clock._samples[-1][1]))
        streams_alive = sum(
            math.isfinite(x) for x in (d.tel.lat, d.tel.vn, d.tel.roll_deg, d.tel.battery_pct)
        )
        await d.stop_offboard()
        await d.close()
    (w0, s0), (w1, s1) = samples[10], samples[-1]
    achieved = (s1 - s0) / (w1 - w0)
    return {
        "speed_requested": speed,
        "speed_achieved": achieved,
        "deviation_pct": 100.0 * (achieved - speed) / speed,
        "setpoint_rate_sim_hz": sent / (s1 - samples[0][1]),
        "telemetry_streams_live": streams_alive,
        "wall_s": w1 - w0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--speed", type=float, default=20.0)
    p.add_argument("--sim-seconds", type=float, default=120.0)
    a = p.parse_args()
    r = event_loop.run(run(a.speed, a.sim_seconds))
    for k, v in r.items():
        print(f"{k:24s} {v:10.3f}")
    print("PASS" if abs(r["deviation_pct"]) <= 5.0 else "MISS", "(target: within 5 %)")


if __name__ == "__main__":
    main()
