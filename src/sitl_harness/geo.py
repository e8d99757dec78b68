"""Geodesy for the straight-line tracking task.

Two families live here:

* ``eq2_*`` ... ``eq6_*``: the paper's formulas (2)-(6) as printed (eq. (6) with the
  parenthesis moved, see ``docs/guidance-law.md`` §5), with one change so they hold anywhere on
  Earth: the longitude difference ``lo2 - lo1`` is wrapped to (-180, 180] (the short way round,
  across the antimeridian). They are kept for comparison with Table I; (4) is a spherical
  equirectangular distance with ``Er = 6378137 m`` and (6) is in degrees.
* :class:`TrackFrame`: a WGS84 local tangent plane (NED) about A1, used for everything that flies
  or is measured. Along-track is measured from A1 toward A2, cross-track is positive to the
  right of A1->A2 (note §1).

The fake autopilot keeps its own plain-float WGS84 converter (``fake_autopilot/geodesy.py``) on
purpose: it is a separate process and package that must not import the harness (it is checked
against pymap3d in ``tests/unit/test_fake_geodesy.py``).

Angles are bearings: from north, positive clockwise.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, overload

if TYPE_CHECKING:
    import numpy as np

# numpy and pymap3d are imported by the vectorised functions that use them, not here: the CLI
# checks its input with this module (a line's length, its pole) before anything runs, and
# numpy would double the cost of a refused command line. A float needs neither.

__all__ = [
    "EARTH_RADIUS_M",
    "GeoPoint",
    "TrackFrame",
    "eq2_deltas",
    "eq2_line_coefficients",
    "eq3_radians",
    "eq4_distance",
    "eq5_track_angle",
    "eq6_cross_track",
    "wrap_180",
    "wrap_pi",
]

EARTH_RADIUS_M = 6378137.0
"""``Er`` of eq. (4) (the WGS84 semi-major axis used as a sphere radius)."""

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)
_WGS84_B = _WGS84_A * (1.0 - _WGS84_F)
_WGS84_EP2 = _WGS84_E2 / (1.0 - _WGS84_E2)
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point: latitude/longitude in degrees, altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


def _is_array(x: object) -> bool:
    """``x`` is a numpy array (none can exist before numpy is imported, so a float never imports
    it)."""
    np_ = sys.modules.get("numpy")
    return np_ is not None and isinstance(x, np_.ndarray)


@overload
def wrap_pi(angle: float) -> float: ...
@overload
def wrap_pi(angle: np.ndarray) -> np.ndarray: ...
def wrap_pi(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (rad) to (-pi, pi]. Accepts a float or a numpy array."""
    if _is_array(angle):
        import numpy as np

        w = np.remainder(angle + math.pi, _TWO_PI) - math.pi  # [-pi, pi)
        return np.where(w <= -math.pi, w + _TWO_PI, w)
    r = math.remainder(float(angle), _TWO_PI)  # [-pi, pi]
    return math.pi if r <= -math.pi else r


@overload
def wrap_180(deg: float) -> float: ...
@overload
def wrap_180(deg: np.ndarray) -> np.ndarray: ...
def wrap_180(deg: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle or angle difference (deg) to (-180, 180]: ``179.9 - (-179.9)`` -> -0.2."""
    if _is_array(deg):
        import numpy as np

        w = np.remainder(deg + 180.0, 360.0) - 180.0  # [-180, 180)
        return np.where(w <= -180.0, w + 360.0, w)
    r = math.remainder(float(deg), 360.0)  # [-180, 180]
    return 180.0 if r <= -180.0 else r


# --------------------------------------------------------------------------------------------
# The paper's formulas (2)-(6)
# --------------------------------------------------------------------------------------------


def eq2_deltas(a1: GeoPoint, a2: GeoPoint) -> tuple[float, float]:
    """Eq. (2): ``(dla, dlo) = (la2 - la1, lo2 - lo1)`` in degrees, ``dlo`` wrapped to
    (-180, 180] (the short way round, so a line across the antimeridian stays short)."""
    return a2.lat_deg - a1.lat_deg, wrap_180(a2.lon_deg - a1.lon_deg)


def _lon_near(lon_deg: float, ref_deg: float) -> float:
    """``lon_deg`` shifted by whole turns to within 180 deg of ``ref_deg`` (unwrapped)."""
    return ref_deg + wrap_180(lon_deg - ref_deg)


def eq2_line_coefficients(a1: GeoPoint, a2: GeoPoint) -> tuple[float, float, float]:
    """Eq. (2): line coefficients ``a = lo2 - lo1``, ``b = la2 - la1``, ``c = la2 lo1 - la1 lo2``.

    In the raw-degree plane ``x = la``, ``y = lo`` the line A1A2 is ``a x - b y + c = 0``;
    ``lo2`` is taken within 180 deg of ``lo1`` (see :func:`eq2_deltas`).
    """
    lo2 = _lon_near(a2.lon_deg, a1.lon_deg)
    a = lo2 - a1.lon_deg
    b = a2.lat_deg - a1.lat_deg
    c = a2.lat_deg * a1.lon_deg - a1.lat_deg * lo2
    return a, b, c


def eq3_radians(a1: GeoPoint, a2: GeoPoint) -> tuple[float, float]:
    """Eq. (3): ``dLa = dla pi/180``, ``dLo = dlo pi/180 cos(la1 pi/180)`` (radians)."""
    dla, dlo = eq2_deltas(a1, a2)
    d_la = dla * math.pi / 180.0
    d_lo = dlo * math.pi / 180.0 * math.cos(a1.lat_deg * math.pi / 180.0)
    return d_la, d_lo


def eq4_distance(a1: GeoPoint, a2: GeoPoint) -> float:
    """Eq. (4): ``D = sqrt((dLa Er)^2 + (dLo Er)^2)`` in metres, ``Er = 6378137``.

    A spherical equirectangular distance; about 0.64 % longer than WGS84 at 10 N (note §5).
    """
    d_la, d_lo = eq3_radians(a1, a2)
    return math.sqrt((d_la * EARTH_RADIUS_M) ** 2 + (d_lo * EARTH_RADIUS_M) ** 2)


def eq5_track_angle(a1: GeoPoint, a2: GeoPoint) -> float:
    """Eq. (5): ``theta_t = atan2(lo2 - lo1, la2 - la1)`` on raw degrees (rad, clockwise).

    As printed it does not scale ``dlo`` by ``cos(la1)``; use :attr:`TrackFrame.bearing_rad`
    for the true bearing (note §5).
    """
    dla, dlo = eq2_deltas(a1, a2)
    return math.atan2(dlo, dla)


def eq6_cross_track(a1: GeoPoint, a2: GeoPoint, q: GeoPoint) -> float:
    """Eq. (6), parenthesis moved (note §5): ``l = -((a x_u + c)/b - y_u) cos(theta_t)``.

    ``x_u = q.lat_deg``, ``y_u = q.lon_deg`` (taken within 180 deg of ``lo1``). The result is
    the signed perpendicular distance from Q to A1A2 in the raw-degree plane, positive to the
    right of A1->A2, in **degrees** (lat- and lon-degrees mixed). Raises ``ValueError`` for an
    east-west line (``b = 0``).
    """
    a, b, c = eq2_line_coefficients(a1, a2)
    if b == 0.0:
        raise ValueError(
            "eq6_cross_track: east-west line (b = la2 - la1 = 0): eq. (6) divides by b "
            "and is undefined; use TrackFrame.track() instead"
        )
    theta_t = eq5_track_angle(a1, a2)
    y_u = _lon_near(q.lon_deg, a1.lon_deg)
    return -((a * q.lat_deg + c) / b - y_u) * math.cos(theta_t)


# --------------------------------------------------------------------------------------------
# WGS84 local tangent plane
# --------------------------------------------------------------------------------------------


def _geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * sl * sl)
    return (
        (n + alt_m) * cl * math.cos(lon),
        (n + alt_m) * cl * math.sin(lon),
        (n * (1.0 - _WGS84_E2) + alt_m) * sl,
    )


def _ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """ECEF -> geodetic (deg, deg, m): Bowring start, Newton-refined on the parametric latitude."""
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    if p < 1e-9:  # on the polar axis
        lat = math.copysign(math.pi / 2.0, z) if z != 0.0 else 0.0
        return math.degrees(lat), math.degrees(lon), abs(z) - _WGS84_B
    # Bowring's formula, iterated: converges to < 1e-15 rad in 2-3 passes near the surface.
    beta = math.atan2(z * _WGS84_A, p * _WGS84_B)
    lat = 0.0
    for _ in range(4):
        sb, cb = math.sin(beta), math.cos(beta)
        lat = math.atan2(z + _WGS84_EP2 * _WGS84_B * sb**3, p - _WGS84_E2 * _WGS84_A * cb**3)
        beta_new = math.atan2((1.0 - _WGS84_F) * math.sin(lat), math.cos(lat))
        if abs(beta_new - beta) < 1e-15:
            beta = beta_new
            break
        beta = beta_new
    sl, cl = math.sin(lat), math.cos(lat)
    n = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * sl * sl)
    alt = p * cl + (z + _WGS84_E2 * n * sl) * sl - n
    return math.degrees(lat), math.degrees(lon), alt


@dataclass(frozen=True)
class TrackFrame:
    """WGS84 local tangent plane (north, east, down) about A1, with the track A1->A2.

    ``to_ned``/``to_geodetic`` are exact WGS84 conversions (the same as pymap3d's
    ``geodetic2ned``/``ned2geodetic``; scalar calls use a pure-``math`` path of a few µs, the
    ``*_many`` variants use pymap3d). Altitudes are heights in the same datum as ``a1.alt_m``
    (pass ellipsoidal heights, or heights above home if A1 is home at ``alt_m = 0``).
    """

    a1: GeoPoint
    a2: GeoPoint
    _o: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _r: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _ne2: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name, p in (("a1", self.a1), ("a2", self.a2)):
            if not (math.isfinite(p.lat_deg) and math.isfinite(p.lon_deg)):
                raise ValueError(f"TrackFrame: {name} has non-finite coordinates: {p}")
            if not -90.0 <= p.lat_deg <= 90.0:
                raise ValueError(f"TrackFrame: {name}.lat_deg out of [-90, 90]: {p.lat_deg}")
        lat0 = math.radians(self.a1.lat_deg)
        lon0 = math.radians(self.a1.lon_deg)
        sl, cl = math.sin(lat0), math.cos(lat0)
        so, co = math.sin(lon0), math.cos(lon0)
        # rows: north, east, down unit vectors in ECEF
        rot = (-sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl)
        object.__setattr__(self, "_o", _geodetic_to_ecef(*_lla(self.a1)))
        object.__setattr__(self, "_r", rot)
        n2, e2, _ = self.to_ned(self.a2.lat_deg, self.a2.lon_deg, self.a1.alt_m)
        object.__setattr__(self, "_ne2", (n2, e2))

    # --- geometry of the path ---------------------------------------------------------------

    @property
    def length_m(self) -> float:
        """Horizontal WGS84 length of A1->A2 in the tangent plane (m)."""
        return math.hypot(*self._ne2)

    @property
    def bearing_rad(self) -> float:
        """Path bearing ``chi_p`` of A1->A2 in the local frame, clockwise from north (rad)."""
        return math.atan2(self._ne2[1], self._ne2[0])

    @property
    def a2_ne(self) -> tuple[float, float]:
        """(north, east) of A2 in the frame (m)."""
        return self._ne2

    def nearest_pole(self) -> tuple[str, float]:
        """(``"north"`` | ``"south"``, horizontal distance in m) of the pole of A1's hemisphere
        from the segment A1A2, measured in the tangent plane (exact enough where it matters:
        near the pole; far from it the distance is only known to be large)."""
        name, lat = ("north", 90.0) if self.a1.lat_deg >= 0.0 else ("south", -90.0)
        n, e, _ = self.to_ned(lat, 0.0, self.a1.alt_m)
        along, cross = self.track(n, e)
        return name, math.hypot(along - min(max(along, 0.0), self.length_m), cross)

    # --- conversions -----------------------------------------------------------------------

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic -> (north, east, down) metres about A1."""
        x, y, z = _geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        dx, dy, dz = x - self._o[0], y - self._o[1], z - self._o[2]
        r = self._r
        return (
            r[0] * dx + r[1] * dy + r[2] * dz,
            r[3] * dx + r[4] * dy + r[5] * dz,
            r[6] * dx + r[7] * dy + r[8] * dz,
        )

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(north, east, down) metres about A1 -> (lat_deg, lon_deg, alt_m)."""
        r = self._r
        x = self._o[0] + r[0] * n + r[3] * e + r[6] * d
        y = self._o[1] + r[1] * n + r[4] * e + r[7] * d
        z = self._o[2] + r[2] * n + r[5] * e + r[8] * d
        return _ecef_to_geodetic(x, y, z)

    def to_ned_many(
        self, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`to_ned` (pymap3d ``geodetic2ned``)."""
        import numpy as np
        import pymap3d

        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        alt = np.broadcast_to(np.asarray(alt_m, dtype=float), lat.shape)
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *_lla(self.a1))
        return np.asarray(n, dtype=float), np.asarray(e, dtype=float), np.asarray(d, dtype=float)

    def to_geodetic_many(
        self, n: np.ndarray, e: np.ndarray, d: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`to_geodetic` (pymap3d ``ned2geodetic``)."""
        import numpy as np
        import pymap3d

        nn = np.asarray(n, dtype=float)
        ee = np.asarray(e, dtype=float)
        dd = np.broadcast_to(np.asarray(d, dtype=float), nn.shape)
        lat, lon, alt = pymap3d.ned2geodetic(nn, ee, dd, *_lla(self.a1))
        return (
            np.asarray(lat, dtype=float),
            np.asarray(lon, dtype=float),
            np.asarray(alt, dtype=float),
        )

    # --- track coordinates -----------------------------------------------------------------

    def track(self, n: float, e: float) -> tuple[float, float]:
        """(north, east) -> (along_m from A1 toward A2, cross_m positive right of A1->A2)."""
        n2, e2 = self._ne2
        length = math.hypot(n2, e2)
        if length == 0.0:
            raise ValueError("TrackFrame.track: A1 and A2 coincide, the track is undefined")
        un, ue = n2 / length, e2 / length
        return n * un + e * ue, -n * ue + e * un

    def track_many(self, n: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`track`."""
        import numpy as np

        n2, e2 = self._ne2
        length = math.hypot(n2, e2)
        if length == 0.0:
            raise ValueError("TrackFrame.track_many: A1 and A2 coincide, the track is undefined")
        un, ue = n2 / length, e2 / length
        nn = np.asarray(n, dtype=float)
        ee = np.asarray(e, dtype=float)
        return nn * un + ee * ue, -nn * ue + ee * un

    def point_at(self, along_m: float, cross_m: float = 0.0) -> tuple[float, float]:
        """Inverse of :meth:`track`: (along, cross) -> (north, east)."""
        n2, e2 = self._ne2
        length = math.hypot(n2, e2)
        if length == 0.0:
            raise ValueError("TrackFrame.point_at: A1 and A2 coincide, the track is undefined")
        un, ue = n2 / length, e2 / length
        return along_m * un - cross_m * ue, along_m * ue + cross_m * un

    def point_at_many(
        self, along_m: np.ndarray, cross_m: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`point_at`."""
        import numpy as np

        n2, e2 = self._ne2
        length = math.hypot(n2, e2)
        if length == 0.0:
            raise ValueError("TrackFrame.point_at_many: A1 and A2 coincide")
        un, ue = n2 / length, e2 / length
        a = np.asarray(along_m, dtype=float)
        c = np.asarray(cross_m, dtype=float)
        return a * un - c * ue, a * ue + c * un


def _lla(p: GeoPoint) -> tuple[float, float, float]:
    return p.lat_deg, p.lon_deg, p.alt_m
