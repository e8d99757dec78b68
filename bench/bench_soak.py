"""Soak throughput: fly >= 200 GPS-dropout missions and print missions per hour and peak memory.

    .venv/bin/python bench/bench_soak.py [--runs 240] [--workers 3] [--matrix FILE] [--out DIR]

Runs the real soak command (``python -m sitl_harness.soak``) as its own process, exactly as a
user would, and measures it from the outside: wall time, missions per hour, the soak
process's peak RSS (its ``VmHWM``, from its own resources log), the largest worker and fake
autopilot, and the machine's memory in use above the baseline (sampled at 4 Hz). Target: at
least 1000 missions per hour on a 2-core machine. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _mem_used_kb() -> int:
    info = {}
    for line in Path("/proc/meminfo").read_text().splitlines():
        k, v = line.split(":", 1)
        info[k] = int(v.split()[0])
    return info["MemTotal"] - info["MemAvailable"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", type=Path, default=REPO / "scenarios/soak/dropout.toml")
    ap.add_argument("--runs", type=int, default=240)
    ap.add_argument("--workers", type=int, default=3)
    ap.add_argument("--sim-speed", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="keep the soak here (default: tmp)")
    args = ap.parse_args()
    if args.runs < 200:
        print("bench_soak: use --runs >= 200", file=sys.stderr)
        return 2
    tmp = None
    out = args.out
    if out is None:
        tmp = tempfile.mkdtemp(prefix="bench-soak-")
        out = Path(tmp) / "soak"
    cmd = [
        sys.executable, "-m", "sitl_harness.soak", str(args.matrix), "--runs", str(args.runs),
        "--workers", str(args.workers), "--seed", str(args.seed), "--out", str(out), "--quiet",
    ]  # fmt: skip
    if args.sim_speed:
        cmd += ["--sim-speed", str(args.sim_speed)]
    print("command:", " ".join(cmd), flush=True)
    print(f"machine: {os.cpu_count()} CPUs, load average before {os.getloadavg()}", flush=True)
    base = _mem_used_kb()
    peak = [base]
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(0.25):
            peak[0] = max(peak[0], _mem_used_kb())

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=REPO)
    wall = time.monotonic() - t0
    stop.set()
    sampler.join()
    load_after = os.getloadavg()
    res = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines() if x.strip()]
    rsamples = [json.loads(x) for x in (out / "resources.jsonl").read_text().splitlines()]
    statuses: dict[str, int] = {}
    for r in res:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    worker_rss = max(r.get("worker_maxrss_kb") or 0 for r in res)
    fake_rss = max(r.get("fake_maxrss_kb") or 0 for r in res)
    achieved = sorted(r.get("achieved_speed") or 0 for r in res)
    during = [s for s in rsamples if s["runs"] >= 0]
    soak_hwm = max(s.get("hwm_kb", 0) for s in during)
    final_hwm = max(s.get("hwm_kb", 0) for s in rsamples)
    first, last = during[0], during[-1]
    child_max = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print()
    print(f"exit code {proc.returncode}; {len(res)} missions in {wall:.1f} s wall "
          f"({args.workers} workers): {len(res) / wall * 3600:.0f} missions/hour")  # fmt: skip
    reflown = sum(1 for r in res if r.get("starvation_retries"))
    print(f"outcomes: {statuses}; flown again after harness starvation: {reflown}")
    wall_p50 = sorted(r["worker_wall_s"] for r in res)[len(res) // 2]
    cpu_p50 = sorted(r.get("cpu_s") or 0 for r in res)[len(res) // 2]
    print(f"per mission: wall p50 {wall_p50:.2f} s, CPU p50 {cpu_p50:.2f} s, achieved sim "
          f"speed p50 {achieved[len(achieved) // 2]:.1f}x (min {achieved[0]:.1f}x)")  # fmt: skip
    print(f"peak RSS: soak process {soak_hwm / 1024:.1f} MB while flying (RSS "
          f"{first['rss_kb'] / 1024:.1f} -> {last['rss_kb'] / 1024:.1f} MB from the first to the "
          f"last run; threads {first['threads']} -> {last['threads']}, fds {first['fds']} -> "
          f"{last['fds']}), {final_hwm / 1024:.0f} MB with the final report and plots; largest "
          f"worker {worker_rss / 1024:.0f} MB, largest fake autopilot {fake_rss / 1024:.0f} MB "
          f"(largest process seen: {child_max / 1024:.0f} MB)")  # fmt: skip
    print(f"machine memory in use above the baseline, peak: {(peak[0] - base) / 1024:.0f} MB")
    print(f"load average after {load_after}")
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
