"""report.html on synthetic results of the 328-cell matrix: one heatmap square per cell in a
panel per interface and policy, a box per cell, every failure a row with its --replay line,
links only to files that exist, valid nesting (html.parser)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest
from html_check import check_html

from sitl_harness.soak import build_report, load_matrix, plan
from sitl_harness.soak.report_html import render_html, write_html

REPO = Path(__file__).resolve().parents[2]
FULL = REPO / "scenarios" / "soak" / "full.toml"


def _campaign(out: Path, runs: int) -> list[dict]:
    """``runs`` records of full.toml's plan: every 7th run fails; r000000 and r000007 keep
    their records in failures/ (a summary, a plot), r000014's stayed on its worker."""
    m = load_matrix(FULL)
    recs = []
    for spec in plan(m, 4, runs):
        ok = spec.k % 7 != 0
        rec = {"run_id": spec.run_id, "k": spec.k, "seed": spec.seed, **spec.cell.to_dict(),
               "status": "pass" if ok else "fail", "reasons": [] if ok else ["too far <&>"],
               "failsafes": [], "outcome": "completed",
               "metrics": {"bound_m": 1.75, "final_error_m": 0.05}}  # fmt: skip
        if spec.cell.fault == "none":  # a baseline: cross-track while tracking
            rec["metrics"] |= {"xt_track_max_m": 0.3, "bound_m": 1.0}
        else:
            rec["metrics"] |= {"xt_fault_max_m": 0.01 * (spec.k % 50), "xt_after_max_m": 0.2,
                               "recover_s": 1.0}  # fmt: skip
        if spec.run_id in ("r000000", "r000007"):
            d = out / "failures" / spec.run_id
            d.mkdir(parents=True)
            (d / "summary.json").write_text("{}")
            (d / "cross_track.png").write_bytes(b"\x89PNG")
            rec["records"] = str(d)
        elif spec.run_id == "r000014":
            rec["records"], rec["records_host"] = "/tmp/elsewhere/r000014", "node7"
        recs.append(rec)
    (out / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return recs


def test_report_html_of_the_full_matrix(tmp_path):
    recs = _campaign(tmp_path, 2 * 328)
    rep = build_report(tmp_path, load_matrix(FULL), 4)
    path = write_html(rep, tmp_path)
    tags = check_html(path)
    text = path.read_text()
    # One heatmap square per matrix cell (each with its tooltip), four panels: two
    # interfaces x two policies; then one distribution panel each.
    squares = re.findall(r"<g><title>([^<]*): (\d+)/(\d+) passed", text)
    assert len(squares) == 328 and {int(n) for _, _, n in squares} == {2}
    for iface, scen in (("velocity", "line40_velocity"), ("attitude", "line40_attitude")):
        for pol in ("continue", "hover"):
            assert text.count(f"lines/{scen} ({iface} interface), policy {pol}</h3>") == 2
    # A square's figures are its cell's: r000000 and r000328 fly the same cell.
    cell = next(r for r in recs if r["run_id"] == "r000000")["cell_key"]
    both = [r for r in recs if r["cell_key"] == cell]
    passed = sum(r["status"] == "pass" for r in both)
    assert (cell.replace("<", "&lt;"), str(passed), "2") in squares
    # Cross-track: during (blue) and after (orange) boxes for every cell.
    assert text.count('fill="#4575b4"') == 328 and text.count('fill="#f46d43"') == 328 - 8
    # Every failure is a row with its reasons (escaped) and its replay line.
    fails = [r for r in recs if r["status"] != "pass"]
    assert len(fails) == len(rep["failures"]) == 94
    for r in fails:
        assert f"--seed 4 --replay {r['run_id']}</code>" in text
    assert text.count("too far &lt;&amp;&gt;") == 94
    # Links: the kept records' files that exist, nothing else.
    assert 'href="failures/r000000/summary.json"' in text
    assert 'href="failures/r000007/cross_track.png"' in text
    assert "failures/r000000/truth.csv" not in text
    assert "/tmp/elsewhere/r000014 on node7" in text
    assert tags["links"] == 5 and 'href="results.jsonl"' in text and tags["svg"] == 8


def test_report_html_of_a_soak_not_yet_flown(tmp_path):
    """No result yet: a page, no picture to draw, no failure, still valid."""
    rep = build_report(tmp_path, load_matrix(FULL), 0)
    path = tmp_path / "report.html"
    path.write_text(render_html(rep, tmp_path))
    tags = check_html(path)
    assert "0/0 passed" in path.read_text() and "No failure." in path.read_text()
    assert tags.get("svg", 0) == 0


def test_report_html_links_the_plots_beside_it(tmp_path):
    _campaign(tmp_path, 20)
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "recovery.png").write_bytes(b"\x89PNG")
    (tmp_path / "report.md").write_text("# x\n")
    rep = build_report(tmp_path, load_matrix(FULL), 4)
    text = write_html(rep, tmp_path).read_text()
    assert 'href="plots/recovery.png"' in text and 'href="report.md"' in text
    assert "pass_rate.png" not in text  # not written here: not linked
    check_html(tmp_path / "report.html")


CHROMIUM = Path("/usr/bin/chromium")


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")
def test_report_html_renders_in_a_headless_browser(tmp_path):
    """The page drawn by a real browser, offline: a screenshot that is not blank."""
    from matplotlib.image import imread

    _campaign(tmp_path, 328)
    write_html(build_report(tmp_path, load_matrix(FULL), 4), tmp_path)
    shot = tmp_path / "shot.png"
    subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--disable-quic", f"--user-data-dir={tmp_path / 'profile'}",
         f"--screenshot={shot}", "--window-size=1400,1800",
         (tmp_path / "report.html").as_uri()],
        check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    img = imread(shot)[..., :3]
    assert img.std() > 0.05  # drawn: not one colour
    assert (img.min(axis=2) < 0.6).mean() > 0.02  # and more than a few dark pixels
