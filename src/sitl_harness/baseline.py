"""The law beside the baseline: each flight test flown by the guidance law and by the
autopilot itself (``mission.control = "mission"``: a PX4 mission A1 -> A2, its own line
tracking), on the same line with the same GPS, wind and seed, scored by the same metrics
(``metrics.py``) and shown side by side, one row per flight and way.

Input: one :class:`BaselinePair` per flight test (``FlightMetrics.to_dict()`` of each way, or
``None`` with the reason). ``render_baseline(pairs, fmt)`` with ``fmt`` one of ``"text"``,
``"markdown"`` (``"md"``), ``"json"``; :func:`write_baseline` writes ``baseline.md`` and
``baseline.json``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .records import atomic_file, write_json_atomic
from .report import FORMATS, format_value, markdown_table, text_table
from .scenario import ControlMode, Scenario

__all__ = ["COLUMNS", "BaselinePair", "build_baseline", "render_baseline", "write_baseline"]

COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("XT RMSE m", "cross_track_rmse_m", "m"),
    ("XT max m", "cross_track_max_m", "m"),
    ("XT p95 m", "cross_track_p95_m", "m"),
    ("Final err m", "final_error_m", "m"),
    ("Actual m", "actual_distance_m", "m"),
    ("Orb.err", "orbital_error_pct", "pct"),
    ("RMSE La m", "rmse_la_time_m", "m"),
    ("RMSE Lo m", "rmse_lo_time_m", "m"),
    ("Time to A2 s", "tracking_duration_s", "s"),
    ("Max tilt deg", "tilt_max_deg", "deg"),
)
"""(header, ``FlightMetrics`` key, format kind) of each column after test and way."""

_NOTE = (
    "law: the scenario's guidance law through offboard control; mission: the same A1->A2 "
    "uploaded as a PX4 mission (MAVSDK Mission: the start point, the scenario's waypoints, A2 "
    "with mission.acceptance_radius_m, speed mission.speed_m_s) and flown by the autopilot's "
    "own position controller along the line. Same vehicle, GPS noise, wind and seed; both "
    "scored over their track stage from ground truth (or what the runner saw, for a vehicle "
    "without it). Time to A2: the track stage (law: until arrival at A2; mission: until the "
    "autopilot reports the mission finished). XT = cross-track; RMSE La/Lo: eq. (27), time "
    "pairing, in metres; Orb.err = (actual - setting) / actual."
)


@dataclass(frozen=True)
class BaselinePair:
    """One flight test flown both ways: each way's metrics (``None`` if there are none) and
    why not (``None`` if it completed)."""

    scenario: Scenario
    law: Mapping[str, Any] | None
    mission: Mapping[str, Any] | None
    law_error: str | None = None
    mission_error: str | None = None


def _law_label(sc: Scenario) -> str:
    return f"law ({sc.guidance.variant.value}, {sc.mission.control.value})"


def build_baseline(pairs: Sequence[BaselinePair]) -> dict[str, Any]:
    """Structured comparison (the JSON format): one entry per flight test."""
    rows = []
    for p in pairs:
        if p.scenario.mission.control == ControlMode.MISSION:
            raise ValueError(f"{p.scenario.name}: the law's flight has control = mission")
        rows.append({
            "name": p.scenario.name,
            "law": {"flown_by": _law_label(p.scenario), "metrics": _plain(p.law),
                    "error": p.law_error},
            "mission": {"flown_by": "mission (autopilot)", "metrics": _plain(p.mission),
                        "error": p.mission_error},
        })  # fmt: skip
    return {"table": "law vs autopilot mission", "rows": rows, "notes": [_NOTE]}


def _plain(m: Mapping[str, Any] | None) -> dict[str, Any] | None:
    return dict(m) if m is not None else None


def _table(data: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    header = ["Test", "Flown by"] + [c[0] for c in COLUMNS]
    body = []
    for r in data["rows"]:
        for way in ("law", "mission"):
            m = r[way]["metrics"] or {}
            body.append(
                [r["name"], r[way]["flown_by"]]
                + [format_value(m.get(key), kind) for _, key, kind in COLUMNS]
            )
    return header, body


def _errors(data: dict[str, Any]) -> list[str]:
    return [
        f"{r['name']} ({way}): {r[way]['error']}"
        for r in data["rows"]
        for way in ("law", "mission")
        if r[way]["error"]
    ]


def render_baseline(pairs: Sequence[BaselinePair], fmt: str = "text") -> str:
    """The comparison as ``"text"`` | ``"markdown"``/``"md"`` | ``"json"``."""
    if fmt not in FORMATS:
        raise ValueError(f"render_baseline: unknown format {fmt!r}, expected one of {FORMATS}")
    data = build_baseline(pairs)
    if fmt == "json":
        return json.dumps(data, indent=2, allow_nan=False)
    header, body = _table(data)
    errors = _errors(data)
    if fmt == "text":
        out = ["Baseline: the law beside the autopilot flying the same line as a mission", ""]
        out += text_table(header, body)
        if errors:
            out += ["", "Not scored:"] + [f"  * {e}" for e in errors]
        out += ["", "Notes:", f"  * {_NOTE}"]
        return "\n".join(out) + "\n"
    out = ["## Baseline: the law beside the autopilot flying the same line as a mission", ""]
    out += markdown_table(header, body)
    if errors:
        out += ["", "**Not scored**", ""] + [f"- {e}" for e in errors]
    out += ["", "**Notes**", "", f"- {_NOTE}"]
    return "\n".join(out) + "\n"


def write_baseline(pairs: Sequence[BaselinePair], out_dir: Path) -> list[Path]:
    """``out_dir/baseline.md`` and ``out_dir/baseline.json`` (atomic writes); their paths."""
    md, js = out_dir / "baseline.md", out_dir / "baseline.json"
    with atomic_file(md) as f:
        f.write(render_baseline(pairs, "markdown"))
    write_json_atomic(js, build_baseline(pairs))
    return [md, js]
