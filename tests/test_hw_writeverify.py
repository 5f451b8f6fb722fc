"""Stuck-aware write-verify: the nearest representable code, exhaustively over one byte's
stuck patterns, and the write/read-back loop on a faulty die."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from berry_edge.hw.chip import Chip
from berry_edge.hw.quant import QTensor
from berry_edge.hw.sram import SRAM
from berry_edge.hw.writeverify import (
    MAX_ROUNDS,
    nearest_codes,
    nearest_codes_reference,
    steer_masters,
    write_verify,
)

CODES = np.arange(-128, 128, dtype=np.int64)


def _brute_force(target: int, mask: int, value: int) -> int:
    allowed = [c for c in CODES.tolist() if (c & 0xFF) & mask == value & mask]
    return min(allowed, key=lambda c: (abs(c - target), abs(c), c > 0))


def test_nearest_code_exhaustive_over_one_bytes_stuck_patterns():
    """Every stuck mask (256) x every stuck value under it x a spread of targets."""
    targets = np.array([-128, -77, -9, -1, 0, 1, 5, 63, 64, 127], np.int8)
    rows = []
    for mask in range(256):
        bits = [b for b in range(8) if mask >> b & 1]
        for combo in itertools.product((0, 1), repeat=len(bits)):
            value = sum(v << b for v, b in zip(combo, bits, strict=True))
            rows.extend((int(t), mask, value) for t in targets)
    t, m, v = (np.array(col) for col in zip(*rows, strict=True))
    got = nearest_codes(t.astype(np.int8), m.astype(np.uint8), v.astype(np.uint8))
    np.testing.assert_array_equal(got, nearest_codes_reference(t.astype(np.int8),
                                                               m.astype(np.uint8),
                                                               v.astype(np.uint8)))
    sample = np.random.default_rng(0).choice(len(rows), 3000, replace=False)
    for i in sample:
        assert got[i] == _brute_force(*rows[i]), rows[i]
    assert np.all((got.view(np.uint8) & m) == v), "every code respects its stuck bits"


def test_the_example_of_the_design_note():
    """+5 with bit 6 stuck at 1: the nearest holdable code is -1 (0xFF), not +69."""
    assert nearest_codes(np.array([5], np.int8), np.array([0x40], np.uint8),
                         np.array([0x40], np.uint8))[0] == -1


def test_fault_free_changes_nothing():
    sram = SRAM(1000)
    codes = np.random.default_rng(1).integers(-128, 128, 1000).astype(np.int8)
    held, stats = write_verify(sram, 0, codes)
    np.testing.assert_array_equal(held, codes)
    assert stats.rounds == 1 and stats.extra_writes == 0 and stats.extra_reads == 1000


@pytest.mark.parametrize("chip_name, vdd", [("chip1", 0.66), ("chip2", 0.62)])
def test_on_a_faulty_die_it_stores_the_nearest_code_the_cells_hold(chip_name, vdd):
    chip = Chip.load(chip_name)
    n = 20_000
    codes = np.clip(np.random.default_rng(2).normal(0, 20, n), -128, 127).astype(np.int8)
    sram = SRAM(n, chip, vdd=vdd, die=3)
    held, stats = write_verify(sram, 0, codes)
    np.testing.assert_array_equal(held, sram.read(0, n).view(np.int8))
    mask, stuck = sram.faulty_mask(0, n), sram.stuck_values(0, n)
    # the oracle knows every stuck bit: write-verify can do no better than it, and on each
    # byte it matches it whenever the stuck bits it could not see agree with its code
    oracle = nearest_codes(codes, mask, stuck)
    err, best = np.abs(held.astype(int) - codes), np.abs(oracle.astype(int) - codes)
    assert np.all(err >= best)
    assert np.mean(err == best) > 0.99
    plain = SRAM(n, chip, vdd=vdd, die=3)
    plain.write(0, codes)
    raw_err = np.abs(plain.read(0, n).view(np.int8).astype(int) - codes)
    assert err.sum() < 0.5 * raw_err.sum(), "write-verify must beat a plain write"
    assert 1 < stats.rounds <= MAX_ROUNDS and stats.stuck_bits_found > 0
    assert stats.extra_reads == n + stats.extra_writes


def test_write_verify_refuses_an_ecc_sram():
    with pytest.raises(ValueError):
        write_verify(SRAM(16, ecc="secded72"), 0, np.zeros(16, np.int8))


@pytest.mark.parametrize("rate", [1.0, 0.25])
def test_steering_moves_only_the_masters_the_cells_could_not_store(rate):
    w = np.array([0.10, -0.20, 0.05, 0.30], np.float32)
    intended = QTensor(np.array([10, -20, 5, 30], np.int8), 0.01)
    held = np.array([10, -24, 5, -1], np.int8)  # bytes 1 and 3 hold other codes
    before = w.copy()
    assert steer_masters(w, intended, held, rate) == 2
    np.testing.assert_array_equal(w[[0, 2]], before[[0, 2]])
    np.testing.assert_allclose(w[[1, 3]], before[[1, 3]] + rate * (
        np.array([-0.24, -0.01], np.float32) - before[[1, 3]]), rtol=1e-6)


def test_a_steered_learner_loads_masters_equal_to_what_the_die_holds():
    from berry_edge.accelerator import Accelerator
    from berry_edge.errors import BerryError
    from berry_edge.hw.protection import Protection
    from berry_edge.nn.network import Network
    from berry_edge.nn.policies import ARCHITECTURES

    net = Network(ARCHITECTURES["c3f2"](), seed=2)
    original = Network(ARCHITECTURES["c3f2"](), seed=2)  # load takes `net` as the masters
    acc = Accelerator(Chip.load("chip2"), 0.66, die=1, steer_masters=1.0,
                      protection=Protection(write_verify=True))
    acc.load(net)
    moved = 0
    for i, layer in enumerate(acc.nets["q"].layers):
        if "W" not in layer.params:
            continue
        w, scale = layer.params["W"], acc.scales["q"][i]
        held = acc.read_weights("q", i)
        changed = w != original.layers[i].params["W"]
        moved += int(changed.sum())
        # a steered master is the value its cells hold; the others are untouched
        np.testing.assert_array_equal(w[changed],
                                      held[changed].astype(np.float32) * np.float32(scale))
    assert moved > 0
    with pytest.raises(BerryError, match="write-verify"):
        Accelerator(Chip.load("chip2"), 0.66, steer_masters=0.5)
    with pytest.raises(BerryError, match=r"\[0, 1\]"):
        Accelerator(Chip.load("chip2"), 0.66, steer_masters=2.0,
                    protection=Protection(write_verify=True))
