"""The campaign report as one self-contained ``report.html`` (``campaign_report.build_report``'s
dict in, one file out): no server, no network, no script; every picture is inline SVG.

* pass rate as a heatmap, rows fault kind, columns onset x duration (x wind when the matrix
  has more than one), one panel per scenario (its offboard interface) and GPS-loss policy;
* cross-track during the fault (while tracking, for a cell without a fault) and after it, as
  a box plot per matrix cell (min-max whisker, p25-p75 box, median), with the cell's bound;
* every failure as a row: its reasons, links to its kept records (``failures/RUN_ID``:
  summary, plots, events, truth) and the ``--replay`` command line.

Links are relative to the report and made only to files that exist in the output directory.
"""

from __future__ import annotations

import html
import itertools
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import quote

HTML_NAME = "report.html"
RUN_FILES = (
    ("summary", "summary.json"),
    ("track", "track.png"),
    ("cross-track", "cross_track.png"),
    ("attitude", "attitude.png"),
    ("events", "events.jsonl"),
    ("telemetry", "telemetry.csv"),
    ("truth", "truth.csv"),
    ("tlog", "flight.tlog"),
    ("fake log", "fake_autopilot.log"),
)
"""The files of a kept run linked from its failure row (those that exist)."""

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em}h3{font-size:1em;margin:.4em 0}
.panels{display:flex;flex-wrap:wrap;gap:1.5em}.panel{border:1px solid #ddd;padding:.6em}
table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ddd;padding:2px 5px;
vertical-align:top;text-align:left}th{background:#f4f4f4}code{font-size:11px}
.legend{font-size:12px;color:#555}.fail{color:#b00}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _g(x: float) -> str:
    return f"{x:g}"


def _color(rate: float | None) -> str:
    """Red (50 % and below) -> yellow (90 %) -> green (100 %): in a soak every run short of
    100 % is news, so the scale spends its colours there; grey without runs."""
    if rate is None:
        return "#eeeeee"
    rate = max(rate, 0.5)
    stops = ((0.5, (215, 48, 39)), (0.9, (254, 224, 139)), (1.0, (26, 152, 80)))
    for (a, ca), (b, cb) in itertools.pairwise(stops):
        if rate <= b:
            f = (rate - a) / (b - a)
            rgb = [round(x + (y - x) * f) for x, y in zip(ca, cb, strict=True)]
            return "#{:02x}{:02x}{:02x}".format(*rgb)
    return "#1a9850"


def _ordered(values: Iterable[Any]) -> list[Any]:
    """Distinct values in order of first appearance (the matrix's own order)."""
    seen: dict[Any, None] = {}
    for v in values:
        seen.setdefault(v, None)
    return list(seen)


def _wind(c: dict[str, Any]) -> tuple[float, float]:
    w = c.get("wind") or (0.0, 0.0)
    return (float(w[0]), float(w[1]))


def _col(c: dict[str, Any]) -> tuple[tuple[float, float], str | None, float]:
    onset = c.get("onset") if c.get("fault") != "none" else None
    return (_wind(c), onset, float(c.get("duration_s") or 0.0) if onset else 0.0)


def _panel_key(c: dict[str, Any]) -> tuple[str, str]:
    return (str(c.get("scenario") or "?"), str(c.get("policy") or "scenario"))


def _panel_title(key: tuple[str, str], interfaces: dict[str, str]) -> str:
    scen, pol = key
    iface = interfaces.get(scen, "?")
    return f"{scen} ({iface} interface), policy {pol}"


# -- the heatmap -----------------------------------------------------------------------------


def _heatmap(cells: list[dict[str, Any]], rows: list[str], cols: list[Any], winds: int) -> str:
    """One panel's pass-rate heatmap (inline SVG); every square has a tooltip."""
    cw, ch, lw = 46, 26, 104
    hh = 16 * (3 if winds > 1 else 2) + 4
    w, h = lw + cw * len(cols) + 2, hh + ch * len(rows) + 2
    by = {(c["fault"], _col(c)): c for c in cells}
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
           f'viewBox="0 0 {w} {h}" font-size="10" font-family="sans-serif">']  # fmt: skip
    for j, (wind, onset, dur) in enumerate(cols):
        x = lw + cw * j + cw / 2
        first = j == 0 or cols[j - 1][0] != wind  # the wind is named once per group
        lines = [f"wind {_g(wind[0])},{_g(wind[1])}" if first else ""] if winds > 1 else []
        lines += [onset or "no fault", f"{_g(dur)} s" if onset else ""]
        for i, t in enumerate(lines):
            out.append(f'<text x="{x:.0f}" y="{14 + 16 * i}" text-anchor="middle">{_e(t)}</text>')
    for i, fault in enumerate(rows):
        y = hh + ch * i
        out.append(
            f'<text x="{lw - 6}" y="{y + ch / 2 + 4:.0f}" text-anchor="end">{_e(fault)}</text>'
        )
        for j, col in enumerate(cols):
            c = by.get((fault, col))
            x = lw + cw * j
            if c is None:
                if (fault == "none") == (col[1] is None):
                    out.append(f'<rect x="{x}" y="{y}" width="{cw - 2}" height="{ch - 2}" '
                               'fill="#fafafa" stroke="#ddd"/>')  # fmt: skip
                continue
            rate = c["pass_rate"] if c["runs"] else None
            tip = f"{c['key']}: {c['passed']}/{c['runs']} passed"
            if c["crashes"] or c["hangs"]:
                tip += f", {c['crashes']} crash, {c['hangs']} hang"
            out.append(
                f'<g><title>{_e(tip)}</title><rect x="{x}" y="{y}" width="{cw - 2}" '
                f'height="{ch - 2}" fill="{_color(rate)}"/>'
                f'<text x="{x + cw / 2 - 1:.0f}" y="{y + 11}" text-anchor="middle">'
                f"{'-' if rate is None else f'{rate:.0%}'}</text>"
                f'<text x="{x + cw / 2 - 1:.0f}" y="{y + 21}" text-anchor="middle" '
                f'font-size="8">n={c["runs"]}</text></g>'
            )
    out.append("</svg>")
    return "".join(out)


# -- the distributions -----------------------------------------------------------------------


def _nice_max(v: float) -> float:
    if not math.isfinite(v) or v <= 0:
        return 1.0
    mag = 10 ** math.floor(math.log10(v))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= v)


def _during(c: dict[str, Any]) -> dict[str, Any]:
    d = c.get("xt_fault_max_m") or {}
    return d if d.get("n") else (c.get("xt_track_max_m") or {"n": 0})


def _boxes(cells: list[dict[str, Any]], label: Any) -> str:
    """One panel's cross-track distributions (inline SVG): a row per cell, during the fault
    (blue) above after it (orange), and the cell's bound (red tick)."""
    rows = [c for c in cells if _during(c).get("n") or (c.get("xt_after_max_m") or {}).get("n")]
    if not rows:
        return "<p>No cross-track figures yet.</p>"
    top = max(
        [_during(c).get("max") or 0.0 for c in rows]
        + [(c.get("xt_after_max_m") or {}).get("max") or 0.0 for c in rows]
        + [c.get("bound_m") or 0.0 for c in rows]
    )
    vmax = _nice_max(top)
    lw, pw, rh, hh = 200, 340, 16, 22
    w, h = lw + pw + 12, hh + rh * len(rows) + 4

    def sx(v: float) -> float:
        return lw + pw * min(max(v, 0.0), vmax) / vmax

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
           f'viewBox="0 0 {w} {h}" font-size="10" font-family="sans-serif">']  # fmt: skip
    for i in range(6):
        v = vmax * i / 5
        x = sx(v)
        out.append(
            f'<line x1="{x:.1f}" y1="{hh - 4}" x2="{x:.1f}" y2="{h - 2}" stroke="#eee"/>'
            f'<text x="{x:.1f}" y="{hh - 8}" text-anchor="middle">{v:g} m</text>'
        )
    for i, c in enumerate(rows):
        y = hh + rh * i
        out.append(f'<text x="{lw - 6}" y="{y + 11}" text-anchor="end">{_e(label(c))}</text>')
        what = "while tracking" if c["fault"] == "none" else "during the fault"
        for d, dy, color in ((_during(c), 2, "#4575b4"), (c.get("xt_after_max_m"), 8, "#f46d43")):
            if not d or not d.get("n"):
                continue
            tip = (f"{c['key']}: {what if dy == 2 else 'after the fault'}, n={d['n']}, "
                   f"min {d['min']:.2f}, p25 {d['p25']:.2f}, p50 {d['p50']:.2f}, p75 "
                   f"{d['p75']:.2f}, p95 {d['p95']:.2f}, max {d['max']:.2f} m")  # fmt: skip
            x0, x1 = sx(d["p25"]), sx(d["p75"])
            out.append(
                f"<g><title>{_e(tip)}</title>"
                f'<line x1="{sx(d["min"]):.1f}" y1="{y + dy + 3}" x2="{sx(d["max"]):.1f}" '
                f'y2="{y + dy + 3}" stroke="{color}"/>'
                f'<rect x="{x0:.1f}" y="{y + dy}" width="{max(x1 - x0, 1.5):.1f}" height="6" '
                f'fill="{color}" fill-opacity="0.55" stroke="{color}"/>'
                f'<line x1="{sx(d["p50"]):.1f}" y1="{y + dy}" x2="{sx(d["p50"]):.1f}" '
                f'y2="{y + dy + 6}" stroke="#000"/></g>'
            )
        if c.get("bound_m") is not None:
            xb = sx(float(c["bound_m"]))
            out.append(f'<line x1="{xb:.1f}" y1="{y + 1}" x2="{xb:.1f}" y2="{y + 15}" '
                       'stroke="#d73027" stroke-width="2"/>')  # fmt: skip
    out.append("</svg>")
    return "".join(out)


# -- failures --------------------------------------------------------------------------------


def _href(path: Path, out: Path) -> str | None:
    """``path`` relative to ``out`` (URL-quoted) if it is a file inside it, else None."""
    try:
        rel = path.resolve().relative_to(out.resolve())
    except (OSError, ValueError):
        return None
    return quote(rel.as_posix()) if path.is_file() else None


def _record_links(f: dict[str, Any], out: Path) -> str:
    rec = f.get("records")
    if not rec:
        return "-"
    d = Path(rec)
    links = [f'<a href="{h}">{_e(name)}</a>' for name, fn in RUN_FILES
             if (h := _href(d / fn, out))]  # fmt: skip
    if links:
        return " ".join(links)
    host = f.get("records_host")
    return _e(f"{rec} on {host}" if host else rec)


def _failures(rep: dict[str, Any], out: Path) -> str:
    fails = rep["failures"]
    if not fails:
        return "<p>No failure.</p>"
    mpath, seed = rep["matrix_path"], rep["seed"]
    rows = [
        "<table><thead><tr><th>run</th><th>seed</th><th>cell</th><th>status</th>"
        "<th>reasons</th><th>records</th><th>fly it again alone</th></tr></thead><tbody>"
    ]
    for f in fails:
        cmd = f"sitl-harness soak {mpath} --seed {seed} --replay {f['run_id']}"
        rows.append(
            f"<tr><td>{_e(f['run_id'])}</td><td>{_e(f.get('seed'))}</td>"
            f'<td>{_e(f.get("cell_key"))}</td><td class="fail">{_e(f.get("status"))}</td>'
            f"<td>{_e('; '.join(f.get('reasons') or []))}</td><td>{_record_links(f, out)}</td>"
            f"<td><code>{_e(cmd)}</code></td></tr>"
        )
    rows.append("</tbody></table>")
    return "".join(rows)


# -- the page --------------------------------------------------------------------------------


def render_html(rep: dict[str, Any], out: Path) -> str:
    """The whole page for ``rep`` (links relative to ``out``, where it is written)."""
    t = rep["totals"]
    cells = rep["cells"]
    faults = _ordered(c["fault"] for c in cells)
    winds = _ordered(_wind(c) for c in cells)
    onsets = _ordered((c.get("onset"), float(c.get("duration_s") or 0.0))
                      for c in cells if c["fault"] != "none")  # fmt: skip
    has_base = any(c["fault"] == "none" for c in cells)
    cols = [(w, o, d) for w in winds for (o, d) in ([(None, 0.0)] if has_base else []) + onsets]
    panels: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for c in cells:
        panels.setdefault(_panel_key(c), []).append(c)
    ifaces = rep.get("interfaces") or {}
    f_order = {f: i for i, f in enumerate(faults)}
    c_order = {col: i for i, col in enumerate(cols)}

    def sort_key(c: dict[str, Any]) -> tuple[int, int]:
        return (f_order[c["fault"]], c_order.get(_col(c), len(cols)))

    def label(c: dict[str, Any]) -> str:
        wind, onset, dur = _col(c)
        parts = [c["fault"], *([onset, f"{_g(dur)} s"] if onset else [])]
        if len(winds) > 1:
            parts.append(f"w{_g(wind[0])},{_g(wind[1])}")
        return " | ".join(parts)

    el = rep.get("elapsed_s")
    rate = f", {t['runs'] / el * 3600:.0f} missions/h" if el else ""
    title = f"Soak {rep['matrix']}: {t['passed']}/{t['runs']} passed"
    side = [(n, h) for n, fn in (("report.md", "report.md"), ("results.jsonl", "results.jsonl"),
            ("pass rate (bars)", "plots/pass_rate.png"),
            ("cross-track vs duration", "plots/cross_track_vs_duration.png"),
            ("recovery", "plots/recovery.png")) if (h := _href(out / fn, out))]  # fmt: skip
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
    ]
    if rep.get("description"):
        parts.append(f"<p>{_e(rep['description'])}</p>")
    parts.append(
        f"<p>seed {_e(rep['seed'])}, {t['runs']} runs in {len(cells)} cells, "
        f"{t['failed_runs']} failed, {t['crashes']} crashes, {t['hangs']} hangs, {t['leaks']} "
        f"with leaks{_e(rate)}. Matrix <code>{_e(rep['matrix_path'])}</code>.</p>"
    )
    if side:
        parts.append("<p>Beside this page: " + ", ".join(
            f'<a href="{h}">{_e(n)}</a>' for n, h in side) + ".</p>")  # fmt: skip
    parts.append("<h2>Pass rate</h2>")
    parts.append(
        '<p class="legend">Rows: fault kind; columns: onset and duration'
        f"{' and wind (north,east m/s)' if len(winds) > 1 else ''}; one panel per scenario "
        "(its offboard interface) and GPS-loss policy. Colour: red 50 % and below, yellow "
        "90 %, green 100 %; n = runs; hover a square for its cell.</p>"
    )
    parts.append('<div class="panels">')
    for key in sorted(panels, key=lambda k: (k[0], k[1])):
        parts.append(f'<div class="panel"><h3>{_e(_panel_title(key, ifaces))}</h3>')
        parts.append(_heatmap(panels[key], faults, cols, len(winds)))
        parts.append("</div>")
    parts.append("</div>")
    parts.append("<h2>Cross-track per cell</h2>")
    parts.append(
        '<p class="legend">Max cross-track (ground truth, m) of each run: <span style="color:'
        '#4575b4">during the fault</span> (while tracking, for a cell without a fault) and '
        '<span style="color:#f46d43">after it cleared</span> to the end of the hold; whisker '
        "min to max, box p25 to p75, black line the median; red tick: the cell's bound.</p>"
    )
    parts.append('<div class="panels">')
    for key in sorted(panels, key=lambda k: (k[0], k[1])):
        parts.append(f'<div class="panel"><h3>{_e(_panel_title(key, ifaces))}</h3>')
        parts.append(_boxes(sorted(panels[key], key=sort_key), label))
        parts.append("</div>")
    parts.append("</div>")
    parts.append(f"<h2>Failures ({len(rep['failures'])})</h2>")
    parts.append(_failures(rep, out))
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_html(rep: dict[str, Any], out: Path) -> Path:
    """Write ``out/report.html`` (atomically) and return its path."""
    from ..records import atomic_file

    path = out / HTML_NAME
    with atomic_file(path) as f:
        f.write(render_html(rep, out))
    return path


def plot_kept_runs(rep: dict[str, Any], out: Path) -> list[str]:
    """The plots (``export_run``) of every failure whose records are kept in ``out`` and have
    none yet, so its row can link them; returns one warning per run that could not be."""
    from ..export import export_run

    warnings = []
    for f in rep["failures"]:
        rec = f.get("records")
        d = Path(rec) if rec else None
        if d is None or not (d / "summary.json").is_file() or (d / "cross_track.png").exists():
            continue
        if _href(d / "summary.json", out) is None:
            continue
        try:
            export_run(d)
        except Exception as e:  # the row links what there is
            warnings.append(f"{f['run_id']}: plots not written: {type(e).__name__}: {e}")
    return warnings
