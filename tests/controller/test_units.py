"""One place for unit conversions: the factors give the very doubles math.radians/degrees give."""

import math
import random

import numpy as np

from controller.units import DEG_PER_RAD, RAD_PER_DEG


def test_the_factors_are_bit_identical_to_math_and_numpy():
    rng = random.Random(7)
    xs = [rng.uniform(-720.0, 720.0) for _ in range(10_000)] + [0.0, -0.0, 90.0, 1e-300, 1e300]
    assert all(x * RAD_PER_DEG == math.radians(x) for x in xs)
    assert all(x * DEG_PER_RAD == math.degrees(x) for x in xs)
    a = np.array(xs)
    assert np.array_equal(a * RAD_PER_DEG, np.radians(a))
    assert np.array_equal(a * DEG_PER_RAD, np.degrees(a))
