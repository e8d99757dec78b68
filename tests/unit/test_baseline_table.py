"""The law beside the mission baseline: rows, formats, missing flights, the written files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl_harness.baseline import (
    COLUMNS,
    BaselinePair,
    build_baseline,
    render_baseline,
    write_baseline,
)
from sitl_harness.scenario import load_scenario

REPO_SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _m(xt: float, tilt: float) -> dict:
    return {
        "cross_track_rmse_m": xt, "cross_track_max_m": 2 * xt, "cross_track_p95_m": 1.5 * xt,
        "final_error_m": 0.04, "actual_distance_m": 16.5, "orbital_error_pct": -0.14,
        "rmse_la_time_m": 1.05, "rmse_lo_time_m": 0.019, "tracking_duration_s": 9.1,
        "tilt_max_deg": tilt,
    }  # fmt: skip


@pytest.fixture
def pairs() -> list[BaselinePair]:
    sc3 = load_scenario(REPO_SCENARIOS / "flight_test_3.toml")
    sc4 = load_scenario(REPO_SCENARIOS / "flight_test_4.toml")
    return [
        BaselinePair(sc3, _m(0.020, 7.64), _m(0.022, 19.86)),
        BaselinePair(sc4, _m(0.030, 7.0), None, None, "stage_failed at track: A2 not reached"),
    ]


def test_one_row_per_flight_and_way_in_every_format(pairs: list[BaselinePair]) -> None:
    text = render_baseline(pairs, "text")
    lines = [ln for ln in text.splitlines() if ln.startswith("flight_test_")]
    assert len(lines) == 4
    assert "law (soft_landing, velocity)" in lines[0] and "0.020" in lines[0]
    assert "7.64" in lines[0]
    assert "mission (autopilot)" in lines[1] and "0.022" in lines[1] and "19.86" in lines[1]
    assert lines[3].split()[-1] == "-", "a flight without metrics shows dashes"
    assert "flight_test_4 (mission): stage_failed at track: A2 not reached" in text
    md = render_baseline(pairs, "md")
    assert md.startswith("## Baseline") and md.count("| flight_test_") == 4
    header = next(ln for ln in md.splitlines() if ln.startswith("| Test"))
    assert [h.strip() for h in header.strip("|").split("|")][2:] == [c[0] for c in COLUMNS]
    data = json.loads(render_baseline(pairs, "json"))
    assert data == build_baseline(pairs)
    row = data["rows"][0]
    assert row["law"]["metrics"]["tilt_max_deg"] == 7.64
    assert row["mission"]["flown_by"] == "mission (autopilot)"
    assert data["rows"][1]["mission"]["metrics"] is None


def test_files_and_refusals(pairs: list[BaselinePair], tmp_path: Path) -> None:
    md, js = write_baseline(pairs, tmp_path)
    assert md.read_text() == render_baseline(pairs, "markdown")
    assert json.loads(js.read_text()) == build_baseline(pairs)
    with pytest.raises(ValueError, match="unknown format"):
        render_baseline(pairs, "csv")
    mission_sc = pairs[0].scenario.with_overrides(**{"mission.control": "mission"})
    with pytest.raises(ValueError, match="the law's flight has control = mission"):
        build_baseline([BaselinePair(mission_sc, _m(0.1, 1.0), _m(0.1, 1.0))])
