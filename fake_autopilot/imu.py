"""HIGHRES_IMU (105): the IMU as PX4 publishes it on request (MAVSDK ``Telemetry.imu``).

Accelerometer: the specific force in body FRD (m/s^2; -9.81 on z at rest), gyro: the body rates
(rad/s), magnetometer: a dipole Earth field at the home latitude rotated into the body (gauss),
barometer: the ISA pressure (hPa) and temperature at the true altitude. All from ground truth and
noise-free: it draws nothing from the simulation's random generator, so asking for it leaves a
flight unchanged.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from .mavlink import mav

if TYPE_CHECKING:
    from .simulation import Simulation

GRAVITY = 9.80665
EARTH_FIELD_G = 0.31  # equatorial surface field of a dipole Earth, gauss
FIELDS_UPDATED = 0x1FFF  # acc, gyro, mag (x, y, z each), abs/diff pressure, pressure alt, temp


def ned_to_body(q: tuple[float, float, float, float], v: tuple[float, float, float]):
    """Rotate an NED vector into the body (FRD) frame of body->NED quaternion ``q``."""
    w, x, y, z = q
    vn, ve, vd = v
    return (
        (1 - 2 * (y * y + z * z)) * vn + 2 * (x * y + w * z) * ve + 2 * (x * z - w * y) * vd,
        2 * (x * y - w * z) * vn + (1 - 2 * (x * x + z * z)) * ve + 2 * (y * z + w * x) * vd,
        2 * (x * z + w * y) * vn + 2 * (y * z - w * x) * ve + (1 - 2 * (x * x + y * y)) * vd,
    )


def earth_field_ned(lat_deg: float) -> tuple[float, float, float]:
    """A dipole field aligned with the spin axis: north and down components, gauss."""
    phi = math.radians(lat_deg)
    return EARTH_FIELD_G * math.cos(phi), 0.0, 2.0 * EARTH_FIELD_G * math.sin(phi)


def isa(alt_m: float) -> tuple[float, float]:
    """International Standard Atmosphere below 11 km: (pressure hPa, temperature degC)."""
    h = max(-500.0, min(11_000.0, alt_m))
    return 1013.25 * (1.0 - 2.25577e-5 * h) ** 5.25588, 15.0 - 0.0065 * h


class ImuPublisher:
    """Builds HIGHRES_IMU; the accelerometer is the mean specific force since the previous
    sample (the change of the true velocity over the interval, as an IMU's delta velocity),
    which a single 250 Hz step's difference would not be (it carries the motors' ripple)."""

    def __init__(self) -> None:
        self._last: tuple[float, float, float, float] | None = None  # t, vn, ve, vd

    def build(self, s: Simulation) -> Any:
        t = s.truth
        q = (t.qw, t.qx, t.qy, t.qz)
        last = self._last
        if last is not None and s.t - last[0] > 1e-6:
            dt = s.t - last[0]
            an, ae, ad = (t.vn - last[1]) / dt, (t.ve - last[2]) / dt, (t.vd - last[3]) / dt
        else:
            an, ae, ad = s.acc_ned
        self._last = (s.t, t.vn, t.ve, t.vd)
        acc = ned_to_body(q, (an, ae, ad - GRAVITY))
        mag = ned_to_body(q, earth_field_ned(s.origin.lat_deg))
        alt = s.origin.alt_m - t.pd
        pressure, temp = isa(alt)
        return mav.MAVLink_highres_imu_message(
            int(s.t * 1e6), acc[0], acc[1], acc[2], t.p, t.q, t.r, mag[0], mag[1], mag[2],
            pressure, 0.0, alt, temp, FIELDS_UPDATED, 0,
        )  # fmt: skip
