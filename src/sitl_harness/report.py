"""The Table I report: the paper's printed row beside this run's numbers, per flight test.

For every row the setting distance ``D`` is recomputed from the row's own coordinates with
eq. (4) and shown beside the printed value; rows whose printed ``D`` is not eq. (4) truncated to
the millimetre are flagged (``docs/guidance-law.md`` §6: tests 1 and 3). The printed orbital
error is likewise checked against ``(actual - setting) / actual`` of the printed columns.

Input: per flight, a :class:`ReportRow` (scenario + ``FlightMetrics.to_dict()`` output, or
``None`` if the flight produced no metrics). ``render_report(rows, fmt)`` with ``fmt`` one of
``"text"``, ``"markdown"`` (``"md"``), ``"json"``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .geo import eq4_distance
from .metrics import orbital_error
from .scenario import Scenario

__all__ = [
    "FORMATS",
    "ReportRow",
    "build_report",
    "format_value",
    "markdown_table",
    "pick_metrics",
    "render_report",
    "text_table",
]

FORMATS = ("text", "markdown", "md", "json")

_PAIRING_NOTE = (
    "RMSE La/Lo: eq. (27) on latitude/longitude (deg). 'time': each tracking sample paired with "
    "a reference point leaving A1 at tracking start and moving along A1->A2 at the nominal speed "
    "(captures the along-track lag, which for these north-south lines is La). 'foot': paired with "
    "the closest point of A1A2 (cross-track only, La ~ 0). The paper does not state its pairing. "
    "'m': the same RMSE in metres, north (La) and east (Lo) in the tangent plane at A1; degrees "
    "of longitude mislead away from the equator, metres do not."
)
_DIST_NOTE = (
    "D eq.(4): setting distance recomputed from the row's coordinates with eq. (4) "
    "(Er = 6378137 m); the paper's D is eq. (4) truncated to mm. Actual (run): eq. (4) from A1 to "
    "where the vehicle came to rest after tracking. Orbital error = (actual - setting) / actual."
)


def pick_metrics(summary: dict[str, Any], metrics: str | None) -> dict[str, Any] | None:
    """``truth`` / ``seen`` as asked; by default truth, or what the runner saw for a run
    without ground truth (an external vehicle)."""
    if metrics is None:
        m = summary.get("metrics_truth") or summary.get("metrics_seen")
    else:
        m = summary.get(f"metrics_{metrics}")
    return m if isinstance(m, dict) else None


@dataclass(frozen=True)
class ReportRow:
    """One flight test: its scenario, this run's ``FlightMetrics.to_dict()`` (or None) and an
    optional error message (why there are no metrics)."""

    scenario: Scenario
    metrics: Mapping[str, Any] | None = None
    error: str | None = None


RowsLike = (
    Mapping[str, ReportRow | tuple[Scenario, Mapping[str, Any] | None] | Mapping[str, Any]]
    | Sequence[ReportRow]
)


def _as_row(value: Any) -> ReportRow:
    if isinstance(value, ReportRow):
        return value
    if isinstance(value, tuple) and 1 <= len(value) <= 3 and isinstance(value[0], Scenario):
        return ReportRow(*value)
    if isinstance(value, Mapping) and isinstance(value.get("scenario"), Scenario):
        return ReportRow(value["scenario"], value.get("metrics"), value.get("error"))
    raise TypeError(
        "report rows must be ReportRow, (Scenario, metrics_dict) or "
        f"{{'scenario': Scenario, 'metrics': dict}}, got {type(value).__name__}"
    )


def _normalise(rows: RowsLike) -> list[tuple[str, ReportRow]]:
    if isinstance(rows, Mapping):
        return [(str(k), _as_row(v)) for k, v in rows.items()]
    out = []
    for v in rows:
        r = _as_row(v)
        out.append((r.scenario.name, r))
    return out


def _trunc_mm(x: float) -> float:
    return math.floor(x * 1000.0 + 1e-9) / 1000.0


def _row_data(name: str, row: ReportRow) -> dict[str, Any]:
    sc = row.scenario
    p = sc.paper
    d_eq4 = eq4_distance(sc.a1, sc.a2)
    d_trunc = _trunc_mm(d_eq4)
    flags: list[str] = []
    d_ok: bool | None = None
    if p.setting_distance_m is not None:
        d_ok = abs(p.setting_distance_m - d_trunc) < 5e-4
        if not d_ok:
            flags.append(
                f"printed D {p.setting_distance_m:.3f} m does not follow from its coordinates: "
                f"eq. (4) gives {d_eq4:.3f} m"
            )
    oe_re: float | None = None
    oe_ok: bool | None = None
    if p.setting_distance_m is not None and p.actual_distance_m is not None:
        oe_re = 100.0 * orbital_error(p.actual_distance_m, p.setting_distance_m)
        if p.orbital_error_pct is not None:
            oe_ok = round(oe_re, 2) == round(p.orbital_error_pct, 2)
            if not oe_ok:
                flags.append(
                    f"printed orbital error {p.orbital_error_pct:.2f} % is not "
                    f"(actual - setting) / actual = {oe_re:.2f} %"
                )
    metrics = dict(row.metrics) if row.metrics is not None else None
    err = "no metrics (not flown)" if metrics is None and row.error is None else row.error
    return {
        "name": name,
        "scenario": sc.name,
        "paper": {
            "a1": list(p.a1),
            "a2": list(p.a2),
            "setting_distance_m": p.setting_distance_m,
            "actual_distance_m": p.actual_distance_m,
            "orbital_error_pct": p.orbital_error_pct,
            "rmse_la_deg": p.rmse_la_deg,
            "rmse_lo_deg": p.rmse_lo_deg,
            "d_eq4_m": d_eq4,
            "d_eq4_truncated_m": d_trunc,
            "d_consistent": d_ok,
            "orbital_error_recomputed_pct": oe_re,
            "orbital_error_consistent": oe_ok,
        },
        "run": metrics,
        "error": err,
        "flags": flags,
    }


def build_report(rows: RowsLike) -> dict[str, Any]:
    """Structured report (the JSON format): one entry per flight plus notes."""
    data = [_row_data(name, row) for name, row in _normalise(rows)]
    return {"table": "Table I", "rows": data, "notes": [_DIST_NOTE, _PAIRING_NOTE]}


# --- formatting -------------------------------------------------------------------------------

_NA = "-"


def format_value(v: Any, kind: str) -> str:
    """One table cell: ``kind`` m (mm), m4, pct, deg_e (3 significant), deg, s, ok; a missing or
    non-finite value is ``-``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return _NA
    if kind == "m":
        return f"{v:.3f}"
    if kind == "m4":  # one more digit, so a truncation to mm is visible
        return f"{v:.4f}"
    if kind == "pct":
        return f"{v:.2f}%"
    if kind == "deg_e":
        return f"{v:.2e}"
    if kind == "deg":
        return f"{v:.2f}"
    if kind == "s":
        return f"{v:.1f}"
    if kind == "ok":
        return "ok" if v else "FLAG"
    return str(v)


def _main_table(data: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    header = [
        "Test",
        "D paper",
        "D eq.(4)",
        "D check",
        "Actual paper",
        "Actual run",
        "Orb.err paper",
        "Orb.err run",
        "RMSE La paper",
        "La run time",
        "La run foot",
        "La time m",
        "La foot m",
        "RMSE Lo paper",
        "Lo run time",
        "Lo run foot",
        "Lo time m",
        "Lo foot m",
    ]
    body = []
    for r in data:
        p, m = r["paper"], r["run"] or {}
        body.append(
            [
                r["name"],
                format_value(p["setting_distance_m"], "m"),
                format_value(p["d_eq4_m"], "m4"),
                format_value(p["d_consistent"], "ok"),
                format_value(p["actual_distance_m"], "m"),
                format_value(m.get("actual_distance_m"), "m"),
                format_value(p["orbital_error_pct"], "pct"),
                format_value(m.get("orbital_error_pct"), "pct"),
                format_value(p["rmse_la_deg"], "deg_e"),
                format_value(m.get("rmse_la_time_deg"), "deg_e"),
                format_value(m.get("rmse_la_foot_deg"), "deg_e"),
                format_value(m.get("rmse_la_time_m"), "m"),
                format_value(m.get("rmse_la_foot_m"), "m"),
                format_value(p["rmse_lo_deg"], "deg_e"),
                format_value(m.get("rmse_lo_time_deg"), "deg_e"),
                format_value(m.get("rmse_lo_foot_deg"), "deg_e"),
                format_value(m.get("rmse_lo_time_m"), "m"),
                format_value(m.get("rmse_lo_foot_m"), "m"),
            ]
        )
    return header, body


def _diag_table(data: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    cols = [
        ("D WGS84 m", "setting_distance_wgs84_m", "m"),
        ("Actual WGS84 m", "actual_distance_wgs84_m", "m"),
        ("Flown m", "flown_path_length_m", "m"),
        ("Final err m", "final_error_m", "m"),
        ("Along RMSE m", "rmse_along_time_m", "m"),
        ("XT RMSE m", "cross_track_rmse_m", "m"),
        ("XT max m", "cross_track_max_m", "m"),
        ("XT p95 m", "cross_track_p95_m", "m"),
        ("Max roll deg", "max_roll_deg", "deg"),
        ("Max pitch deg", "max_pitch_deg", "deg"),
        ("Tilt RMS deg", "tilt_rms_deg", "deg"),
        ("Track s", "tracking_duration_s", "s"),
    ]
    header = ["Test"] + [c[0] for c in cols]
    body = []
    for r in data:
        m = r["run"]
        if m is None:
            body.append([r["name"]] + [_NA] * len(cols))
        else:
            body.append([r["name"]] + [format_value(m.get(key), kind) for _, key, kind in cols])
    return header, body


def text_table(header: list[str], body: list[list[str]]) -> list[str]:
    """A plain-text table (first column left-aligned, the others right-aligned), as lines."""
    widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(header)]

    def line(cells: Iterable[str]) -> str:
        cells = list(cells)
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join([first, *rest]).rstrip()

    out = [line(header), "  ".join("-" * w for w in widths)]
    out.extend(line(row) for row in body)
    return out


def markdown_table(header: list[str], body: list[list[str]]) -> list[str]:
    """A GitHub-flavoured Markdown table (numbers right-aligned), as lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1))]
    out[-1] += "|"
    out.extend("| " + " | ".join(row) + " |" for row in body)
    return out


def _flag_lines(data: list[dict[str, Any]]) -> list[str]:
    lines = []
    for r in data:
        for f in r["flags"]:
            lines.append(f"{r['name']}: {f}")
        if r["error"]:
            lines.append(f"{r['name']}: {r['error']}")
    return lines


def render_report(rows: RowsLike, fmt: str = "text") -> str:
    """Render Table I beside this run: ``fmt`` = ``"text"`` | ``"markdown"``/``"md"`` |
    ``"json"``."""
    if fmt not in FORMATS:
        raise ValueError(f"render_report: unknown format {fmt!r}, expected one of {FORMATS}")
    report = build_report(rows)
    if fmt == "json":
        return json.dumps(report, indent=2, sort_keys=False, allow_nan=False)
    data = report["rows"]
    main_h, main_b = _main_table(data)
    diag_h, diag_b = _diag_table(data)
    flags = _flag_lines(data)
    if fmt == "text":
        out = ["Table I (paper) beside this run", ""]
        out += text_table(main_h, main_b)
        out += ["", "Run diagnostics (WGS84 tangent plane at A1; XT = cross-track)", ""]
        out += text_table(diag_h, diag_b)
        if flags:
            out += ["", "Flags:"] + [f"  * {f}" for f in flags]
        out += ["", "Notes:"] + [f"  * {n}" for n in report["notes"]]
        return "\n".join(out) + "\n"
    out = ["## Table I (paper) beside this run", ""]
    out += markdown_table(main_h, main_b)
    out += ["", "### Run diagnostics (WGS84 tangent plane at A1; XT = cross-track)", ""]
    out += markdown_table(diag_h, diag_b)
    if flags:
        out += ["", "**Flags**", ""] + [f"- {f}" for f in flags]
    out += ["", "**Notes**", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(out) + "\n"
