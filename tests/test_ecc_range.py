"""ECC's range on the chips: measured word failures against the binomial prediction."""

from __future__ import annotations

import math

import pytest

from berry_edge.experiments.ecc_range import binomial_uncorrectable, ecc_range
from berry_edge.hw.chip import Chip


def test_binomial_prediction():
    assert binomial_uncorrectable(0.0) == 0.0
    q = 0.01
    assert binomial_uncorrectable(q) == pytest.approx(
        sum(math.comb(72, k) * q**k * (1 - q) ** (72 - k) for k in range(2, 73)))


def test_random_pattern_chip_follows_the_binomial_within_its_spread():
    """chip 1's faults are independent cell by cell: the measured fraction of uncorrectable
    words sits within 4 standard errors of the prediction."""
    chip = Chip.load("chip1")
    (row,) = ecc_range(chip, [0.73], dies=2, words=20_000)
    n = 2 * 20_000
    expected = row["predicted_uncorrectable"]
    assert 0.005 < expected < 0.05
    assert abs(row["measured_uncorrectable"] - expected) < 4 * math.sqrt(expected / n)
    assert row["byte_errors_ecc"] < 0.3 * row["byte_errors_plain"]
    assert row["corrected_words"] > row["measured_uncorrectable"]
