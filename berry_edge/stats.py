"""Every interval and test the project reports, in one place.

- `wilson`: the interval of a success rate over independent missions (the Wilson score
  interval). It stays inside [0, 1] and keeps a width at 0 or n successes, where the
  normal-approximation (Wald) interval collapses to a point: 2 successes of 2 are
  [0.34, 1] at 95 %, not 1 +- 0.
- `normal_half_width`, `mean_interval`, `paired_difference`: the normal approximation of a
  mean (and of the mean of per-mission differences of two policies flown on the same
  missions). It needs enough draws for the mean to be near normal; the quantile is the
  normal's, not Student's t, so over a handful of draws (e.g. a few dies) the interval is
  somewhat too narrow. Use `wilson` for a proportion's own interval.
- `Resampler`, `percentile_interval`: the seeded percentile bootstrap over units (fault maps,
  dies), for statistics with no closed-form interval and for samples whose draws are not
  independent (the missions of one fault map share its faults).
- `two_proportion_z`, `rate_exceeds`: the one-sided pooled two-proportion z-test with which
  the on-device guard judges a window of missions against another.

Quantiles are the standard normal's (`statistics.NormalDist`), so a confidence is stated as
a probability, never as a rounded z. Every function is pure: the same inputs give the same
bits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

CONFIDENCE = 0.95
"""The confidence of every interval the project reports unless a caller says otherwise."""
RESAMPLES = 1000
"""Bootstrap resamples of `Resampler`."""
BOOTSTRAP_SEED = 2023
"""The root seed of `Resampler`: the same units give the same index sets, hence the same
intervals, bit for bit."""

_NORMAL = NormalDist()


def _check_confidence(confidence: float) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def two_sided_z(confidence: float = CONFIDENCE) -> float:
    """The z with P(|Z| <= z) = `confidence` for a standard normal Z (0.95 -> 1.959964): the
    multiplier of a two-sided interval's half-width."""
    _check_confidence(confidence)
    return _NORMAL.inv_cdf(0.5 + confidence / 2)


def one_sided_z(confidence: float) -> float:
    """The z with P(Z <= z) = `confidence` (0.95 -> 1.644854): the critical value of a
    one-sided test at that confidence."""
    _check_confidence(confidence)
    return _NORMAL.inv_cdf(confidence)


def wilson(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """(low, high): the Wilson score interval of a binomial proportion, `successes` of `n`
    independent trials; (0, 1) for no trial. It is the set of rates p whose score statistic
    |successes / n - p| / sqrt(p (1 - p) / n) is at most `two_sided_z(confidence)`, so it
    holds 0 when nothing succeeded and 1 when everything did, and has a width at both."""
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    z = two_sided_z(confidence)
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def normal_half_width(variance: float, n: int, confidence: float = CONFIDENCE) -> float:
    """The half-width z sqrt(variance / n) of the normal-approximation interval of the mean
    of `n` independent draws of that variance (of a sum of independent means: the sum of
    their variances). For a symmetric error that combines with others in quadrature, such as
    the paper's binomial sampling error; a success rate's own interval is `wilson`."""
    if n < 1 or variance < 0:
        raise ValueError(f"need n >= 1 and variance >= 0, got {n} and {variance}")
    return two_sided_z(confidence) * math.sqrt(variance / n)


class MeanEstimate(NamedTuple):
    """A mean with its sample standard deviation (n - 1 in the denominator; 0 for one value)
    and the half-width of its normal-approximation interval."""

    mean: float
    sd: float
    half_width: float

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def mean_interval(values: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE
                  ) -> MeanEstimate:
    """The mean of `values` (independent draws) with the normal approximation's interval,
    z s / sqrt(n), s the sample standard deviation; a single value has half-width 0."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"need a non-empty 1-d sample, got shape {x.shape}")
    sd = float(np.std(x, ddof=1)) if x.size > 1 else 0.0
    return MeanEstimate(float(np.mean(x)), sd, normal_half_width(sd * sd, x.size, confidence))


def paired_difference(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray,
                      confidence: float = CONFIDENCE) -> MeanEstimate:
    """The mean of a - b over paired draws (two policies on the same missions, draw i of
    both from mission i) with the normal approximation's interval of that mean: pairing
    removes what the missions share, so the interval is that of the differences, not of two
    independent rates. With no discordant pair the differences are all equal and the
    half-width is 0."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in shape: {x.shape} and {y.shape}")
    return mean_interval(x - y, confidence)


def percentile_interval(values: np.ndarray, confidence: float = CONFIDENCE
                        ) -> tuple[float, float]:
    """(low, high): the central `confidence` percentile interval of the finite bootstrap
    `values` (the inverted-CDF quantiles: each end is one of the values); NaN ends when no
    value is finite (e.g. a statistic undefined on every resample)."""
    _check_confidence(confidence)
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if not finite.size:
        return math.nan, math.nan
    tail = (1 - confidence) / 2
    low, high = np.quantile(finite, [tail, 1 - tail], method="inverted_cdf")
    return float(low), float(high)


Estimator = Callable[[np.ndarray], np.ndarray]
"""Index sets (B, units) -> one value per set (B,)."""


class Resampler:
    """A seeded percentile bootstrap over `units` (fault maps, dies): the point index set
    (every unit once, `point`, shape (1, units)) and `resamples` index sets drawn with
    replacement (`boot`, shape (resamples, units)). One resampler serves every statistic of
    a table, so statistics of cases flown on the same units are resampled together
    (paired)."""

    def __init__(self, units: int, resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED,
                 confidence: float = CONFIDENCE) -> None:
        _check_confidence(confidence)
        self.units, self.confidence = units, confidence
        self.point = np.arange(units)[None]
        self.boot = np.random.default_rng(seed).integers(0, units, (resamples, units))

    def estimate(self, fn: Estimator) -> tuple[float, float, float]:
        """(point value, low, high): `fn` on the point set and its percentile interval over
        the resamples; NaN where undefined (e.g. no mission succeeded)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            point = float(fn(self.point)[0])
            values = fn(self.boot)
        return (point, *percentile_interval(values, self.confidence))


def two_proportion_z(successes_a: int, n_a: int, successes_b: int, n_b: int) -> float:
    """The pooled two-proportion z statistic of a's rate over b's: (p_a - p_b) / se with
    se = sqrt(p (1 - p) (1 / n_a + 1 / n_b)), p the pooled rate (the standard error under
    the null hypothesis of equal rates). 0 when either sample is empty or both are
    all-success or all-failure (no evidence either way)."""
    if not n_a or not n_b:
        return 0.0
    pooled = (successes_a + successes_b) / (n_a + n_b)
    se = math.sqrt(pooled * (1 - pooled) * (1 / n_a + 1 / n_b))
    return (successes_a / n_a - successes_b / n_b) / se if se > 0 else 0.0


def rate_exceeds(successes_a: int, n_a: int, successes_b: int, n_b: int,
                 confidence: float) -> bool:
    """The one-sided pooled two-proportion z-test: whether a's success rate is above b's at
    `confidence` (z above `one_sided_z(confidence)`). One-sided because the question is
    directional (is the new window better? is it worse?), each asked with its own
    confidence."""
    return two_proportion_z(successes_a, n_a, successes_b, n_b) > one_sided_z(confidence)
