"""fake_autopilot/noise.py: the compiled deviates are ``Random.gauss(0, 1)``'s, bit for bit."""

from __future__ import annotations

import math
import random

from fake_autopilot.noise import Gaussian


def test_the_same_floats_as_random_gauss_and_the_same_draws_after():
    ours, theirs = Gaussian(random.Random(2024)), random.Random(2024)
    a = [ours.standard_normal() for _ in range(1001)]  # odd: ends with a kept deviate
    b = [theirs.gauss(0.0, 1.0) for _ in range(1001)]
    assert [x.hex() for x in a] == [x.hex() for x in b]
    assert ours.rng.random() == theirs.random()  # the generators are in the same state
    assert ours.standard_normal() == theirs.gauss(0.0, 1.0)  # the kept deviate, both sides


def test_one_gaussian_shared_by_two_models_pairs_their_draws():
    """Two models drawing from one Gaussian in turn get gauss's sequence between them."""
    shared, theirs = Gaussian(random.Random(7)), random.Random(7)
    first, second = [], []
    for k in range(300):
        (first if k % 3 else second).append(shared.standard_normal())
    plain = [theirs.gauss(0.0, 1.0) for _ in range(300)]
    assert sorted(first + second) == sorted(plain)
    assert [x for k, x in enumerate(plain) if k % 3] == first


def test_standard_normal_statistics():
    g = Gaussian(random.Random(1))
    xs = [g.standard_normal() for _ in range(20000)]
    mean = math.fsum(xs) / len(xs)
    var = math.fsum((x - mean) ** 2 for x in xs) / (len(xs) - 1)
    assert abs(mean) < 0.03 and abs(var - 1.0) < 0.04
