"""Flight metrics, as in the paper's Table I plus what it leaves out (``docs/guidance-law.md`` §6).

Pure numpy; no I/O. All positions go through one :class:`~sitl_harness.geo.TrackFrame` (WGS84
tangent plane about A1), so path and vehicle share one projection (note §5).

Distances (Table I's "setting" and "actual"):

* ``setting_distance_m``: eq. (4) from A1 to A2 (``setting_distance_wgs84_m``: the same in the
  WGS84 plane, 0.64 % shorter at 10 N);
* ``actual_distance_m``: eq. (4) from A1 to the final position, where the vehicle came to rest
  after tracking (``final_lat``/``final_lon``, e.g. the mean position of the hold at A2);
  ``actual_distance_wgs84_m`` likewise; ``flown_path_length_m``: horizontal length of the
  path flown during tracking (sum of the tracking samples' segment lengths).

RMSE La / Lo, eq. (27): the paper does not say how set and actual points were paired, so two
pairings are provided and both are reported:

* **time** pairing (``*_time``): tracking sample ``k`` at time ``t_k`` is paired with a reference
  point that leaves A1 at the first tracking sample and moves along A1->A2 at the nominal speed,
  stopping at A2. The vehicle's lag behind that point shows up as an along-track error, which for
  Table I's almost north-south lines is a latitude (La) error, as in Table I (note §6).
* **foot**-point pairing (``*_foot``): each sample is paired with its closest point on the segment
  A1A2. Only the cross-track error remains, so for a north-south line RMSE La is ~0.

``rmse_la_*_deg`` / ``rmse_lo_*_deg`` are eq. (27) on latitude / longitude in degrees (the
longitude differences wrapped to (-180, 180], so a flight across the antimeridian scores its
real error, not 360 deg). ``rmse_la_*_m`` / ``rmse_lo_*_m`` are the same pairings in metres: the
north / east components of the error in the tangent plane about A1. Degrees of longitude mislead
away from the equator (a degree is 111 km at 0 N, 9.7 km at 85 N, 0 at the pole); the metres
do not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .geo import GeoPoint, TrackFrame, eq4_distance, wrap_180

__all__ = [
    "FlightMetrics",
    "compute_metrics",
    "foot_point_pairing",
    "orbital_error",
    "rmse",
    "stage_durations",
    "time_pairing",
]


def orbital_error(actual_m: float, setting_m: float) -> float:
    """Table I's "orbital error" as a fraction: ``(actual - setting) / actual`` (note §6).

    Multiply by 100 for Table I's percent. (Dividing by the setting distance reproduces none of
    Table I's rows.)
    """
    if actual_m == 0:
        raise ValueError("orbital_error: actual distance is 0")
    return (actual_m - setting_m) / actual_m


def rmse(set_values: np.ndarray, actual_values: np.ndarray, *, degrees: bool = False) -> float:
    """Eq. (27): ``sqrt(1/n sum (tau_a - lambda_a)^2)``, ``tau`` set, ``lambda`` actual.

    ``degrees=True``: the values are angles in degrees (longitudes) and each difference is
    wrapped to (-180, 180] first (179.9 and -179.9 are 0.2 apart).
    """
    s = np.asarray(set_values, dtype=float)
    a = np.asarray(actual_values, dtype=float)
    if s.shape != a.shape:
        raise ValueError(f"rmse: shapes differ: {s.shape} vs {a.shape}")
    if s.size == 0:
        raise ValueError("rmse: no pairs")
    diff = wrap_180(s - a) if degrees else s - a
    return float(np.sqrt(np.mean(diff**2)))


def foot_point_pairing(
    frame: TrackFrame, n: np.ndarray, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Set points for eq. (27) by foot point: closest point of segment A1A2 to each (n, e)."""
    along, _ = frame.track_many(n, e)
    return frame.point_at_many(np.clip(along, 0.0, frame.length_m))


def time_pairing(
    frame: TrackFrame, t: np.ndarray, t0: float, speed_m_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Set points for eq. (27) by time: ``along = clip(v (t - t0), 0, |A1A2|)`` on the line."""
    tt = np.asarray(t, dtype=float)
    return frame.point_at_many(np.clip(speed_m_s * (tt - t0), 0.0, frame.length_m))


def stage_durations(stage_times: Mapping[str, float], t_end: float) -> dict[str, float]:
    """Durations from stage **start** times: each stage lasts until the next one starts (in time
    order); the last one until ``t_end``."""
    items = sorted(stage_times.items(), key=lambda kv: kv[1])
    out: dict[str, float] = {}
    for i, (name, start) in enumerate(items):
        end = items[i + 1][1] if i + 1 < len(items) else t_end
        out[name] = float(end - start)
    return out


@dataclass
class FlightMetrics:
    """Metrics of one flight. Lengths in m, angles in deg, RMSE La/Lo in deg and m, times in s.

    ``None`` means "not computable" (e.g. no tracking samples). See the module docstring for the
    definitions of the distances and the two eq. (27) pairings.
    """

    setting_distance_m: float
    setting_distance_wgs84_m: float
    actual_distance_m: float
    actual_distance_wgs84_m: float
    orbital_error_pct: float | None
    flown_path_length_m: float | None
    final_error_m: float
    final_along_m: float
    final_cross_m: float
    n_tracking_samples: int
    tracking_duration_s: float | None
    reference_speed_m_s: float | None
    rmse_la_time_deg: float | None
    rmse_lo_time_deg: float | None
    rmse_la_foot_deg: float | None
    rmse_lo_foot_deg: float | None
    rmse_la_time_m: float | None
    rmse_lo_time_m: float | None
    rmse_la_foot_m: float | None
    rmse_lo_foot_m: float | None
    rmse_along_time_m: float | None
    cross_track_rmse_m: float | None
    cross_track_max_m: float | None
    cross_track_p95_m: float | None
    max_roll_deg: float | None
    max_pitch_deg: float | None
    roll_rms_deg: float | None
    pitch_rms_deg: float | None
    tilt_rms_deg: float | None
    tilt_max_deg: float | None
    stage_times_s: dict[str, float] = field(default_factory=dict)
    stage_durations_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (floats, ints, None, nested dicts)."""
        return {k: _jsonable(v) for k, v in asdict(self).items()}


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    return v


def _opt(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compute_metrics(
    frame: TrackFrame,
    t: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    alt: np.ndarray,
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    tracking_mask: np.ndarray,
    final_lat: float,
    final_lon: float,
    stage_times: dict[str, float] | None = None,
    *,
    speed_m_s: float | None = None,
) -> FlightMetrics:
    """Compute :class:`FlightMetrics` from a flight log.

    ``t``, ``lat``/``lon`` (deg), ``alt`` (m, same datum as ``frame.a1.alt_m``), ``roll_rad``,
    ``pitch_rad`` and ``tracking_mask`` (True while tracking A1->A2) are equal-length samples.
    ``final_lat``/``final_lon``: where the vehicle came to rest after tracking. ``stage_times``:
    stage name -> **start** time (same clock as ``t``); durations follow by differences.
    ``speed_m_s``: speed of the time-pairing reference (pass the scenario's nominal speed); if
    omitted, the mean along-track speed over the tracking samples is used.

    Attitude metrics (Fig. 7) use the tracking samples; tilt is the body-axis tilt
    ``acos(cos roll cos pitch)``.
    """
    arrays = [np.asarray(x) for x in (t, lat, lon, alt, roll_rad, pitch_rad, tracking_mask)]
    n_samples = arrays[0].shape
    names = ("t", "lat", "lon", "alt", "roll_rad", "pitch_rad", "tracking_mask")
    for name, arr in zip(names, arrays, strict=True):
        if arr.ndim != 1 or arr.shape != n_samples:
            raise ValueError(f"compute_metrics: {name} has shape {arr.shape}, expected {n_samples}")
    tt, la, lo, al, roll, pitch = (np.asarray(x, dtype=float) for x in arrays[:6])
    mask = arrays[6].astype(bool)

    final = GeoPoint(float(final_lat), float(final_lon))
    setting = eq4_distance(frame.a1, frame.a2)
    actual = eq4_distance(frame.a1, final)
    fn, fe, _ = frame.to_ned(final.lat_deg, final.lon_deg, frame.a1.alt_m)
    n2, e2 = frame.a2_ne
    f_along, f_cross = frame.track(fn, fe)

    n, e, _ = frame.to_ned_many(la, lo, al)
    along, cross = frame.track_many(n, e)
    k = int(mask.sum())

    res: dict[str, Any] = dict(
        rmse_la_time_deg=None,
        rmse_lo_time_deg=None,
        rmse_la_foot_deg=None,
        rmse_lo_foot_deg=None,
        rmse_la_time_m=None,
        rmse_lo_time_m=None,
        rmse_la_foot_m=None,
        rmse_lo_foot_m=None,
        rmse_along_time_m=None,
        cross_track_rmse_m=None,
        cross_track_max_m=None,
        cross_track_p95_m=None,
        max_roll_deg=None,
        max_pitch_deg=None,
        roll_rms_deg=None,
        pitch_rms_deg=None,
        tilt_rms_deg=None,
        tilt_max_deg=None,
        flown_path_length_m=None,
        tracking_duration_s=None,
        reference_speed_m_s=None,
    )
    if k > 0:
        tk, nk, ek, lak, lok = tt[mask], n[mask], e[mask], la[mask], lo[mask]
        ck, ak = cross[mask], along[mask]
        duration = float(tk[-1] - tk[0])
        if speed_m_s is None:
            v_ref = (ak[-1] - ak[0]) / duration if duration > 0 else math.nan
        else:
            v_ref = float(speed_m_s)
        # eq. (27), time pairing
        if math.isfinite(v_ref):
            sn, se = time_pairing(frame, tk, float(tk[0]), v_ref)
            slat, slon, _ = frame.to_geodetic_many(sn, se, -al[mask] + frame.a1.alt_m)
            ref_along = np.clip(v_ref * (tk - tk[0]), 0.0, frame.length_m)
            res.update(
                rmse_la_time_deg=rmse(slat, lak),
                rmse_lo_time_deg=rmse(slon, lok, degrees=True),
                rmse_la_time_m=rmse(sn, nk),
                rmse_lo_time_m=rmse(se, ek),
                rmse_along_time_m=rmse(ref_along, ak),
            )
        # eq. (27), foot-point pairing
        fn_, fe_ = foot_point_pairing(frame, nk, ek)
        flat, flon, _ = frame.to_geodetic_many(fn_, fe_, -al[mask] + frame.a1.alt_m)
        abs_c = np.abs(ck)
        tilt = np.arccos(np.clip(np.cos(roll[mask]) * np.cos(pitch[mask]), -1.0, 1.0))
        res.update(
            rmse_la_foot_deg=rmse(flat, lak),
            rmse_lo_foot_deg=rmse(flon, lok, degrees=True),
            rmse_la_foot_m=rmse(fn_, nk),
            rmse_lo_foot_m=rmse(fe_, ek),
            cross_track_rmse_m=float(np.sqrt(np.mean(ck**2))),
            cross_track_max_m=float(abs_c.max()),
            cross_track_p95_m=float(np.percentile(abs_c, 95)),
            max_roll_deg=float(np.degrees(np.abs(roll[mask]).max())),
            max_pitch_deg=float(np.degrees(np.abs(pitch[mask]).max())),
            roll_rms_deg=float(np.degrees(np.sqrt(np.mean(roll[mask] ** 2)))),
            pitch_rms_deg=float(np.degrees(np.sqrt(np.mean(pitch[mask] ** 2)))),
            tilt_rms_deg=float(np.degrees(np.sqrt(np.mean(tilt**2)))),
            tilt_max_deg=float(np.degrees(tilt.max())),
            flown_path_length_m=float(np.sum(np.hypot(np.diff(nk), np.diff(ek)))),
            tracking_duration_s=duration,
            reference_speed_m_s=_opt(v_ref),
        )

    stimes = {str(kk): float(v) for kk, v in (stage_times or {}).items()}
    t_end = float(tt[-1]) if tt.size else 0.0
    return FlightMetrics(
        setting_distance_m=setting,
        setting_distance_wgs84_m=frame.length_m,
        actual_distance_m=actual,
        actual_distance_wgs84_m=math.hypot(fn, fe),
        orbital_error_pct=100.0 * orbital_error(actual, setting) if actual > 0 else None,
        final_error_m=math.hypot(fn - n2, fe - e2),
        final_along_m=f_along,
        final_cross_m=f_cross,
        n_tracking_samples=k,
        stage_times_s=stimes,
        stage_durations_s=stage_durations(stimes, t_end),
        **res,
    )
