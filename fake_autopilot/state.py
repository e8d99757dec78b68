"""The vehicle's 13-field rigid-body state, defined once.

The truth (``dynamics.RigidBodyState``, which adds rotor speeds and ground contact) and what the
controller sees (``control.Estimate``, built from the estimator) are both this state. The
estimator itself (``estimator.Estimator``) keeps only position and velocity among its own filter
states (biases, history, barometer error) and publishes an ``Estimate``; attitude and rates come
from the attitude estimate, so it is deliberately not a ``VehicleState``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class VehicleState:
    """NED position (m) and velocity (m/s), body→NED quaternion, FRD body rates (rad/s)."""

    pn: float = 0.0
    pe: float = 0.0
    pd: float = 0.0
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    p: float = 0.0
    q: float = 0.0
    r: float = 0.0

    def __init__(
        self,
        pn: float = 0.0,
        pe: float = 0.0,
        pd: float = 0.0,
        vn: float = 0.0,
        ve: float = 0.0,
        vd: float = 0.0,
        qw: float = 1.0,
        qx: float = 0.0,
        qy: float = 0.0,
        qz: float = 0.0,
        p: float = 0.0,
        q: float = 0.0,
        r: float = 0.0,
    ) -> None:
        # Written out, not the dataclass's: compiled (fake_autopilot/native.py), this is a C
        # constructor; the generated one is Python, called with the floats boxed in a tuple.
        self.pn, self.pe, self.pd = pn, pe, pd
        self.vn, self.ve, self.vd = vn, ve, vd
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.p, self.q, self.r = p, q, r
