"""The campaign report of a soak (not the Table I report of ``sitl_harness.report``): pass
rate per matrix cell, distributions of cross-track during and after the fault, recovery time,
failsafes, crash/hang/leak counts, the soak process's resources, and every failure with the
command that flies it again alone; as text, markdown or JSON, plus a few PNG plots
(``report_html`` draws the same report as one page).

Built by streaming ``results.jsonl`` (a few floats per run are kept, never the records).
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any

from .matrix import Matrix
from .store import MANIFEST_NAME, RESOURCES_NAME, RESULTS_NAME, json_default, read_records


def fmt_s(s: float) -> str:
    """Seconds as ``1h02m`` or ``3m05s`` (``?`` if unknown)."""
    if not math.isfinite(s):
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


_DIST = ("xt_fault_max_m", "xt_after_max_m", "xt_track_max_m", "recover_s", "final_error_m")
_QS = (0, 25, 50, 75, 95, 100)


def _dist(values: Any) -> dict[str, float | None]:
    """n, min, p25, p50, p75, p95, max of the finite values (a list, None for none, or an
    array; one numpy pass)."""
    import numpy as np

    if isinstance(values, np.ndarray):
        v = values.astype(float)
    else:
        v = np.array([math.nan if x is None else x for x in values], dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0, "min": None, "p25": None, "p50": None, "p75": None, "p95": None,
                "max": None}  # fmt: skip
    q = np.percentile(v, _QS)
    return {"n": int(v.size), **{k: float(x) for k, x in zip(
        ("min", "p25", "p50", "p75", "p95", "max"), q, strict=True)}}  # fmt: skip


_AXES = ("scenario", "onset", "duration_s", "wind", "policy")  # of a cell, as in its records
_FAILURE_KEYS = ("run_id", "seed", "cell", "cell_key", "status", "reasons", "outcome", "records",
                 "records_host", "worker_host")  # fmt: skip


def _ordered_faults(cells: dict[int, dict[str, Any]]) -> list[str]:
    """Fault kinds in the order the results first name them (cells are in that order)."""
    return list(dict.fromkeys(c["fault"] for c in cells.values()))


def _none_for_nan(a: Any) -> list[float | None]:
    return [None if x != x else x for x in a.tolist()]


def interfaces(m: Matrix) -> dict[str, str]:
    """Scenario name -> its offboard interface (``mission.control``), for the report's panels."""
    from ..scenario import ScenarioError, load_scenario

    found = {}
    for name, path in m.scenario_paths.items():
        try:
            found[name] = load_scenario(path).mission.control.value
        except (OSError, ScenarioError):
            found[name] = "?"
    return found


def build_report(
    out: Path,
    m: Matrix,
    seed: int,
    res_start: dict[str, int] | None = None,
    res_end: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Aggregate ``out/results.jsonl`` per cell (streaming: a few floats per run, in flat
    columns grouped per cell and per fault kind with numpy at the end)."""
    import numpy as np

    nan = math.nan
    cells: dict[int, dict[str, Any]] = {}
    failures: list[dict[str, Any]] = []
    totals = {
        "runs": 0, "passed": 0, "failed_runs": 0, "crashes": 0, "hangs": 0, "leaks": 0,
        "starvation_reflown": 0,
    }  # fmt: skip
    failsafes: dict[str, int] = {}
    walls: list[float] = []
    cpu: list[float] = []
    rss: list[float] = []
    # One entry per run, in file order: its cell, pass or not, duration, and each metric
    # (nan for none).
    cell_of: list[int] = []
    ok_of: list[bool] = []
    dur_of: list[float] = []
    cols: dict[str, list[float]] = {k: [] for k in _DIST}
    col_items = [(k, v.append) for k, v in cols.items()]
    skipped: list[int] = []
    path = out / RESULTS_NAME
    for r in read_records(path, skipped) if path.exists() else ():
        ci = r["cell"]
        c = cells.get(ci)
        if c is None:
            c = cells[ci] = {
                "key": r["cell_key"], "fault": r["fault"], "crashes": 0, "hangs": 0,
                "failsafes": {}, "bound_m": None, **{k: r.get(k) for k in _AXES},
            }  # fmt: skip
        cell_of.append(ci)
        st = r.get("status")
        ok_of.append(st == "pass")
        if st != "pass":
            failures.append({k: r.get(k) for k in _FAILURE_KEYS})
            if st == "crash":
                c["crashes"] += 1
            elif st == "hang":
                c["hangs"] += 1
        if r.get("leaks"):
            totals["leaks"] += 1
        if r.get("starvation_retries"):
            totals["starvation_reflown"] += 1
        for fs in r.get("failsafes", []) or []:
            c["failsafes"][fs] = c["failsafes"].get(fs, 0) + 1
            failsafes[fs] = failsafes.get(fs, 0) + 1
        met = r.get("metrics", {}) or {}
        for k, add in col_items:
            x = met.get(k)
            add(nan if x is None else x)
        if c["bound_m"] is None:
            c["bound_m"] = met.get("bound_m")
        dur_of.append(r.get("duration_s") or 0.0)
        if r.get("worker_wall_s"):
            walls.append(r["worker_wall_s"])
        if r.get("cpu_s"):
            cpu.append(r["cpu_s"])
        if r.get("worker_maxrss_kb"):
            rss.append(r["worker_maxrss_kb"] + (r.get("fake_maxrss_kb") or 0))
    cell_a = np.array(cell_of, dtype=np.int64)
    ok_a = np.array(ok_of, dtype=bool)
    dur_a = np.array(dur_of, dtype=float)
    del col_items, cell_of, ok_of, dur_of
    col_a = {k: np.array(cols.pop(k), dtype=float) for k in _DIST}  # each list freed in turn
    n = int(cell_a.size)
    totals["runs"], totals["passed"] = n, int(ok_a.sum())
    totals["failed_runs"] = n - totals["passed"]
    totals["crashes"] = sum(c["crashes"] for c in cells.values())
    totals["hangs"] = sum(c["hangs"] for c in cells.values())
    order = np.argsort(cell_a, kind="stable")  # runs grouped by cell, file order within
    ids, begin, counts = np.unique(cell_a[order], return_index=True, return_counts=True)
    passed = np.add.reduceat(ok_a[order], begin) if n else np.zeros(0, dtype=int)
    sorted_cols = {k: v[order] for k, v in col_a.items()}
    rows = []
    for i, idx in enumerate(ids.tolist()):
        c = cells[idx]
        runs, ok, sl = int(counts[i]), int(passed[i]), slice(begin[i], begin[i] + counts[i])
        rows.append({
            "cell": idx, "key": c["key"], "fault": c["fault"], "runs": runs, "passed": ok,
            "pass_rate": ok / runs, "crashes": c["crashes"], "hangs": c["hangs"],
            "failsafes": c["failsafes"], "bound_m": c["bound_m"], **{k: c[k] for k in _AXES},
            **{k: _dist(v[sl]) for k, v in sorted_cols.items()},
        })  # fmt: skip
    by_kind = _by_kind(cells, cell_a, ok_a, dur_a, col_a)
    resources = resource_summary(out, res_end)
    man = {}
    with contextlib.suppress(OSError, json.JSONDecodeError):
        man = json.loads((out / MANIFEST_NAME).read_text())
    return {
        "matrix": m.name,
        "matrix_path": str(m.path),
        "description": m.description,
        "seed": seed,
        "out": str(out),
        "elapsed_s": man.get("elapsed_s"),
        "totals": totals,
        "cells": rows,
        "failsafes": failsafes,
        "failures": failures,
        "by_kind": by_kind,
        "resources": resources,
        "worker": {"wall_s": _dist(walls), "cpu_s": _dist(cpu), "peak_rss_kb": _dist(rss)},
        "criteria": m.criteria.to_dict(),
        "interfaces": interfaces(m),
        "unreadable_lines": skipped,
    }


_COUNTS = ("threads", "fds", "sockets")
"""What the leak check counts in the soak process besides its RSS."""


def resource_summary(out: Path, res_end: dict[str, int] | None) -> dict[str, Any]:
    """The soak process's resources over its last session (``resources.jsonl``): RSS growth,
    threads, fds and sockets after warm-up, and ``ok`` if RSS grew less than 8 MB after warm-up
    and no count grew over the second half of it."""
    resources: dict[str, Any] = {}
    rpath = out / RESOURCES_NAME
    if rpath.exists():
        every = []
        for x in rpath.read_bytes().splitlines():  # a torn sample (killed) is skipped
            with contextlib.suppress(ValueError):
                sample = json.loads(x)
                if isinstance(sample, dict) and isinstance(sample.get("runs"), int):
                    every.append(sample)
        starts = [i for i, x in enumerate(every) if x["runs"] == 0]
        # The last session (a resume starts a new one at runs = 0), without the sample taken
        # after the report (runs = -1).
        samples = [x for x in every[starts[-1] if starts else 0 :] if x["runs"] >= 0]
        if samples:
            first, last = samples[0], samples[-1]
            # Warmed up: after the first 10 % of the runs, and after every worker's first
            # result (the client's connections to the cluster open as they are first used; a
            # worker may deliver its first after another's second or third).
            warm = max(1, last["runs"] // 10, int(first.get("workers", 1)))
            every_worker = max((s.get("workers_seen", 0) for s in samples), default=0)
            seen_all = next(
                (s["runs"] for s in samples if s.get("workers_seen", 0) >= every_worker), 0
            )
            warm = max(warm, seen_all)
            after = [s for s in samples if s["runs"] >= warm]
            ref = after[0] if after else first
            # A leak grows with the runs; a pool grows to its high-water mark and stays (Dask's
            # connection pools open another connection when theirs are busy, and the embedded
            # scheduler's connections are this process's). Counts are judged over the second
            # half of the warmed-up samples.
            settled = after[len(after) // 2] if after else first
            resources = {
                "samples": len(samples),
                "rss_kb_first": first["rss_kb"],
                "rss_kb_after_10pct": ref["rss_kb"],
                "rss_kb_last": last["rss_kb"],
                "rss_kb_max": max(s["rss_kb"] for s in samples),
                "hwm_kb": max(s.get("hwm_kb", 0) for s in samples),
                **{k: [ref[k], last[k]] for k in _COUNTS},
                "settled": {k: settled[k] for k in ("runs", *_COUNTS)},
            }
            growth = last["rss_kb"] - ref["rss_kb"]
            resources["rss_growth_kb"] = growth
            resources["ok"] = growth < 8 * 1024 and all(last[k] <= settled[k] for k in _COUNTS)
    if res_end:
        resources["end"] = res_end
    return resources


def _settled(res: dict[str, Any]) -> str:
    """The counts the leak check compares with the last sample, where they differ from the
    first warmed-up sample's (older reports have none)."""
    st = res.get("settled")
    if not st or all(st[k] == res[k][0] for k in _COUNTS):
        return ""
    return (
        f" (from run {st['runs']}, the second half: threads {st['threads']}, fds {st['fds']}, "
        f"sockets {st['sockets']})"
    )


def _by_kind(
    cells: dict[int, dict[str, Any]], cell_a: Any, ok_a: Any, dur_a: Any, col_a: dict[str, Any]
) -> dict[str, dict[str, list[float | None]]]:
    """Per fault kind (the plots), in file order within each: duration, cross-track, recovery
    and pass of every run."""
    import numpy as np

    n = int(cell_a.size)
    kinds = _ordered_faults(cells)
    code = {f: j for j, f in enumerate(kinds)}
    cell_code = np.zeros(max(cells, default=-1) + 1, dtype=np.int64)
    for idx, c in cells.items():
        cell_code[idx] = code[c["fault"]]
    kind_a = cell_code[cell_a] if n else cell_a
    xt = col_a["xt_fault_max_m"]
    xt = np.where(np.isfinite(xt) & (xt != 0), xt, col_a["xt_track_max_m"])  # a or b
    by_kind: dict[str, dict[str, list[float | None]]] = {}
    for f in kinds:
        mask = kind_a == code[f]
        by_kind[f] = {
            "duration": dur_a[mask].tolist(),
            "xt": _none_for_nan(xt[mask]),
            "rec": _none_for_nan(col_a["recover_s"][mask]),
            "ok": ok_a[mask].astype(float).tolist(),
        }
    return by_kind


def _f(x: Any, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def render_report(rep: dict[str, Any], fmt: str = "text") -> str:
    """The report as text or markdown (``fmt``: "text", "markdown", "json")."""
    if fmt == "json":
        return json.dumps(rep, indent=2, default=json_default)
    md = fmt in ("markdown", "md")
    t = rep["totals"]
    lines: list[str] = []
    title = f"Soak {rep['matrix']}: {t['passed']}/{t['runs']} passed"
    lines += [f"# {title}" if md else title, ""]
    if rep.get("description"):
        lines += [rep["description"], ""]
    el = rep.get("elapsed_s")
    rate = f", {t['runs'] / el * 3600:.0f} missions/h" if el else ""
    lines.append(
        f"seed {rep['seed']}, {t['runs']} runs, {t['crashes']} crashes, {t['hangs']} hangs, "
        f"{t['leaks']} with leaks, {t.get('starvation_reflown', 0)} flown again after harness "
        f"starvation, wall {fmt_s(el or math.nan)}{rate}; records in {rep['out']}"
    )
    if rep.get("unreadable_lines"):
        bad = rep["unreadable_lines"]
        lines.append(
            f"results.jsonl: {len(bad)} unreadable line(s) skipped (line "
            f"{', '.join(map(str, bad[:5]))}{' ...' if len(bad) > 5 else ''})"
        )
    lines.append("")
    head = ["cell", "runs", "pass", "xt fault p50/p95/max", "xt after p50/p95/max",
            "recover s p50/p95/max", "final err p50/max", "failsafes"]  # fmt: skip

    def d3(d):
        return f"{_f(d['p50'])}/{_f(d['p95'])}/{_f(d['max'])}"

    table = []
    for c in rep["cells"]:
        fs = ", ".join(f"{k.replace('Failsafe: ', '')} x{v}" for k, v in c["failsafes"].items())
        extra = "".join(
            f" {n} {k}" for n, k in ((c["crashes"], "crash"), (c["hangs"], "hang")) if n
        )
        table.append([
            c["key"], str(c["runs"]), f"{c['pass_rate']:.0%}{extra}", d3(c["xt_fault_max_m"]),
            d3(c["xt_after_max_m"]), d3(c["recover_s"]),
            f"{_f(c['final_error_m']['p50'])}/{_f(c['final_error_m']['max'])}", fs or "-",
        ])  # fmt: skip
    if md:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        lines += ["| " + " | ".join(r) + " |" for r in table]
    else:
        widths = (
            [max(len(h), *(len(r[i]) for r in table)) for i, h in enumerate(head)] if table else []
        )
        lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=False)))
        lines += ["  ".join(x.ljust(w) for x, w in zip(r, widths, strict=False)) for r in table]
    lines += ["", "Distances in m (ground truth), times in sim s. 'xt fault': max cross-track "
              "while the fault was in force; 'xt after': max after it cleared, to the end of the "
              "hold at A2; 'recover': from the fault clearing until the cross-track stays within "
              f"{rep['criteria']['recover_m']:g} m.", ""]  # fmt: skip
    if rep["failsafes"]:
        lines.append("Failsafe actions taken: " + "; ".join(
            f"{k} ({v})" for k, v in sorted(rep["failsafes"].items())))  # fmt: skip
        lines.append("")
    res = rep.get("resources") or {}
    if res.get("samples"):
        lines.append(
            f"Soak process: RSS {res['rss_kb_first'] / 1024:.1f} -> {res['rss_kb_last'] / 1024:.1f}"
            f" MB (growth after the first 10 %: {res['rss_growth_kb'] / 1024:+.1f} MB, peak "
            f"{res['hwm_kb'] / 1024:.1f} MB); after the first 10 %: threads {res['threads'][0]} "
            f"-> {res['threads'][1]}, "
            f"fds {res['fds'][0]} -> {res['fds'][1]}, sockets {res['sockets'][0]} -> "
            f"{res['sockets'][1]}{_settled(res)}: {'no leak' if res['ok'] else 'LEAK?'}"
        )
    w = rep["worker"]
    if w["wall_s"]["n"]:
        lines.append(
            f"Per mission: wall p50 {_f(w['wall_s']['p50'], '.1f')} s, CPU p50 "
            f"{_f(w['cpu_s']['p50'], '.1f')} s, peak RSS (worker + fake) max "
            f"{_f((w['peak_rss_kb']['max'] or 0) / 1024, '.0f')} MB"
        )
    lines.append("")
    if rep["failures"]:
        lines.append(f"{'## ' if md else ''}Failures ({len(rep['failures'])}): fly one again alone")
        lines.append("")
        mpath = rep["matrix_path"]
        for f_ in rep["failures"][:200]:
            cmd = f"sitl-harness soak {mpath} --seed {rep['seed']} --replay {f_['run_id']}"
            lines.append(
                f"{'- ' if md else '  '}{f_['run_id']} (seed {f_['seed']}, {f_['cell_key']}): "
                f"{f_['status']}: {'; '.join(f_.get('reasons') or [])}"
            )
            lines.append(f"{'  ' if md else '    '}{'`' if md else ''}{cmd}{'`' if md else ''}")
        if len(rep["failures"]) > 200:
            lines.append(f"... and {len(rep['failures']) - 200} more (results.jsonl)")
    return "\n".join(lines).rstrip() + "\n"


def write_plots(rep: dict[str, Any], outdir: Path) -> list[Path]:
    """A few PNGs (matplotlib, Agg canvas): pass rate per cell, cross-track during the fault
    against its duration, recovery time per fault kind."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    outdir.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig, name):
        FigureCanvasAgg(fig)
        p = outdir / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        paths.append(p)

    cells = rep["cells"]
    if cells:
        fig = Figure(figsize=(8, max(2.5, 0.28 * len(cells) + 1)))
        ax = fig.add_subplot()
        colors = ["tab:green" if c["pass_rate"] == 1 else "tab:red" for c in cells]
        ax.barh(range(len(cells)), [100 * c["pass_rate"] for c in cells], color=colors)
        ax.set_yticks(range(len(cells)), [c["key"] for c in cells], fontsize=6)
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("pass rate, %")
        ax.set_title(f"Soak {rep['matrix']}: pass rate per cell")
        save(fig, "pass_rate.png")
    kinds = rep["by_kind"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for kind, d in sorted(kinds.items()):
        pts = [(x, y) for x, y in zip(d["duration"], d["xt"], strict=True) if y is not None]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, s=12, label=kind, alpha=0.7)
    ax.set_xlabel("fault duration, s")
    ax.set_ylabel("max cross-track during the fault, m")
    ax.set_title("Cross-track during the fault (ground truth)")
    if kinds:
        ax.legend(fontsize=7)
    save(fig, "cross_track_vs_duration.png")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    names = [k for k, d in sorted(kinds.items()) if any(v is not None for v in d["rec"])]
    if names:
        data = [[v for v in kinds[k]["rec"] if v is not None] for k in names]
        ax.boxplot(data, tick_labels=names)
    ax.set_ylabel(f"time to recover within {rep['criteria']['recover_m']:g} m, s")
    ax.set_title("Recovery after the fault clears")
    save(fig, "recovery.png")
    return paths
