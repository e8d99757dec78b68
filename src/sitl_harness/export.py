"""End-of-run products of a run directory: the merged table, the GeoJSON track, the plots.

Everything here reads only the live files (``telemetry.csv``, ``truth.csv``, ``events.jsonl``,
``summary.json``), so it works on a finished run and on one killed mid-flight alike
(``sitl-harness export RUN_DIR``). Which file holds what: ``records.RUN_FILES`` and
``docs/cli.md``.

``table.csv`` is ``telemetry.csv`` (the runner's samples, one per control period) with, on each
row, the ground-truth sample of ``truth.csv`` nearest in sim time (50 Hz, so at most 10 ms
away; ``truth_dt`` says how far). Column groups (``TABLE_COLUMNS``):

* ``t`` (sim s), ``stage``;
* ``true_*``: ground truth (lat, lon, alt AMSL; n, e about A1 in the WGS84 tangent plane, d
  about home; velocity NED; roll, pitch, yaw in deg; along/cross-track of A1->A2);
* ``est_*``: the estimate as the harness saw it through MAVSDK (same quantities);
* ``gps_fix``, ``gps_sats`` (as reported over MAVLink), ``eph`` (the estimator's horizontal
  accuracy, m, from the truth log);
* ``sp_*``: the commanded setpoint (velocity NED and yaw, or roll, pitch, yaw, thrust);
* the guidance law's internals ``l, a, e, N, N_d, s, u`` and ``delta_deg`` (Δ), ``course_deg``,
  ``course_rate`` (tracking rows only);
* flags: ``gps_lost`` (the runner's GPS-loss detection), ``pos_valid`` (the vehicle's estimator
  says its global position is valid), ``fault_active`` (inside a scenario fault's ``at_s``
  window), ``armed``, ``mode``, ``battery_pct``, ``wind_n``, ``wind_e``.

Truth columns are empty for an external vehicle (no ``truth.csv``).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .records import atomic_file, read_csv_columns, write_json_atomic
from .scenario import Scenario, ScenarioError, parse_scenario

__all__ = [
    "TABLE_COLUMNS",
    "ExportError",
    "export_run",
    "line_geometry",
    "load_summary",
    "merge_table",
    "read_events",
    "scenario_from_summary",
    "stage_times_from_events",
    "write_geojson",
    "write_table",
]

TABLE_COLUMNS = (
    "t", "stage",
    "true_lat", "true_lon", "true_alt", "true_n", "true_e", "true_d",
    "true_vn", "true_ve", "true_vd", "true_roll_deg", "true_pitch_deg", "true_yaw_deg",
    "true_along_m", "true_cross_m",
    "est_lat", "est_lon", "est_alt", "est_rel_alt", "est_n", "est_e", "est_d",
    "est_vn", "est_ve", "est_vd", "est_roll_deg", "est_pitch_deg", "est_yaw_deg",
    "est_along_m", "est_cross_m", "est_speed_m_s",
    "gps_fix", "gps_sats", "eph",
    "sp_vn", "sp_ve", "sp_vd", "sp_roll_deg", "sp_pitch_deg", "sp_yaw_deg", "sp_thrust",
    "l", "a", "e", "N", "N_d", "s", "u", "delta_deg", "course_deg", "course_rate",
    "gps_lost", "pos_valid", "fault_active", "armed", "mode", "battery_pct", "wind_n", "wind_e",
    "truth_dt",
)  # fmt: skip

_TEXT_COLUMNS = frozenset({"stage", "mode"})
_MAX_TRUTH_GAP_S = 0.05
_MAX_GEOJSON_POINTS = 5000


class ExportError(RuntimeError):
    """A run directory cannot be exported (missing or unreadable files)."""


# --- reading ------------------------------------------------------------------------------------


def read_events(path: Path) -> list[dict[str, Any]]:
    """``events.jsonl`` as a list (a line cut short by a kill is skipped)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def stage_times_from_events(events: list[dict[str, Any]]) -> dict[str, list[float]]:
    """``{stage: [start, end]}`` from the stage events (end: next stage's start, or the end
    event, or NaN for a run that was killed)."""
    starts = [(e["stage"], float(e["t"])) for e in events if e.get("kind") == "stage"]
    end = next((float(e["t"]) for e in events if e.get("kind") == "end"), math.nan)
    out: dict[str, list[float]] = {}
    for i, (name, t0) in enumerate(starts):
        t1 = starts[i + 1][1] if i + 1 < len(starts) else end
        out[name] = [t0, t1]
    return out


def load_summary(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "summary.json"
    if not path.is_file():
        raise ExportError(f"{run_dir}: no summary.json (not a run directory?)")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise ExportError(f"{path}: unreadable: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ExportError(
            f"{path}: unreadable: not UTF-8 text (a binary or damaged file)"
        ) from None
    except json.JSONDecodeError as e:
        raise ExportError(f"{path}: unreadable: {e}") from None
    except RecursionError:
        raise ExportError(f"{path}: unreadable: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise ExportError(f"{path}: expected a JSON object")
    return data


def _strip_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_strip_none(v) for v in value]
    return value


def scenario_from_summary(summary: dict[str, Any], label: str = "summary.json") -> Scenario:
    """The scenario a run flew, rebuilt from ``summary["parameters"]`` (``Scenario.to_dict``)."""
    params = summary.get("parameters")
    if not isinstance(params, dict):
        raise ExportError(f"{label}: no scenario parameters")
    try:
        return parse_scenario(_strip_none(params), label)
    except ScenarioError as e:
        raise ExportError(str(e)) from None


# --- the merged table ---------------------------------------------------------------------------


def _nearest(tt: np.ndarray, t: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(tt, t), 1, len(tt) - 1)
    left = tt[idx - 1]
    right = tt[idx]
    return np.where(np.abs(t - left) <= np.abs(right - t), idx - 1, idx)


def merge_table(run_dir: Path, scenario: Scenario) -> dict[str, np.ndarray]:
    """``telemetry.csv`` + nearest ``truth.csv`` sample, as ``TABLE_COLUMNS`` arrays."""
    tel_path = run_dir / "telemetry.csv"
    if not tel_path.is_file():
        raise ExportError(f"{run_dir}: no telemetry.csv")
    tel = read_csv_columns(tel_path)
    t = tel.get("t")
    if t is None or len(t) == 0:
        raise ExportError(
            f"{tel_path}: no telemetry rows (empty, or not a telemetry file); nothing exported"
        )
    n = len(t)
    nan = np.full(n, math.nan)
    frame = scenario.frame

    def tcol(key: str) -> np.ndarray:
        v = tel.get(key)
        return v.astype(float) if v is not None and v.dtype != object else nan

    cols: dict[str, np.ndarray] = {
        "t": t,
        "stage": tel.get("stage", np.array([""] * n, dtype=object)),
    }
    # The estimate, as the runner saw it.
    est = {
        "est_lat": tcol("lat"), "est_lon": tcol("lon"), "est_alt": tcol("alt"),
        "est_rel_alt": tcol("rel_alt"), "est_n": tcol("n"), "est_e": tcol("e"),
        "est_d": -tcol("rel_alt"), "est_vn": tcol("vn"), "est_ve": tcol("ve"),
        "est_vd": tcol("vd"), "est_roll_deg": tcol("roll_deg"),
        "est_pitch_deg": tcol("pitch_deg"), "est_yaw_deg": tcol("yaw_deg"),
        "est_along_m": tcol("along_m"), "est_cross_m": tcol("cross_m"),
        "est_speed_m_s": tcol("speed_m_s"),
    }  # fmt: skip
    cols.update(est)
    cols.update({"gps_fix": tcol("gps_fix"), "gps_sats": tcol("gps_sats")})
    for src, dst in (("sp_vn", "sp_vn"), ("sp_ve", "sp_ve"), ("sp_vd", "sp_vd"),
                     ("sp_roll", "sp_roll_deg"), ("sp_pitch", "sp_pitch_deg"),
                     ("sp_yaw", "sp_yaw_deg"), ("sp_thrust", "sp_thrust")):  # fmt: skip
        cols[dst] = tcol(src)
    for src, dst in (("l", "l"), ("a", "a"), ("e_sat", "e"), ("N", "N"), ("N_d", "N_d"),
                     ("s", "s"), ("u", "u"), ("delta_deg", "delta_deg"),
                     ("course_deg", "course_deg"), ("course_rate", "course_rate")):  # fmt: skip
        cols[dst] = tcol(src)
    cols["gps_lost"] = tcol("gps_lost")

    # Ground truth, nearest sample in sim time.
    truth_path = run_dir / "truth.csv"
    truth = read_csv_columns(truth_path) if truth_path.is_file() else {}
    if truth and len(truth.get("t", ())) >= 2 and n:
        tt = truth["t"]
        j = _nearest(tt, t)
        dt = tt[j] - t
        ok = np.abs(dt) <= _MAX_TRUTH_GAP_S

        def take(key: str, scale: float = 1.0) -> np.ndarray:
            a = truth.get(key)
            if a is None or a.dtype == object:
                return nan
            return np.where(ok, a[j] * scale, math.nan)

        lat, lon = take("lat"), take("lon")
        tn, te, _ = frame.to_ned_many(lat, lon, 0.0)
        along, cross = frame.track_many(tn, te)
        deg = 180.0 / math.pi
        cols.update({
            "true_lat": lat, "true_lon": lon, "true_alt": take("alt"),
            "true_n": tn, "true_e": te, "true_d": take("d"),
            "true_vn": take("vn"), "true_ve": take("ve"), "true_vd": take("vd"),
            "true_roll_deg": take("roll", deg), "true_pitch_deg": take("pitch", deg),
            "true_yaw_deg": take("yaw", deg), "true_along_m": along, "true_cross_m": cross,
            "eph": take("eph"), "pos_valid": take("pos_valid"), "armed": take("armed"),
            "battery_pct": take("battery_pct"), "wind_n": take("wind_n"),
            "wind_e": take("wind_e"), "truth_dt": np.where(ok, dt, math.nan),
        })  # fmt: skip
        mode = truth.get("mode")
        if mode is not None:
            cols["mode"] = np.where(ok, mode[j].astype(object), "").astype(object)
    active = np.zeros(n)
    for f in scenario.faults:
        if f.at_s is not None:
            active[(t >= f.at_s) & (t < f.at_s + f.duration_s)] = 1.0
    cols["fault_active"] = active
    for key in TABLE_COLUMNS:
        if key not in cols:
            cols[key] = np.array([""] * n, dtype=object) if key in _TEXT_COLUMNS else nan
    return {key: cols[key] for key in TABLE_COLUMNS}


def _fmt_column(a: np.ndarray) -> list[str]:
    if a.dtype == object:
        return ["" if v is None else str(v) for v in a.tolist()]
    return ["" if v != v else f"{v + 0.0:.10g}" for v in a.tolist()]  # + 0.0: no "-0"


def write_table(path: Path, cols: dict[str, np.ndarray]) -> None:
    """Write the merged table as CSV (header ``TABLE_COLUMNS``), atomically."""
    text = [_fmt_column(cols[k]) for k in TABLE_COLUMNS]
    with atomic_file(path, newline="") as f:
        w = csv.writer(f)
        w.writerow(TABLE_COLUMNS)
        w.writerows(zip(*text, strict=True))


# --- GeoJSON ------------------------------------------------------------------------------------


def _line(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray | None) -> list[list[float]]:
    ok = np.isfinite(lat) & np.isfinite(lon)
    if alt is not None:
        ok &= np.isfinite(alt)
    idx = np.nonzero(ok)[0]
    if len(idx) > _MAX_GEOJSON_POINTS:
        step = math.ceil(len(idx) / _MAX_GEOJSON_POINTS)
        idx = np.concatenate([idx[::step], idx[-1:]])
    if alt is None:
        return [[round(float(lon[i]), 8), round(float(lat[i]), 8)] for i in idx]
    return [
        [round(float(lon[i]), 8), round(float(lat[i]), 8), round(float(alt[i]), 3)] for i in idx
    ]


def line_geometry(coords: list[list[float]]) -> dict[str, Any]:
    """A GeoJSON line through ``coords`` (``[lon, lat(, alt)]``): a LineString, or, where it
    crosses the antimeridian, a MultiLineString cut there (RFC 7946 §3.1.9), so no segment
    spans the globe the wrong way round. The cut point is interpolated on both sides."""
    parts: list[list[list[float]]] = [[coords[0]]] if coords else [[]]
    for p, q in itertools.pairwise(coords):
        d = q[0] - p[0]
        if abs(d) > 180.0:
            edge = math.copysign(180.0, p[0])
            q_lon = q[0] + (360.0 if d < 0 else -360.0)  # q beside p, past the edge
            span = q_lon - p[0]  # 0 only for p and q both on the antimeridian (+-180)
            f = (edge - p[0]) / span if span else 0.0
            rest = [round(a + f * (b - a), 8 if k == 1 else 3) for k, (a, b) in
                    enumerate(zip(p[1:], q[1:], strict=True), start=1)]  # fmt: skip
            parts[-1].append([edge, *rest])
            parts.append([[-edge, *rest]])
        parts[-1].append(q)
    if len(parts) == 1:
        return {"type": "LineString", "coordinates": parts[0]}
    return {"type": "MultiLineString", "coordinates": parts}


def _feature(geometry: dict[str, Any], **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "geometry": geometry, "properties": props}


def write_geojson(
    path: Path,
    scenario: Scenario,
    cols: dict[str, np.ndarray],
    stage_times: dict[str, list[float]],
) -> dict[str, Any]:
    """RFC 7946 FeatureCollection: the planned A1->A2 line, A1 and A2, the flown track (truth and
    estimate, [lon, lat, alt AMSL]) and the position at each stage start. Lines crossing the
    antimeridian are MultiLineStrings cut there (:func:`line_geometry`)."""
    a1, a2 = scenario.a1, scenario.a2
    feats = [
        _feature(line_geometry([[a1.lon_deg, a1.lat_deg], [a2.lon_deg, a2.lat_deg]]),
                 name=f"{scenario.name}: A1->A2 (planned)", role="planned",
                 length_m=round(scenario.frame.length_m, 3)),
        _feature({"type": "Point", "coordinates": [a1.lon_deg, a1.lat_deg]}, name="A1",
                 role="waypoint"),
        _feature({"type": "Point", "coordinates": [a2.lon_deg, a2.lat_deg]}, name="A2",
                 role="waypoint"),
    ]  # fmt: skip
    for who, key in (("truth", "true"), ("estimate", "est")):
        coords = _line(cols[f"{key}_lat"], cols[f"{key}_lon"], cols[f"{key}_alt"])
        if len(coords) >= 2:
            feats.append(
                _feature(line_geometry(coords),
                         name=f"{scenario.name}: flown ({who})", role=f"flown_{who}")
            )  # fmt: skip
    t = cols["t"]
    lat = np.where(np.isfinite(cols["true_lat"]), cols["true_lat"], cols["est_lat"])
    lon = np.where(np.isfinite(cols["true_lon"]), cols["true_lon"], cols["est_lon"])
    for stage, (t0, _t1) in stage_times.items():
        if not len(t):
            break
        i = int(np.clip(np.searchsorted(t, t0), 0, len(t) - 1))
        if math.isfinite(lat[i]) and math.isfinite(lon[i]):
            feats.append(
                _feature({"type": "Point",
                          "coordinates": [round(float(lon[i]), 8), round(float(lat[i]), 8)]},
                         name=f"{stage} start", role="stage", stage=stage, t=round(t0, 3))
            )  # fmt: skip
    doc = {"type": "FeatureCollection", "name": scenario.name, "features": feats}
    text = json.dumps(doc, allow_nan=False) + "\n"
    with atomic_file(path) as f:
        f.write(text)
    return doc


# --- everything ---------------------------------------------------------------------------------


def export_run(
    run_dir: Path,
    scenario: Scenario | None = None,
    summary: dict[str, Any] | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Write ``table.csv``, ``track.geojson`` and (``plots``) the PNGs into ``run_dir``; record
    them under ``"files"`` in ``summary.json``. Returns ``{kind: path}``."""
    if summary is None:
        summary = load_summary(run_dir)
    if scenario is None:
        scenario = scenario_from_summary(summary, str(run_dir / "summary.json"))
    stage_times = summary.get("stage_times") or {}
    if not stage_times or summary.get("outcome") == "running":
        stage_times = stage_times_from_events(read_events(run_dir / "events.jsonl"))
    cols = merge_table(run_dir, scenario)
    files: dict[str, Path] = {}
    write_table(run_dir / "table.csv", cols)
    files["table"] = run_dir / "table.csv"
    write_geojson(run_dir / "track.geojson", scenario, cols, stage_times)
    files["geojson"] = run_dir / "track.geojson"
    if plots:
        # Lazy: matplotlib adds ~0.3 s (measured, warm cache) to every import of this module,
        # which `report` and `export --no-plots` never need.
        from .plots import plot_run

        files.update(plot_run(run_dir, scenario, cols, stage_times))
    if (run_dir / "summary.json").is_file():
        summary = dict(summary)
        summary["files"] = {k: p.name for k, p in files.items()}
        summary["table_rows"] = len(cols["t"])
        write_json_atomic(run_dir / "summary.json", summary)
    return files
