"""Random bit errors (BErr_p): rate, independence of calls, nesting across p, the twin."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.hw.biterrors import (
    RandomBitErrors,
    flip_count,
    flip_random_bits,
    flip_random_bits_reference,
    random_bit_positions,
    random_bit_positions_reference,
)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 200_000), p=st.floats(0, 0.3), seed=st.integers(0, 2**32),
       stream=st.integers(0, 10**6))
def test_kernel_equals_numpy_twin(n, p, seed, stream):
    assert np.array_equal(random_bit_positions(n, p, seed, stream),
                          random_bit_positions_reference(n, p, seed, stream))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 100_000), p=st.floats(0, 0.2), q=st.floats(0, 0.2),
       seed=st.integers(0, 2**32))
def test_lower_rate_pattern_is_a_subset(n, p, q, seed):
    lo, hi = sorted((p, q))
    a, b = random_bit_positions(n, lo, seed), random_bit_positions(n, hi, seed)
    assert np.all(np.isin(a, b))
    assert a.size <= b.size


@pytest.mark.parametrize("p", [1e-4, 5e-3, 1e-2, 0.1])
def test_flip_rate_within_binomial_interval(p):
    data = np.random.default_rng(0).integers(-128, 128, 1_200_000).astype(np.int8)
    out = flip_random_bits(data, p, seed=3)
    n = data.size * 8
    flips = int(np.unpackbits((out ^ data).view(np.uint8)).sum())
    assert abs(flips - n * p) < 4 * np.sqrt(n * p * (1 - p))
    assert out.dtype == np.int8 and out.shape == data.shape


def test_count_is_binomial():
    counts = np.array([flip_count(2000, 0.01, seed=9, stream=s) for s in range(4000)])
    assert counts.mean() == pytest.approx(20, abs=0.35)
    assert counts.var() == pytest.approx(2000 * 0.01 * 0.99, rel=0.1)


def test_positions_are_distinct_sorted_and_spread():
    pos = random_bit_positions(1_000_000, 0.05, seed=1)
    assert np.all(np.diff(pos) > 0)
    hist = np.bincount(pos // 100_000, minlength=10)
    assert hist.min() > 0.9 * hist.mean()


def test_fresh_pattern_per_call_and_reproducible():
    data = np.zeros(100_000, np.uint8)
    berr = RandomBitErrors(0.01, seed=5)
    first, second = berr(data), berr(data)
    assert not np.array_equal(first, second)
    again = RandomBitErrors(0.01, seed=5)
    assert np.array_equal(again(data), first) and np.array_equal(again(data), second)
    assert np.array_equal(first, flip_random_bits_reference(data, 0.01, 5, 0))


def test_zero_rate_changes_nothing_and_bad_rates_raise():
    data = np.arange(256, dtype=np.uint8)
    assert np.array_equal(flip_random_bits(data, 0.0, seed=1), data)
    assert np.array_equal(flip_random_bits(data, 1.0, seed=1), ~data)
    for p in (-0.1, 1.5):
        with pytest.raises(ValueError):
            flip_random_bits(data, p, seed=1)
