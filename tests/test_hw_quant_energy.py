"""Quantization round trip and the processing-energy model against the paper."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from berry_edge.hw import energy
from berry_edge.hw.chip import Chip
from berry_edge.hw.quant import dequantize, quantize
from berry_edge.reference import SWEEP_VOLTS, paper_table


@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, st.integers(1, 300),
              elements=st.floats(-10, 10, width=32, allow_subnormal=False)))
def test_round_trip_error_at_most_half_a_step(w):
    q = quantize(w)
    assert q.codes.dtype == np.int8
    assert np.all(np.abs(q.codes.astype(int)) <= 127)
    assert np.max(np.abs(q.dequantize() - w)) <= q.scale / 2 * (1 + 1e-5)


def test_clipping_saturates_and_sets_the_scale():
    w = np.array([-3.0, -0.05, 0.0, 0.05, 0.1, 2.0], dtype=np.float32)
    q = quantize(w, clip=0.1)
    assert q.scale == pytest.approx(0.1 / 127)
    assert q.codes.tolist() == [-127, -64, 0, 64, 127, 127]
    assert quantize(np.zeros(4, np.float32)).scale == 1.0


def test_every_code_dequantizes_including_minus_128():
    codes = np.arange(-128, 128, dtype=np.int16).astype(np.int8)
    w = dequantize(codes, 0.5)
    assert w.dtype == np.float32 and w[0] == -64.0 and w[-1] == 63.5


def test_savings_match_the_paper_column():
    rows = [r for r in paper_table("voltage_sweep") if r["vdd_rel"] != "nominal_1V"]
    chip = Chip.load("chip1")
    # The paper's column is (1 V / V)^2 cut (not rounded) to two decimals: 10 of its 13 rows
    # match exactly that way and the other three are off by 0.01.
    cut = [math.floor(chip.energy_savings(v / 0.70) * 100 + 1e-9) / 100 for v in SWEEP_VOLTS]
    errors = [abs(c - float(r["processing_energy_savings_x"])) for c, r in zip(cut, rows,
                                                                               strict=True)]
    assert max(errors) <= 0.01 + 1e-9
    assert sum(e < 1e-9 for e in errors) >= 10


def test_side_checks_of_the_paper():
    assert energy.energy_scale(0.9) / energy.energy_scale(0.55) == pytest.approx(2.67, abs=0.01)
    chip = Chip.load("chip1")
    assert chip.energy_savings(1.0) == pytest.approx(2.04, abs=0.01)
    assert chip.energy_savings(0.77) / chip.energy_savings(1.0) == pytest.approx(1.68, abs=0.01)
    assert chip.energy_savings(chip.nominal_rel) == pytest.approx(1.0)


def test_leakage_and_frequency():
    assert energy.energy_savings(0.5, leakage_fraction=0.3) < energy.energy_savings(0.5)
    assert energy.energy_savings(1.0, leakage_fraction=0.3) == pytest.approx(1.0)
    f = [energy.frequency_hz(v) for v in (0.45, 0.6, 0.8, 1.0)]
    assert all(a < b for a, b in itertools.pairwise(f))
    assert f[-1] == energy.NOMINAL_FREQUENCY_HZ
