"""Profile one lockstep flight on both sides: the harness (this process) and the fake autopilot
(its child, run under cProfile). Prints the top functions of each by own time.

    .venv/bin/python bench/profile_lockstep.py [SCENARIO] [--top N]

cProfile sees no lines of the fake's compiled step modules (fake_autopilot/native.py): each is
one entry such as ``{method 'step' of 'Simulation' objects}``. ``SITL_NATIVE=0`` profiles them
as Python (and so at the Python source's cost).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

from fake_autopilot import launcher
from sitl_harness import event_loop
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import find_scenarios, load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="flight_test_1")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="profile-lockstep-"))
    fake_prof = work / "fake.prof"
    plain = launcher.command_line

    def profiled(opts, faults_path):
        cmd = plain(opts, faults_path)
        return [cmd[0], "-m", "cProfile", "-o", str(fake_prof), *cmd[1:]]

    launcher.command_line = profiled  # the fake, under cProfile
    sc = load_scenario(find_scenarios()[args.scenario])
    prof = cProfile.Profile()
    t0 = time.monotonic()
    prof.enable()
    out = event_loop.run(fly(sc, FlightOptions(run_dir=work / "run")))
    prof.disable()
    wall = time.monotonic() - t0
    sim = out.result.stage_times["disarm"][1] if out.ok else float("nan")
    print(
        f"{args.scenario}: {out.result.status.value}, sim {sim:.1f} s in {wall:.2f} s wall "
        f"(x{out.result.achieved_speed:.1f} achieved); profiles in {work}"
    )
    for label, stats in (("harness", pstats.Stats(prof)), ("fake autopilot", None)):
        if stats is None:
            for _ in range(50):
                if fake_prof.exists():
                    break
                time.sleep(0.1)
            stats = pstats.Stats(str(fake_prof))
        print(f"\n== {label}: top {args.top} by own time")
        stats.sort_stats("tottime").print_stats(args.top)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
