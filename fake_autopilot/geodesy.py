"""Local NED <-> WGS84 geodetic about the EKF origin, in plain floats (a few µs a call).

Exact ECEF round trip: geodetic -> ECEF -> rotation into the origin's NED; back with the
rotation transposed and an iterated latitude (converges to < 1e-12 rad in 4 iterations near
the surface). Valid everywhere, the poles included (a pole's longitude is 0 by convention, as
``atan2(0, 0)``). Checked against pymap3d (the harness's WGS84 library) in the unit tests.

Why not the harness's converter (``sitl_harness.geo.TrackFrame``, on pymap3d and numpy): the
fake is the vehicle, and a vehicle knows nothing of the harness that tests it. It must not
import ``sitl_harness`` (it ships as its own program and stands in for PX4), and it converts
for every telemetry message in plain floats: 4.5 µs a call here, 276 µs in
``pymap3d.ned2geodetic`` (measured). The two are kept apart on purpose and agree to 1e-10 deg
(``tests/unit/test_fake_geodesy.py``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from math import atan2, hypot

A = 6378137.0  # WGS84 semi-major axis, m
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
RAD_TO_DEG = 180.0 / math.pi
"""What ``math.degrees`` multiplies by (CPython's ``radToDeg``): the same double, bit for bit."""


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = A / math.sqrt(1.0 - E2 * s * s)
    return (
        (n + alt_m) * c * math.cos(lon),
        (n + alt_m) * c * math.sin(lon),
        (n * (1 - E2) + alt_m) * s,
    )


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Iterate ``lat = atan2(z + e² N sin(lat), p)`` from the ellipsoid-surface guess, then
    ``h = p cos(lat) + z sin(lat) - a² / N``: no division by ``cos(lat)`` or ``N + h``, so the
    poles (``p = 0``) and the Earth's centre are ordinary points."""
    lon = atan2(y, x)
    p = hypot(x, y)
    lat = atan2(z, p * (1.0 - E2))
    for _ in range(4):
        s = math.sin(lat)
        n = A / math.sqrt(1.0 - E2 * s * s)
        lat = atan2(z + E2 * n * s, p)
    s, c = math.sin(lat), math.cos(lat)
    h = p * c + z * s - A * math.sqrt(1.0 - E2 * s * s)
    return lat * RAD_TO_DEG, lon * RAD_TO_DEG, h  # math.degrees, without its boxed call


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL (the ellipsoid is taken as the geoid: no undulation model)
    _rot: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _ecef: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        object.__setattr__(self, "_rot", (sl, cl, so, co))
        object.__setattr__(self, "_ecef", geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m))

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        sl, cl, so, co = self._rot
        x0, y0, z0 = self._ecef
        u = -d
        x = x0 - sl * co * n - so * e + cl * co * u
        y = y0 - sl * so * n + co * e + cl * so * u
        z = z0 + cl * n + sl * u
        return ecef_to_geodetic(x, y, z)

    def to_ned(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        sl, cl, so, co = self._rot
        x, y, z = geodetic_to_ecef(lat, lon, alt)
        dx, dy, dz = x - self._ecef[0], y - self._ecef[1], z - self._ecef[2]
        n = -sl * co * dx - sl * so * dy + cl * dz
        e = -so * dx + co * dy
        u = cl * co * dx + cl * so * dy + sl * dz
        return n, e, -u
