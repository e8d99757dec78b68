"""Tests for sitl_harness.report: Table I beside this run, with the eq. (4) check."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sitl_harness.metrics import compute_metrics
from sitl_harness.report import ReportRow, build_report, render_report
from sitl_harness.scenario import Scenario, load_scenario

REPO_SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
NAMES = [f"flight_test_{n}" for n in range(1, 6)]


def _scenarios() -> dict[str, Scenario]:
    return {name: load_scenario(REPO_SCENARIOS / f"{name}.toml") for name in NAMES}


def _metrics(sc: Scenario) -> dict:
    """A synthetic flight: 2 m/s along the line, 0.12 s lag, 3 cm weave, stop 0.21 m past A2."""
    frame = sc.frame
    t = np.arange(0.0, 30.0, 0.05)
    along = np.clip(2.0 * (t - 10.0) - 0.24, 0.0, frame.length_m + 0.21)
    cross = 0.03 * np.sin(t)
    n, e = frame.point_at_many(along, cross)
    lat, lon, alt = frame.to_geodetic_many(n, e, -5.0)
    mask = (t >= 10.0) & (along < frame.length_m)
    roll = 0.02 * np.cos(t)
    pitch = np.full_like(t, -0.05)
    m = compute_metrics(
        frame, t, lat, lon, alt, roll, pitch, mask, lat[-1], lon[-1],
        {"takeoff": 0.0, "track": 10.0, "land": 25.0}, speed_m_s=2.0,
    )  # fmt: skip
    return m.to_dict()


@pytest.fixture(scope="module")
def rows() -> dict[str, ReportRow]:
    scs = _scenarios()
    return {name: ReportRow(sc, _metrics(sc)) for name, sc in scs.items()}


def test_json_report_flags_rows_1_and_3(rows: dict[str, ReportRow]) -> None:
    rep = json.loads(render_report(rows, "json"))
    by_name = {r["name"]: r for r in rep["rows"]}
    assert list(by_name) == NAMES
    flagged = {name for name, r in by_name.items() if r["paper"]["d_consistent"] is False}
    assert flagged == {"flight_test_1", "flight_test_3"}
    assert by_name["flight_test_1"]["paper"]["d_eq4_m"] == pytest.approx(15.157, abs=5e-4)
    assert by_name["flight_test_3"]["paper"]["d_eq4_m"] == pytest.approx(16.530, abs=5e-4)
    for name in ("flight_test_2", "flight_test_4", "flight_test_5"):
        p = by_name[name]["paper"]
        assert p["d_eq4_truncated_m"] == p["setting_distance_m"]
        assert by_name[name]["flags"] == []
    assert "does not follow from its coordinates" in by_name["flight_test_1"]["flags"][0]
    # Table I's orbital error follows from its own setting/actual columns in every row
    assert all(r["paper"]["orbital_error_consistent"] for r in rep["rows"])
    # this run's metrics are carried through
    run = by_name["flight_test_2"]["run"]
    assert run["rmse_along_time_m"] == pytest.approx(0.24, rel=0.1)
    assert run["final_error_m"] == pytest.approx(0.21, abs=0.01)


def test_text_report(rows: dict[str, ReportRow]) -> None:
    text = render_report(rows, "text")
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("Test"))
    assert "D paper" in header and "D eq.(4)" in header and "La run time" in header
    for col in ("La time m", "La foot m", "Lo time m", "Lo foot m"):  # metres beside degrees
        assert col in header
    run2 = rows["flight_test_2"].metrics
    row2 = next(line for line in lines if line.startswith("flight_test_2"))
    assert f"{run2['rmse_la_time_m']:.3f}" in row2 and f"{run2['rmse_lo_foot_m']:.3f}" in row2
    for name in NAMES:
        row = next(line for line in lines if line.startswith(name))
        assert ("FLAG" in row) == (name in ("flight_test_1", "flight_test_3"))
    row1 = next(line for line in lines if line.startswith("flight_test_1"))
    assert "15.504" in row1 and "15.1568" in row1 and "1.34%" in row1 and "2.12e-06" in row1
    # aligned: every row of the main table has the header's width
    table = [line for line in lines if line.startswith(("Test", "flight_test"))][:6]
    assert len({len(line) for line in table}) == 1
    assert "Flags:" in text and "eq. (4) gives 16.530 m" in text
    assert "pairing" in text


def test_markdown_report(rows: dict[str, ReportRow]) -> None:
    md = render_report(rows, "markdown")
    assert md == render_report(rows, "md")
    table = [line for line in md.splitlines() if line.startswith("|")]
    assert table[0].startswith("| Test | D paper | D eq.(4) |")
    assert set(table[1]) <= set("|-:")
    n_cols = table[0].count("|")
    assert all(line.count("|") == n_cols for line in table[:7])
    assert "| flight_test_3 | 16.791 | 16.5298 | FLAG |" in md


def test_missing_metrics_and_input_forms() -> None:
    scs = _scenarios()
    sc = scs["flight_test_4"]
    err = "run failed: timeout in track"
    forms = [
        {"flight_test_4": ReportRow(sc, None, err)},
        {"flight_test_4": (sc, None, err)},
        {"flight_test_4": {"scenario": sc, "metrics": None, "error": err}},
        [ReportRow(sc, None, err)],
    ]
    outputs = [render_report(f, "text") for f in forms]
    assert all(o == outputs[0] for o in outputs)
    assert err in outputs[0]
    rep = build_report({"x": (sc, None)})
    assert rep["rows"][0]["run"] is None and rep["rows"][0]["error"] == "no metrics (not flown)"
    json.dumps(rep, allow_nan=False)


def test_bad_format_and_rows(rows: dict[str, ReportRow]) -> None:
    with pytest.raises(ValueError, match="unknown format"):
        render_report(rows, "html")
    with pytest.raises(TypeError):
        render_report({"a": 42}, "text")  # type: ignore[dict-item]
