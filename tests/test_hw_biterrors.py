"""Random bit errors (BErr_p): rate, independence of calls, nesting across p, the twin."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.hw.biterrors import (
    FreshBitErrors,
    PersistentBitErrors,
    Site,
    StuckAtBitErrors,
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


def test_fresh_pattern_per_pass_and_site_and_reproducible():
    data = np.zeros(100_000, np.int8)
    site = Site("q", "weights", 2, 5)
    berr = FreshBitErrors(0.01, seed=5, pass_key=0)
    first = berr(data, site)
    assert np.array_equal(berr(data, site), first), "one pass key, one pattern per site"
    assert np.array_equal(first, flip_random_bits_reference(data, 0.01, 5, berr.stream(site)))
    second = FreshBitErrors(0.01, seed=5, pass_key=1)(data, site)
    assert not np.array_equal(first, second), "a new pass key draws a fresh pattern"
    for other in (Site("target", "weights", 2, 5), Site("q", "weights", 1, 2)):
        assert not np.array_equal(berr(data, other), first)
    # activations: off by default, and one pattern per layer whatever the network
    batch = np.zeros((4, 25_000), np.int8)
    act = Site("q", "activations", 2, 5)
    assert np.array_equal(berr(batch, act), batch)
    both = FreshBitErrors(0.01, seed=5, pass_key=0, activations=True)
    assert np.array_equal(both(batch, act), both(batch, Site("target", "activations", 2, 5)))
    assert not np.array_equal(both(batch, act), batch)


def test_fresh_activation_mask_is_shared_by_the_batch_or_drawn_per_sample():
    """Shared (the default): every sample of a batch gets the same flips, a mask the size of
    one sample (as a persistent buffer's faults); per sample: each row its own flips."""
    rng = np.random.default_rng(3)
    batch = rng.integers(-128, 128, (6, 20_000)).astype(np.int8)
    site = Site("q", "activations", 1, 3)
    shared = FreshBitErrors(0.02, seed=8, pass_key=4, activations=True)(batch, site)
    flips = shared.view(np.uint8) ^ batch.view(np.uint8)
    assert flips.any() and all(np.array_equal(row, flips[0]) for row in flips)
    want = flip_random_bits_reference(np.zeros(20_000, np.uint8), 0.02, 8,
                                      FreshBitErrors(0.02, 8, 4).stream(site))
    np.testing.assert_array_equal(flips[0], want)
    fresh = FreshBitErrors(0.02, seed=8, pass_key=4, activations=True,
                           shared_activations=False)(batch, site)
    per_row = fresh.view(np.uint8) ^ batch.view(np.uint8)
    assert not np.array_equal(per_row[0], per_row[1])
    bits = np.unpackbits(per_row).mean()
    assert 0.017 < bits < 0.023, bits


def test_stuck_at_map_reads_the_stuck_value_of_faulty_cells():
    """p as a faulty-cell fraction: the faulty cells are PersistentBitErrors' flips at p,
    each stuck at 0 or 1; a bit reads wrong where the stuck value differs from the data,
    about p / 2 of random bits, and the same way at every read."""
    rng = np.random.default_rng(5)
    codes = rng.integers(-128, 128, 400_000).astype(np.int8)
    site = Site("q", "weights", 0, 0)
    stuck_map = StuckAtBitErrors(0.02, seed=11, map_index=3)
    read = stuck_map(codes, site)
    np.testing.assert_array_equal(read, stuck_map(codes.copy(), site))
    faulty = PersistentBitErrors(0.02, seed=11, map_index=3).mask("weights", 0, codes.size)
    wrong = read.view(np.uint8) ^ codes.view(np.uint8)
    assert not np.any(wrong & ~faulty), "only faulty cells read wrong"
    stuck = stuck_map.stuck("weights", 0, codes.size)
    np.testing.assert_array_equal(read.view(np.uint8) & faulty, stuck & faulty)
    rate = np.unpackbits(wrong).mean()
    assert 0.0095 < rate < 0.0105, rate
    ones = np.full((2, 1000), -1, np.int8)  # all ones: only stuck-at-0 cells read wrong
    act = StuckAtBitErrors(1.0, seed=11, map_index=3)(ones, Site("q", "activations", 1, 2))
    assert np.array_equal(act[0], act[1]) and 0.45 < np.unpackbits(
        act.view(np.uint8) ^ 0xFF).mean() < 0.55


def test_fresh_weight_pattern_of_a_repeated_read_is_kept():
    """The second read of the same read-only weight codes gets the first read's flipped
    codes back; other codes (even equal ones), writeable codes and other sites are flipped
    afresh, with the same pattern."""
    codes = np.random.default_rng(1).integers(-127, 128, 50_000).astype(np.int8)
    codes.flags.writeable = False
    site = Site("q", "weights", 1, 3)
    berr = FreshBitErrors(0.02, seed=4, pass_key=9)
    first = berr(codes, site)
    assert berr(codes, site) is first and not first.flags.writeable
    want = flip_random_bits_reference(codes, 0.02, 4, berr.stream(site))
    np.testing.assert_array_equal(first, want)
    writeable = codes.copy()
    again = berr(writeable, site)
    assert again is not first
    np.testing.assert_array_equal(again, want)
    assert berr(codes, Site("target", "weights", 1, 3)) is not first


def test_zero_rate_changes_nothing_and_bad_rates_raise():
    data = np.arange(256, dtype=np.uint8)
    assert np.array_equal(flip_random_bits(data, 0.0, seed=1), data)
    assert np.array_equal(flip_random_bits(data, 1.0, seed=1), ~data)
    for p in (-0.1, 1.5):
        with pytest.raises(ValueError):
            flip_random_bits(data, p, seed=1)
