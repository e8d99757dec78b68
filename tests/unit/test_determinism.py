"""Every random source draws from one seeded generator: same seed and inputs, same physics."""

from __future__ import annotations

import math
import random

from fake_autopilot.control import TrajectorySetpoint
from fake_autopilot.geodesy import GeoOrigin
from fake_autopilot.params import ParamTable
from fake_autopilot.simulation import Simulation

NAN = float("nan")


def _fly(seed: int) -> list[tuple[float, ...]]:
    params = ParamTable()
    params.set("SIM_GUST_STD", 1.0)
    params.set("SIM_GPS_NOISE", 0.5)
    sim = Simulation(GeoOrigin(10.25, 105.96, 0.0), params, random.Random(seed))
    out = []
    for i in range(250 * 6):
        target = (0.0, 0.0, -3.0) if i < 250 * 3 else (5.0, 2.0, -4.0)
        sim.step(TrajectorySetpoint(target, (NAN,) * 3, (NAN,) * 3, 0.3, NAN), True)
        if i % 25 == 0:
            s, e = sim.truth, sim.est
            out.append((s.pn, s.pe, s.pd, s.qw, s.qz, e.pn, e.pe, sim.wind_ned[0]))
    return out


def test_same_seed_same_trajectory():
    a, b = _fly(7), _fly(7)
    assert a == b  # bit-identical
    assert abs(a[-1][0] - 5.0) < 1.0, "the vehicle did not fly the setpoints"


def test_other_seed_other_trajectory():
    a, b = _fly(7), _fly(8)
    assert a != b
    assert max(math.hypot(x[0] - y[0], x[1] - y[1]) for x, y in zip(a, b, strict=True)) > 1e-3
