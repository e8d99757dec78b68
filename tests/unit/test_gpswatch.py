"""GpsWatch on synthetic telemetry: decisions on the vehicle's measurements, not on when the
harness happened to see them."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.gpswatch import GpsWatch

A1 = GeoPoint(-33.86, 151.21)
FRAME = TrackFrame(A1, GeoPoint(-33.8596, 151.21))  # ~44 m due north
DT = 0.05  # the runner's control period
SPEED = 2.5  # m/s north


@dataclass
class Tel:
    """The fields of the runner's TelemetryCache that GpsWatch reads."""

    lat: float = math.nan
    lon: float = math.nan
    vn: float = math.nan
    ve: float = math.nan
    position_t: float = math.nan
    global_position_ok: bool = True
    gps_fix: int = 3
    fix_t: float = math.nan
    fix_lat: float = math.nan
    fix_lon: float = math.nan
    fix_speed: float = math.nan
    fix_cog_deg: float = math.nan
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0


def _latlon(north_m: float, east_m: float = 0.0) -> tuple[float, float]:
    lat, lon, _ = FRAME.to_geodetic(north_m, east_m, 0.0)
    return lat, lon


def _fly(watch, seconds, *, vel=(SPEED, 0.0), cmd=(SPEED, 0.0), latency=None, frozen_at=None,
         jump_m=0.0, jump_at=math.inf):  # fmt: skip
    """Fly at ``vel`` (m/s north, east) for ``seconds`` with ``cmd`` commanded; the estimate
    the harness holds at control time t is the vehicle's of ``t - latency(t)``; fixes at 5 Hz
    stamped by the vehicle, frozen from ``frozen_at`` (position and velocity, as a stuck
    receiver), or ``jump_m`` north from ``jump_at``. Returns the transitions and the tel."""
    tel = Tel()
    out = []
    for k in range(round(seconds / DT)):
        t = k * DT
        seen = t - (latency(t) if latency else 0.0)
        tel.lat, tel.lon = _latlon(vel[0] * seen, vel[1] * seen)
        tel.vn, tel.ve, tel.position_t = vel[0], vel[1], t
        t_fix = math.floor(t * 5) / 5
        at = t_fix if frozen_at is None else min(t_fix, frozen_at)
        jump = jump_m if t_fix >= jump_at else 0.0
        tel.fix_t = t_fix
        tel.fix_lat, tel.fix_lon = _latlon(vel[0] * at + jump, vel[1] * at)
        tel.fix_speed = math.hypot(*vel)
        tel.fix_cog_deg = math.degrees(math.atan2(vel[1], vel[0]))
        out += [(t, what) for what in watch.update(tel, t, cmd[0], cmd[1])]
    return out


def test_a_fix_on_time_is_never_lost():
    assert _fly(GpsWatch(FRAME), 10.0) == []


def test_late_estimates_are_not_a_bad_fix():
    """The harness falls behind: what it receives lags more and more (a backlog building to
    0.8 s over 1 s), then it catches up. The receiver's stamped fixes are consistent all along:
    no loss (reading arrival times as measurement times saw 2 m of inconsistency here)."""

    def latency(t: float) -> float:
        return 0.8 * (t - 4.0) if 4.0 <= t < 5.0 else 0.0

    assert _fly(GpsWatch(FRAME), 8.0, latency=latency) == []


def test_a_frozen_fix_is_lost_within_the_window():
    """Stuck at t = 4 s: the fix stays put while its velocity says 2.5 m/s."""
    watch = GpsWatch(FRAME)
    out = _fly(watch, 6.0, frozen_at=4.0)
    assert out and out[0][1] == "lost"
    # 2.5 m/s x s of drift against 1 m + 20 %: over the allowed after ~0.6 s of frozen fix
    assert 4.4 <= out[0][0] <= 5.0, out
    assert watch.reason.startswith("fix inconsistent")


def test_a_jumping_fix_is_lost_at_once():
    watch = GpsWatch(FRAME)
    out = _fly(watch, 6.0, jump_m=8.0, jump_at=4.0)
    assert out and out[0][1] == "lost" and 4.0 <= out[0][0] <= 4.3, out


def test_dead_reckoning_in_hover_follows_the_vehicles_velocity():
    """Hovering (zero commanded) while a crosswind carries the vehicle east at 1.5 m/s, the
    fix freezes: the dead reckoning integrates the velocity the vehicle reports, not the
    command, so it stays with the vehicle."""
    watch = GpsWatch(FRAME)
    out = _fly(watch, 6.0, vel=(0.0, 1.5), cmd=(0.0, 0.0), frozen_at=2.0)
    assert [w for _, w in out] == ["lost"] and watch.lost
    t_end = 6.0 - DT
    assert math.hypot(watch.n, watch.e - 1.5 * t_end) < 0.1, (watch.n, watch.e)
