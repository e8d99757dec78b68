"""Float tests the compiled step calls as C functions (``fake_autopilot/native.py``), and the
fake's one test of an optional number.

mypyc compiles ``math.isnan`` and ``math.isinf`` to C but not ``math.isfinite``, which it calls
as a Python function with its argument boxed; the cascade asks it some 30 times a step.
"""

from __future__ import annotations

import math


def isfinite(x: float) -> bool:
    """``math.isfinite(x)``: neither infinite nor NaN."""
    return not (math.isinf(x) or math.isnan(x))


def finite(x: float | None) -> bool:
    """A number given and finite (``None``, NaN and infinities are not): an optional command
    or setpoint field."""
    return x is not None and isfinite(x)
