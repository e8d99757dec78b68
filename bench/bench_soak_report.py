"""The campaign report at scale: N synthetic results (default 100,000) of a matrix written to
``results.jsonl``, then ``report.md`` and ``report.html`` built from it, each step timed, with
the process's peak RSS before and after the report (wall and CPU seconds: the CPU figure
holds on a loaded machine).

    .venv/bin/python bench/bench_soak_report.py [--results 100000]
        [--matrix scenarios/soak/full.toml] [--fail 0.05] [--plots] [--keep DIR] [--profile]

The records look like a real soak's (plan order, cells, seeds; 5 % failures with a reason;
cross-track, recovery and final-error metrics). ``--plots`` also times the PNGs of
``write_plots``; ``--profile`` prints the top of a cProfile of the report build. Not a test.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_synthetic(out: Path, matrix: Path, n: int, fail: float, seed: int = 1) -> None:
    """``out/results.jsonl`` with ``n`` records of ``matrix``'s plan (seed 0)."""
    from sitl_harness.soak import load_matrix, plan

    m = load_matrix(matrix)
    rng = random.Random(seed)
    with open(out / "results.jsonl", "w") as f:
        for spec in plan(m, 0, n):
            ok = rng.random() > fail
            faulted = spec.cell.fault != "none"
            xt = rng.gammavariate(2.0, 0.4)
            met = {"final_error_m": rng.random() / 5, "bound_m": 1.0 + 0.25 * spec.cell.duration_s}
            if faulted:
                met |= {"xt_fault_max_m": xt, "xt_after_max_m": xt * rng.random(),
                        "recover_s": rng.random() * 4}  # fmt: skip
            else:
                met |= {"xt_track_max_m": xt / 4, "bound_m": 1.0}
            rec = {"run_id": spec.run_id, "k": spec.k, "rep": spec.rep, "seed": spec.seed,
                   **spec.cell.to_dict(), "status": "pass" if ok else "fail",
                   "reasons": [] if ok else [f"cross-track {xt:.2f} m during the fault > bound"],
                   "failsafes": [], "outcome": "completed", "metrics": met,
                   "worker_wall_s": 4.0, "cpu_s": 2.0, "worker_maxrss_kb": 90000,
                   "worker_host": "bench", "finished_unix": 0.0}  # fmt: skip
            f.write(json.dumps(rec) + "\n")


def time_report(out: Path, matrix: Path, plots: bool = False, profile: bool = False) -> str:
    """Build report.md and report.html (and ``plots``: the PNGs) from ``out/results.jsonl``;
    what it took, as lines to print."""
    from sitl_harness.soak import build_report, load_matrix, render_report, write_plots
    from sitl_harness.soak.report_html import write_html

    m = load_matrix(matrix)
    rss0 = _peak_mb()
    prof = cProfile.Profile() if profile else None
    if prof:
        prof.enable()
    t1, c1 = time.perf_counter(), time.process_time()
    rep = build_report(out, m, 0)
    t2 = time.perf_counter()
    (out / "report.md").write_text(render_report(rep, "markdown"))
    t3 = time.perf_counter()
    html = write_html(rep, out)
    t4, c4 = time.perf_counter(), time.process_time()
    if prof:
        prof.disable()
    rss1 = _peak_mb()
    t5 = t4
    if plots:
        write_plots(rep, out / "plots")
        t5 = time.perf_counter()
    size = (out / "results.jsonl").stat().st_size / 1e6
    text = (
        f"{rep['totals']['runs']} results of {m.name} ({len(m.cells)} cells, "
        f"{rep['totals']['failed_runs']} failures; results.jsonl {size:.1f} MB)\n"
        f"report.md + report.html in {t4 - t1:.2f} s ({c4 - c1:.2f} s CPU): "
        f"build_report {t2 - t1:.2f} s, report.md {t3 - t2:.2f} s, report.html {t4 - t3:.2f} s "
        f"({html.stat().st_size / 1e6:.2f} MB)\n"
        f"peak RSS {rss0:.0f} MB before the report, {rss1:.0f} MB after it"
        + (f"; plots (write_plots) {t5 - t4:.2f} s, peak RSS {_peak_mb():.0f} MB" if plots else "")
    )
    if prof:
        pstats.Stats(prof).sort_stats("cumulative").print_stats(18)
    return text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=int, default=100_000)
    ap.add_argument("--matrix", type=Path, default=REPO / "scenarios/soak/full.toml")
    ap.add_argument("--fail", type=float, default=0.05, help="fraction of failed runs")
    ap.add_argument("--plots", action="store_true", help="also time write_plots (PNGs)")
    ap.add_argument("--keep", type=Path, help="write into this directory (kept)")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-soak-report-") as tmp:
        out = args.keep or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        write_synthetic(out, args.matrix, args.results, args.fail)
        print(f"{args.results} synthetic results written in {time.perf_counter() - t0:.1f} s")
        print(time_report(out, args.matrix, args.plots, args.profile))
    return 0


if __name__ == "__main__":
    sys.exit(main())
