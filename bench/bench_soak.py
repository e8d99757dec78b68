"""Soak throughput through Dask: the same GPS-dropout campaign on the embedded cluster and on an
external ``dask scheduler`` + W ``dask worker`` processes, side by side; then the campaign
report's build time over 100,000 synthetic results.

    .venv/bin/python bench/bench_soak.py [--runs 200] [--workers 2] [--matrix FILE]
                                         [--report-results 100000] [--only embedded|external]

Each campaign is the real soak command (``python -m sitl_harness.soak``) run as its own process,
as a user runs it, measured from the outside: missions per hour; the scheduling overhead per
mission (worker time not spent flying: ``(W x wall - sum of mission walls) / N``, in ms, so it
includes any idle worker); peak RSS of the client (its own ``VmHWM`` log) and of each Dask
worker process (sampled at 4 Hz); the largest mission process and fake autopilot. Target:
5,000 missions per hour on 2 cores once lockstep has landed. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from fake_autopilot import native
from sitl_harness.soak.dask_pool import dask_env

REPO = Path(__file__).resolve().parents[1]
DASK = str(Path(sys.executable).with_name("dask"))


def _hwm_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            out += [int(x) for x in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
    except OSError:
        pass
    return out


class PeakSampler:
    """Peak VmHWM of given pids (or of a process's Dask worker children), sampled at 4 Hz."""

    def __init__(self, pids: list[int] | None = None, parent: int | None = None) -> None:
        self.pids, self.parent = list(pids or []), parent
        self.peak: dict[int, int] = {}
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            pids = list(self.pids)
            if self.parent is not None:
                pids += [
                    c
                    for c in _children(self.parent)
                    if "spawn_main"
                    in Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")
                ]
            for p in pids:
                self.peak[p] = max(self.peak.get(p, 0), _hwm_kb(p))

    def stop(self) -> dict[int, int]:
        self._stop.set()
        self._t.join()
        return self.peak


def _soak(args: argparse.Namespace, out: Path, extra: list[str]) -> tuple[float, int]:
    cmd = [sys.executable, "-m", "sitl_harness.soak", str(args.matrix), "--runs", str(args.runs),
           "--workers", str(args.workers), "--seed", str(args.seed), "--out", str(out),
           "--quiet", *extra]  # fmt: skip
    print("command:", " ".join(cmd), flush=True)
    env = {k: v for k, v in os.environ.items() if k != "DASK_SCHEDULER_ADDRESS"}
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, cwd=REPO, env=env)
    sampler = PeakSampler(parent=p.pid) if not extra else None
    p.wait()
    wall = time.monotonic() - t0
    if sampler:
        args._embedded_peaks = sampler.stop()
    return wall, p.returncode


def _summary(name: str, out: Path, wall: float, rc: int, workers: int, peaks: dict) -> None:
    res = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines() if x.strip()]
    rs = [json.loads(x) for x in (out / "resources.jsonl").read_text().splitlines() if x.strip()]
    statuses: dict[str, int] = {}
    for r in res:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    n = len(res)
    flying = sum(r.get("worker_wall_s") or 0 for r in res)
    overhead_ms = (workers * wall - flying) / n * 1000 if n else float("nan")
    client_hwm = max(s.get("hwm_kb", 0) for s in rs if s["runs"] >= 0)
    mission_rss = max(r.get("worker_maxrss_kb") or 0 for r in res)
    fake_rss = max(r.get("fake_maxrss_kb") or 0 for r in res)
    hosts = sorted({str(r.get("worker_address")) for r in res})
    print(f"\n== {name}: exit {rc}; {n} missions in {wall:.1f} s wall on {workers} workers: "
          f"{n / wall * 3600:.0f} missions/hour")  # fmt: skip
    print(f"   outcomes {statuses}; flown again after harness starvation: "
          f"{sum(1 for r in res if r.get('starvation_retries'))}")  # fmt: skip
    print(f"   scheduling overhead per mission: {overhead_ms:.0f} ms (worker time not flying)")
    print(
        f"   peak RSS: client {client_hwm / 1024:.1f} MB; Dask workers "
        + (", ".join(f"{v / 1024:.0f} MB" for v in sorted(peaks.values())) or "in the client")
        + f"; largest mission process {mission_rss / 1024:.0f} MB, fake {fake_rss / 1024:.0f} MB"
    )
    print(f"   workers seen in the records: {len(hosts)}")


def _external(args: argparse.Namespace, out: Path, tmp: Path) -> None:
    sfile = tmp / "scheduler.json"
    env = {**os.environ, **dask_env()}  # the soak's Dask settings, as a user would set them
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    sched = [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
    worker = [DASK, "worker", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
    procs = [subprocess.Popen([*sched, "--scheduler-file", str(sfile)], **quiet)]
    try:
        while not (sfile.exists() and sfile.stat().st_size):
            time.sleep(0.1)
        address = json.loads(sfile.read_text())["address"]
        for _ in range(args.workers):
            procs.append(subprocess.Popen([*worker, "--scheduler-file", str(sfile)], **quiet))
        time.sleep(3)
        sampler = PeakSampler(pids=[p.pid for p in procs[1:]])
        wall, rc = _soak(args, out, ["--scheduler", address])
        peaks = sampler.stop()
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait()
    _summary(
        f"external scheduler + {args.workers} dask workers", out, wall, rc, args.workers, peaks
    )


def _report_bench(n: int, matrix: Path, tmp: Path) -> None:
    """The campaign report over ``n`` synthetic results (bench_soak_report.py)."""
    sys.path.insert(0, str(REPO / "bench"))
    from bench_soak_report import time_report, write_synthetic

    out = tmp / "synthetic"
    out.mkdir()
    write_synthetic(out, matrix, n, 0.05)
    print(f"\n== campaign report over {n} synthetic results:")
    print(time_report(out, matrix, plots=True))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", type=Path, default=REPO / "scenarios/soak/dropout.toml")
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("embedded", "external", "report"))
    ap.add_argument("--report-results", type=int, default=100_000)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average before {os.getloadavg()}", flush=True)
    print(f"fake autopilot: {native.status()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp_:
        tmp = Path(tmp_)
        if args.only in (None, "embedded"):
            out = tmp / "embedded"
            wall, rc = _soak(args, out, [])
            _summary(f"embedded LocalCluster, {args.workers} workers", out, wall, rc,
                     args.workers, args._embedded_peaks)  # fmt: skip
        if args.only in (None, "external"):
            _external(args, tmp / "external", tmp)
        if args.only in (None, "report"):
            _report_bench(args.report_results, args.matrix, tmp)
    print(f"load average after {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
