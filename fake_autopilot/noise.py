"""Standard normal deviates for the sensor, estimator and wind models, compiled with the step.

``standard_normal(rng)`` is ``rng.gauss(0.0, 1.0)`` as CPython 3.11-3.13 computes it
(``Lib/random.py``): the Box-Muller transform, one pair of ``rng.random()`` draws for two
deviates, the second kept in ``rng.gauss_next`` for the next call. The draws, the libm calls
and the arithmetic come in the same order, so the numbers are bit-identical and the cached
deviate is shared with any ``rng.gauss`` call. Compiled (``fake_autopilot/native.py``), a
deviate is a C call instead of a Python frame: ten of them a 250 Hz step.
"""

from __future__ import annotations

import math
import random

TWO_PI = 2.0 * math.pi


def standard_normal(rng: random.Random) -> float:
    """One N(0, 1) deviate from ``rng``, exactly ``rng.gauss(0.0, 1.0)``."""
    z: float | None = getattr(rng, "gauss_next")  # noqa: B009 (not in typeshed's Random)
    setattr(rng, "gauss_next", None)  # noqa: B010
    if z is None:
        x2pi = rng.random() * TWO_PI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - rng.random()))
        z = math.cos(x2pi) * g2rad
        setattr(rng, "gauss_next", math.sin(x2pi) * g2rad)  # noqa: B010
    return 0.0 + z * 1.0  # gauss's mu + z * sigma: the same float, the sign of a zero too
