"""fake_autopilot/noise.py: the compiled deviates are ``Random.gauss(0, 1)``'s, bit for bit."""

from __future__ import annotations

import math
import random

from fake_autopilot.noise import standard_normal


def test_the_same_floats_as_random_gauss_and_the_same_draws_after():
    ours, theirs = random.Random(2024), random.Random(2024)
    a = [standard_normal(ours) for _ in range(1001)]  # odd: ends with a cached deviate
    b = [theirs.gauss(0.0, 1.0) for _ in range(1001)]
    assert [x.hex() for x in a] == [x.hex() for x in b]
    assert ours.random() == theirs.random()  # the generators are in the same state


def test_the_cached_second_deviate_is_shared_with_random_gauss():
    """Mixed calls pair up as gauss's own do: the cache is ``rng.gauss_next``."""
    ours, theirs = random.Random(7), random.Random(7)
    mixed = [standard_normal(ours) if k % 3 else ours.gauss(0.0, 1.0) for k in range(300)]
    plain = [theirs.gauss(0.0, 1.0) for _ in range(300)]
    assert mixed == plain
    ours.seed(7)  # a re-seed drops the cache, as for gauss
    theirs.seed(7)
    assert standard_normal(ours) == theirs.gauss(0.0, 1.0)


def test_standard_normal_statistics():
    rng = random.Random(1)
    xs = [standard_normal(rng) for _ in range(20000)]
    mean = math.fsum(xs) / len(xs)
    var = math.fsum((x - mean) ** 2 for x in xs) / (len(xs) - 1)
    assert abs(mean) < 0.03 and abs(var - 1.0) < 0.04
