"""SECDED (72, 64) ECC: the kernels against the bit-by-bit reference on every single- and
double-error position, and the ECC SRAM's reads, writes and round trips on a faulty die."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.hw import ecc
from berry_edge.hw.chip import Chip
from berry_edge.hw.sram import SRAM

RNG = np.random.default_rng(11)
WORDS = np.concatenate([np.zeros(8, np.uint8), np.full(8, 0xFF, np.uint8),
                        RNG.integers(0, 256, 8 * 6, dtype=np.uint8)])


def _flip(stored: np.ndarray, *bits: int) -> np.ndarray:
    out = stored.copy()
    for b in bits:
        out[b // 8] ^= np.uint8(1 << (b % 8))
    return out


def test_encoder_matches_the_reference_and_decodes_clean():
    stored = ecc.encode(WORDS)
    assert stored.shape == (WORDS.size // 8, 9)
    np.testing.assert_array_equal(stored, ecc.encode_reference(WORDS))
    np.testing.assert_array_equal(stored[:, :8].reshape(-1), WORDS)  # systematic code
    data, status = ecc.decode(stored)
    np.testing.assert_array_equal(data, WORDS)
    assert np.all(status == ecc.CLEAN)


@pytest.mark.parametrize("w", range(WORDS.size // 8))
def test_every_single_error_is_corrected(w):
    word = WORDS[8 * w: 8 * w + 8]
    stored = ecc.encode(word)[0]
    corrupted = np.stack([_flip(stored, b) for b in range(72)])
    for decoder in (ecc.decode, ecc.decode_reference):
        data, status = decoder(corrupted)
        np.testing.assert_array_equal(data.reshape(72, 8), np.tile(word, (72, 1)))
        assert np.all(status == ecc.CORRECTED)


@pytest.mark.parametrize("w", [0, 1, 5])
def test_every_double_error_is_detected_and_handled_as_chosen(w):
    word = WORDS[8 * w: 8 * w + 8]
    stored = ecc.encode(word)[0]
    pairs = [(a, b) for a in range(72) for b in range(a + 1, 72)]
    corrupted = np.stack([_flip(stored, a, b) for a, b in pairs])
    for decoder in (ecc.decode, ecc.decode_reference):
        raw, status = decoder(corrupted, "raw")
        assert np.all(status == ecc.DETECTED)
        np.testing.assert_array_equal(raw.reshape(-1, 8), corrupted[:, :8])
        zero, _ = decoder(corrupted, "zero")
        assert not zero.any()


def test_triple_errors_agree_with_the_reference():
    stored = ecc.encode(WORDS[:8])[0]
    picks = RNG.choice(72, size=(300, 3), replace=True)
    corrupted = np.stack([_flip(stored, *map(int, set(p.tolist()))) for p in picks])
    for mode in ecc.UNCORRECTABLE:
        a, sa = ecc.decode(corrupted, mode)
        b, sb = ecc.decode_reference(corrupted, mode)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)


def test_bad_arguments():
    with pytest.raises(ValueError):
        ecc.encode(np.zeros(7, np.uint8))
    with pytest.raises(ValueError):
        ecc.decode(ecc.encode(WORDS), "ignore")
    with pytest.raises(ValueError):
        SRAM(16, ecc="hamming")


def _oracle(sram: SRAM, written: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per word: how many of its 72 stored bits the faulty cells change, and the data a
    perfect SECDED read gives (corrected where <= 1 error)."""
    stored = ecc.encode(written)
    mask = sram._mask.reshape(-1, 9)
    stuck = sram._stuck.reshape(-1, 9)
    errors = np.unpackbits((stored ^ stuck) & mask, axis=1).sum(axis=1)
    return errors, stored


def test_ecc_sram_corrects_single_faults_on_a_faulty_die():
    chip = Chip.load("chip1")
    size = 8 * 4000
    sram = SRAM(size, chip, vdd=0.72, die=2, ecc="secded72")  # about 0.8 % faulty cells
    assert sram.cell_bytes == 9 * 4000 and sram.faulty_cells > 0
    data = RNG.integers(0, 256, size, dtype=np.uint8)
    sram.write(0, data)
    errors, _ = _oracle(sram, data)
    assert (errors == 1).sum() > 50 and (errors >= 2).sum() > 0, "want both kinds of words"
    out = sram.read(0, size).reshape(-1, 8)
    ok = errors <= 1
    np.testing.assert_array_equal(out[ok], data.reshape(-1, 8)[ok])
    _, status = ecc.decode_reference(sram._data)  # the cells as they are, decoded bit by bit
    assert sram.corrected_words == int((status == ecc.CORRECTED).sum()) >= (errors == 1).sum()
    assert sram.detected_words == int((status == ecc.DETECTED).sum()) >= (errors == 2).sum()
    # the same die without ECC returns the raw faults in those words
    plain = SRAM(size, chip, vdd=0.72, die=2)
    plain.write(0, data)
    assert not np.array_equal(plain.read(0, size), data)


def test_ecc_sram_partial_writes_and_round_trips():
    sram = SRAM(100, ecc="secded72")
    assert sram.words == 13 and sram.cell_bytes == 117
    data = RNG.integers(0, 256, 100, dtype=np.uint8)
    sram.write(0, data)
    patch = RNG.integers(0, 256, 11, dtype=np.uint8)
    sram.write(37, patch)  # inside words 4..5, unaligned on both sides
    data[37:48] = patch
    np.testing.assert_array_equal(sram.read(0, 100), data)
    np.testing.assert_array_equal(sram.read(41, 5), data[41:46])
    chip = Chip.load("chip2")
    sram = SRAM(100, chip, vdd=0.66, die=1, ecc="secded72")
    twin = SRAM(100, chip, vdd=0.66, die=1, ecc="secded72")
    # a batch of rows through the buffer equals writing and reading each row in turn
    rows = RNG.integers(0, 256, (5, 60), dtype=np.uint8)
    got = sram.round_trip(rows)
    for row, back in zip(rows, got, strict=True):
        twin.write(0, np.concatenate([row, np.zeros(4, np.uint8)]))
        np.testing.assert_array_equal(back, twin.read(0, 60))


def test_plain_round_trip_is_write_then_read():
    chip = Chip.load("chip1")
    sram, twin = SRAM(64, chip, vdd=0.60, die=4), SRAM(64, chip, vdd=0.60, die=4)
    rows = RNG.integers(0, 256, (4, 64), dtype=np.uint8)
    got = sram.round_trip(rows)
    for row, back in zip(rows, got, strict=True):
        twin.write(0, row)
        np.testing.assert_array_equal(back, twin.read(0, 64))
    np.testing.assert_array_equal(sram.read(0, 64), twin.read(0, 64))


def test_check_cells_fail_like_data_cells():
    """A die region whose only faults sit in the check bytes: ECC still decodes the data."""
    chip = Chip.load("chip1")
    for die in range(50):
        sram = SRAM(8 * 64, chip, vdd=0.74, die=die, ecc="secded72")
        mask = sram._mask.reshape(-1, 9)
        hit = np.flatnonzero((mask[:, 8] != 0) & (mask[:, :8].sum(axis=1) == 0))
        if hit.size:
            break
    else:
        pytest.fail("no word with a faulty check cell only")
    data = RNG.integers(0, 256, 8 * 64, dtype=np.uint8)
    sram.write(0, data)
    np.testing.assert_array_equal(sram.read(0, 8 * 64).reshape(-1, 8)[hit],
                                  data.reshape(-1, 8)[hit])
