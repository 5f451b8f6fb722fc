"""berry_edge.stats against known answers: published tables, values worked by hand, and the
same quantity reached by another route."""

from __future__ import annotations

import math

import numpy as np
import pytest

from berry_edge.stats import (
    BOOTSTRAP_SEED,
    RESAMPLES,
    Resampler,
    mean_interval,
    normal_half_width,
    one_sided_z,
    paired_difference,
    percentile_interval,
    rate_exceeds,
    two_proportion_z,
    two_sided_z,
    wilson,
)


def test_normal_quantiles_are_the_tabulated_ones():
    """The standard normal table: z_0.975 = 1.959964, z_0.95 = 1.644854, z_0.90 = 1.281552,
    z_0.99 = 2.326348."""
    assert two_sided_z(0.95) == pytest.approx(1.959964, abs=1e-6)
    assert two_sided_z(0.90) == pytest.approx(1.644854, abs=1e-6)
    assert one_sided_z(0.95) == pytest.approx(1.644854, abs=1e-6)
    assert one_sided_z(0.90) == pytest.approx(1.281552, abs=1e-6)
    assert one_sided_z(0.99) == pytest.approx(2.326348, abs=1e-6)
    for bad in (0.0, 1.0, 95):
        with pytest.raises(ValueError, match="confidence"):
            two_sided_z(bad)


@pytest.mark.parametrize(("successes", "n", "low", "high"), [
    (81, 263, 0.2553, 0.3662),  # Newcombe (1998), Stat Med 17:857, Table II, the score method
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0, 0.1611),
    (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0),
    (45, 50, 0.7864, 0.9565),   # textbook
    (191, 200, 0.9167, 0.9761),  # Wald would give 0.926-0.984
])
def test_wilson_matches_published_intervals(successes, n, low, high):
    assert wilson(successes, n) == pytest.approx((low, high), abs=1e-4)


def test_wilson_keeps_a_width_where_wald_collapses():
    """2 of 2 at 95 %: Wald's interval is 1 +- 0; Wilson's is [0.3424, 1] (by hand: centre
    (1 + z^2/4) / (1 + z^2/2) = 0.6712 less half-width (z^2/4) / (1 + z^2/2) = 0.3288, i.e.
    1 / (1 + z^2/2))."""
    low, high = wilson(2, 2)
    assert low == pytest.approx(1 / (1 + two_sided_z() ** 2 / 2), abs=1e-12)
    assert (round(low, 4), high) == (0.3424, 1.0)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    assert wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson(3, 2)


@pytest.mark.parametrize(("successes", "n", "confidence"),
                         [(7, 40, 0.95), (33, 40, 0.9), (1, 3, 0.99), (150, 200, 0.95)])
def test_wilson_ends_are_where_the_score_test_reaches_z(successes, n, confidence):
    """Another route: the rates p at which |successes / n - p| / sqrt(p (1 - p) / n) equals z,
    found by bisection on each side of the observed rate."""
    z, observed = two_sided_z(confidence), successes / n

    def score(p: float) -> float:
        return abs(observed - p) / math.sqrt(p * (1 - p) / n) - z

    def root(lo: float, hi: float) -> float:  # score(lo) and score(hi) of opposite signs
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if (score(mid) > 0) == (score(lo) > 0) else (lo, mid)
        return 0.5 * (lo + hi)

    assert wilson(successes, n, confidence) == pytest.approx(
        (root(1e-15, observed), root(observed, 1 - 1e-15)), abs=1e-12)


def test_normal_half_width_and_the_mean_by_hand():
    """A mean of 100 draws of variance 0.25: z x 0.05. The sample 1..5: mean 3, s^2 = 2.5,
    half-width z sqrt(2.5 / 5) = 1.38590."""
    assert normal_half_width(0.25, 100) == pytest.approx(0.05 * 1.959964, rel=1e-6)
    est = mean_interval([1, 2, 3, 4, 5])
    assert (est.mean, est.sd ** 2) == pytest.approx((3.0, 2.5))
    assert est.half_width == pytest.approx(1.959964 * math.sqrt(0.5), rel=1e-6)
    assert (est.low, est.high) == pytest.approx((3 - 1.385904, 3 + 1.385904), abs=1e-6)
    assert mean_interval([4.0]) == (4.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        mean_interval([])


def test_paired_difference_is_the_interval_of_the_differences():
    """a = 1 1 0 1, b = 0 1 0 0: differences 1 0 0 1, mean 0.5, s^2 = 1/3, half-width
    z sqrt(1/12) = 0.56579; unpaired (two independent rates 0.75 and 0.25) it would be
    z sqrt(2 x 0.75 x 0.25 / 4) = 0.60012."""
    est = paired_difference([1, 1, 0, 1], [0, 1, 0, 0])
    assert est.mean == 0.5 and est.sd == pytest.approx(math.sqrt(1 / 3))
    assert est.half_width == pytest.approx(0.565793, abs=1e-6)
    assert paired_difference([1, 0, 1], [1, 0, 1]).half_width == 0.0
    with pytest.raises(ValueError, match="shape"):
        paired_difference([1, 0], [1])


def test_the_percentile_interval_is_the_inverted_cdf_by_hand():
    """30 values 0..29 (shuffled): a 2.5 % tail holds 0.75 of a value, so the 95 % interval
    is the extremes (0, 29); a 5 % tail holds 1.5, so the 90 % interval is (1, 28). Values
    that are not finite are left out; none finite gives NaN ends."""
    values = np.random.default_rng(0).permutation(30).astype(float)
    assert percentile_interval(values) == (0.0, 29.0)
    assert percentile_interval(values, 0.90) == (1.0, 28.0)
    assert percentile_interval(np.append(values, [np.nan, np.inf])) == (0.0, 29.0)
    assert all(math.isnan(v) for v in percentile_interval(np.array([np.nan, -np.inf])))


def test_the_bootstrap_interval_is_the_central_95_percent():
    """Resampler.estimate's interval is the 2.5 and 97.5 % percentiles of the resampled
    values: here the first unit drawn by each resample, uniform on 0..999, so about 25 and
    975 (a 90 % interval would give about 50 and 950)."""
    point, low, high = Resampler(1000).estimate(lambda idx: idx[:, 0].astype(float))
    assert point == 0.0
    assert 10 < low < 40 and 960 < high < 990


def test_the_bootstrap_is_seeded_and_pairs_every_statistic():
    """The index sets are numpy's default generator at BOOTSTRAP_SEED (so `reproduce`'s
    intervals stay bit for bit), the same for every statistic of a resampler."""
    res = Resampler(7)
    expected = np.random.default_rng(BOOTSTRAP_SEED).integers(0, 7, (RESAMPLES, 7))
    np.testing.assert_array_equal(res.boot, expected)
    np.testing.assert_array_equal(res.point, np.arange(7)[None])
    assert not np.array_equal(Resampler(7, seed=1).boot, expected)
    data = np.arange(7.0)
    mean, low, high = res.estimate(lambda idx: data[idx].mean(axis=1))
    assert mean == 3.0 and low < 3.0 < high
    assert (low, high) == percentile_interval(data[res.boot].mean(axis=1))


def test_two_proportion_z_by_hand():
    """17/25 against 12/25: pooled 29/50 = 0.58, se = sqrt(0.58 x 0.42 x 2/25) = 0.139599,
    z = 0.2 / se = 1.43267 (unpooled it would be 1.46303)."""
    assert two_proportion_z(17, 25, 12, 25) == pytest.approx(1.43267, abs=1e-5)
    assert two_proportion_z(12, 25, 17, 25) == pytest.approx(-1.43267, abs=1e-5)
    pooled = 28 / 40
    assert two_proportion_z(18, 20, 10, 20) == pytest.approx(
        (0.9 - 0.5) / math.sqrt(pooled * (1 - pooled) * (2 / 20)))
    assert two_proportion_z(20, 20, 20, 20) == 0.0 and two_proportion_z(0, 0, 10, 20) == 0.0


def test_rate_exceeds_is_one_sided():
    """z = 1.43 is above the one-sided 90 % quantile (1.28) and below the one-sided 95 % one
    (1.64), which is also the two-sided 90 % quantile: a two-sided test at 0.9 would not
    reject."""
    assert rate_exceeds(17, 25, 12, 25, 0.90)
    assert not rate_exceeds(17, 25, 12, 25, 0.95)
    assert not rate_exceeds(12, 25, 17, 25, 0.90)
    assert not rate_exceeds(25, 25, 25, 25, 0.5)
