"""The numba normal CDF and probit against the standard library, bit for bit."""

import math
from statistics import NormalDist

import numpy as np
import pytest

from berry_edge.hw.normal import norm_cdf, norm_cdf_reference, probit, probit_reference


def _probabilities() -> np.ndarray:
    rng = np.random.default_rng(7)
    # all three branches of AS241: the centre, the tails up to r = 5, and beyond
    return np.concatenate([rng.random(20_000), 10.0 ** -rng.uniform(0, 300, 5_000),
                           1 - 10.0 ** -rng.uniform(1, 16, 5_000),
                           [0.075, 0.925, 0.5, 1e-300, 2.0**-54, 1 - 2.0**-53]])


def test_probit_equals_the_standard_library_bit_for_bit():
    p = _probabilities()
    assert np.array_equal(probit(p), probit_reference(p))
    assert probit(p[:5].reshape(5, 1)).shape == (5, 1)
    assert float(probit(0.3)) == NormalDist().inv_cdf(0.3)


def test_norm_cdf_equals_math_erfc_bit_for_bit():
    x = np.random.default_rng(3).normal(0, 8, 20_000)
    assert np.array_equal(norm_cdf(x), norm_cdf_reference(x))
    assert float(norm_cdf(-1.5)) == 0.5 * math.erfc(1.5 / math.sqrt(2.0))


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, float("nan")])
def test_probit_rejects_what_is_not_a_probability(bad):
    with pytest.raises(ValueError):
        probit(np.array([0.5, bad]))
