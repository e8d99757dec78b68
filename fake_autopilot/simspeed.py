"""Sim speed and seed: one spec for the fake autopilot, its launcher, the harness CLI, the soak
and the pytest plugin.

Sim speed is the ratio of sim time to wall time. ``MAX`` (``math.inf``, spelled ``max`` on every
command line) means "as fast as the two processes can compute": only a lockstep flight (the
harness grants time) can run at it. A finite value is an upper bound in lockstep and the pace
itself when free-running.
"""

from __future__ import annotations

import math

MAX = math.inf
RANGE = (0.05, 200.0)  # finite speeds accepted (sim s per wall s)
HARNESS_DEFAULT = MAX  # the harness flies the bundled fake in lockstep, as fast as it computes
STANDALONE_DEFAULT = 1.0  # a fake autopilot started by hand: real time, for any MAVLink client
SEED_LIMIT = 2**63  # seeds are integers in [0, SEED_LIMIT)


def parse_speed(text: str) -> float:
    """``"max"`` or a number in ``RANGE``; raises ``ValueError`` with a message naming it."""
    if text.strip().lower() == "max":
        return MAX
    try:
        v = float(text.strip())
    except ValueError:
        raise ValueError(f"sim speed is not a number or 'max': {text!r}") from None
    lo, hi = RANGE
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"sim speed must be in [{lo:g}, {hi:g}] or 'max', got {text.strip()}")
    return v


def format_speed(v: float) -> str | float:
    """A speed as records and command lines spell it: ``"max"`` or the number."""
    return "max" if v == MAX else float(v)


def parse_seed(text: str) -> int:
    """An integer in [0, SEED_LIMIT); raises ``ValueError`` naming the problem."""
    try:
        v = int(str(text).strip())
    except ValueError:
        raise ValueError(f"seed must be an integer, got {text!r}") from None
    if not 0 <= v < SEED_LIMIT:
        raise ValueError(f"seed must be in [0, 2^63), got {v}")
    return v
