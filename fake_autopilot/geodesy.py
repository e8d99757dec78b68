"""Local NED <-> WGS84 geodetic about the EKF origin (pymap3d, the same model the harness uses)."""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL (the ellipsoid is taken as the geoid: no undulation model)

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        return pymap3d.ned2geodetic(n, e, d, self.lat_deg, self.lon_deg, self.alt_m)

    def to_ned(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        return pymap3d.geodetic2ned(lat, lon, alt, self.lat_deg, self.lon_deg, self.alt_m)
