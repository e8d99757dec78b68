"""Standard normal deviates for the sensor, estimator and wind models, compiled with the step.

``Gaussian(rng).standard_normal()`` is ``rng.gauss(0.0, 1.0)`` as CPython 3.11-3.13 computes it
(``Lib/random.py``): the Box-Muller transform, one pair of ``rng.random()`` draws for two
deviates, the second kept for the next call. The draws, the libm calls and the arithmetic come
in the same order, so the numbers are bit-identical to ``gauss``'s. The kept deviate is a
native attribute of the ``Gaussian`` (not ``rng.gauss_next``, a Python attribute lookup and
store each call), so every model that draws from one generator shares one ``Gaussian``.
Compiled (``fake_autopilot/native.py``), a deviate is a C call: ten of them a 250 Hz step.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

TWO_PI = 2.0 * math.pi


class Gaussian:
    """N(0, 1) deviates drawn from ``rng``: the sequence ``rng.gauss(0.0, 1.0)`` gives."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self._random: Callable[[], float] = rng.random
        self._next = 0.0
        self._has_next = False

    def standard_normal(self) -> float:
        """The next N(0, 1) deviate."""
        if self._has_next:
            self._has_next = False
            return 0.0 + self._next * 1.0  # gauss's mu + z * sigma: the same float
        x2pi = self._random() * TWO_PI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - self._random()))
        self._next = math.sin(x2pi) * g2rad
        self._has_next = True
        return 0.0 + math.cos(x2pi) * g2rad * 1.0
