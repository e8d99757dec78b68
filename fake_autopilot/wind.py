"""Wind: constant mean wind plus first-order Gauss-Markov gusts.

Each axis carries an independent gust state ``g`` with the exact discretisation
of ``dg/dt = −g/τ + noise``::

    g[k+1] = g[k]·e^(−dt/τ) + σ·sqrt(1 − e^(−2·dt/τ))·N(0, 1)

so the stationary standard deviation is ``σ`` and the correlation time ``τ``
whatever ``dt`` is.  The vertical gust is scaled by ``vertical_gust_ratio``
(vertical turbulence near the ground is weaker than horizontal).

All randomness comes from the ``noise.Gaussian`` passed in (on the project's single
seeded generator); with ``gust_std_m_s == 0`` no random numbers are drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .noise import Gaussian


@dataclass(slots=True)
class WindConfig:
    """Mean wind (NED, m/s, the direction the air moves *to*) and gust statistics."""

    north_m_s: float = 0.0
    east_m_s: float = 0.0
    down_m_s: float = 0.0
    gust_std_m_s: float = 0.0
    """Stationary standard deviation of the horizontal gusts, per axis."""
    gust_tau_s: float = 2.0
    """Gust correlation time."""
    vertical_gust_ratio: float = 0.5
    """Vertical gust σ as a fraction of the horizontal one."""

    @classmethod
    def from_speed_direction(
        cls, speed_m_s: float, from_deg: float, gust_std_m_s: float = 0.0, gust_tau_s: float = 2.0
    ) -> WindConfig:
        """Meteorological convention: wind *from* ``from_deg`` (0 = from north)."""
        to = math.radians(from_deg + 180.0)
        return cls(
            speed_m_s * math.cos(to),
            speed_m_s * math.sin(to),
            0.0,
            gust_std_m_s,
            gust_tau_s,
        )


class WindModel:
    """Stateful wind generator; call :meth:`step` once per physics step."""

    __slots__ = ("_a", "_b", "_dt", "_tau", "config", "gd", "ge", "gn", "noise")

    def __init__(self, config: WindConfig, noise: Gaussian) -> None:
        self.config = config
        self.noise = noise
        self.gn = 0.0
        self.ge = 0.0
        self.gd = 0.0
        self._dt = -1.0
        self._tau = -1.0
        self._a = 0.0
        self._b = 0.0

    def reset(self) -> None:
        """Zero the gust states."""
        self.gn = self.ge = self.gd = 0.0

    @property
    def current(self) -> tuple[float, float, float]:
        """Wind velocity (NED) from the last step without advancing."""
        c = self.config
        return (c.north_m_s + self.gn, c.east_m_s + self.ge, c.down_m_s + self.gd)

    def step(self, dt: float) -> tuple[float, float, float]:
        """Advance the gusts by ``dt`` and return the wind velocity (wn, we, wd), m/s."""
        c = self.config
        sigma = c.gust_std_m_s
        tau = c.gust_tau_s
        if sigma > 0.0 and tau > 0.0:
            if dt != self._dt or tau != self._tau:
                a = math.exp(-dt / tau)
                self._a = a
                self._b = math.sqrt(max(0.0, 1.0 - a * a))
                self._dt = dt
                self._tau = tau
            a = self._a
            bs = self._b * sigma
            noise = self.noise
            self.gn = self.gn * a + bs * noise.standard_normal()
            self.ge = self.ge * a + bs * noise.standard_normal()
            self.gd = self.gd * a + bs * c.vertical_gust_ratio * noise.standard_normal()
        return (c.north_m_s + self.gn, c.east_m_s + self.ge, c.down_m_s + self.gd)
