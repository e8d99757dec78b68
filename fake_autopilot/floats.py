"""Float tests the compiled step calls as C functions (``fake_autopilot/native.py``).

mypyc compiles ``math.isnan`` and ``math.isinf`` to C but not ``math.isfinite``, which it calls
as a Python function with its argument boxed; the cascade asks it some 30 times a step.
"""

from __future__ import annotations

import math


def isfinite(x: float) -> bool:
    """``math.isfinite(x)``: neither infinite nor NaN."""
    return not (math.isinf(x) or math.isnan(x))
