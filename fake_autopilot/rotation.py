"""Quaternion and angle helpers shared by dynamics, control and the simulation (plain floats).

Quaternions are (qw, qx, qy, qz), rotating body (FRD) vectors into NED; Euler angles are ZYX
(roll, pitch, yaw) in radians.
"""

from __future__ import annotations

import math
from math import acos, asin, atan2


def wrap_pi(angle: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def quat_yaw(qw: float, qx: float, qy: float, qz: float) -> float:
    """Heading of a body → NED quaternion, rad."""
    return atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quat_to_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw), ZYX, rad."""
    roll = atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = 2.0 * (qw * qy - qz * qx)
    pitch = asin(min(1.0, max(-1.0, sp)))
    return roll, pitch, quat_yaw(qw, qx, qy, qz)


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body → NED quaternion from ZYX Euler angles (rad)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_tilt(qx: float, qy: float) -> float:
    """Tilt angle (body z vs world down) of a unit quaternion, rad."""
    c = 1.0 - 2.0 * (qx * qx + qy * qy)
    return acos(min(1.0, max(-1.0, c)))
