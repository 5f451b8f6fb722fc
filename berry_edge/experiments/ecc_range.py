"""Where SECDED ECC holds and where it breaks on a chip, measured against the binomial model.

On random data a faulty cell shows an error half the time (when its stuck value differs from
the bit written), so each stored bit is wrong with probability q, the chip's bit error rate
(half its faulty-cell fraction). If the 72 bits of a word failed independently, a word
would be uncorrectable (two or more wrong bits) with probability

    P(>= 2 of 72) = 1 - (1 - q)^72 - 72 q (1 - q)^71.

`ecc_range` writes random words into ECC SRAMs on real dies of the chip and counts what the
decoder met: words it corrected, words it flagged uncorrectable, and words it returned wrong
without a flag (three or more errors, miscorrected). A chip whose faults cluster (chip 2's
columns) can depart from the independent-bit prediction; the table shows by how much.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from berry_edge.hw import ecc
from berry_edge.hw.chip import Chip
from berry_edge.hw.sram import SRAM


def binomial_uncorrectable(q: float, bits: int = 72) -> float:
    """P(two or more of `bits` independent bits are wrong), each with probability q."""
    return 1.0 - (1.0 - q) ** bits - bits * q * (1.0 - q) ** (bits - 1)


def ecc_range(chip: Chip, vdds: Sequence[float], dies: int = 10, words: int = 20_000,
              seed: int = 0) -> list[dict[str, Any]]:
    """Per voltage: the faulty-cell fraction, the measured word outcomes over `dies` dies of
    `words` random words each, the binomial prediction, and the byte error rate with and
    without ECC."""
    rng = np.random.default_rng(seed)
    data = rng.integers(0, 256, (dies, words * ecc.WORD_BYTES), dtype=np.uint8)
    rows = []
    for vdd in vdds:
        p = chip.faulty_fraction(vdd)
        counts = {"corrected": 0, "detected": 0, "wrong_unflagged": 0, "plain_bytes": 0,
                  "ecc_bytes": 0}
        for die in range(dies):
            protected = SRAM(words * 8, chip, vdd=vdd, die=die, ecc="secded72")
            protected.write(0, data[die])
            out = protected.read(0, words * 8)
            wrong_words = (out != data[die]).reshape(words, 8).any(axis=1)
            counts["corrected"] += protected.corrected_words
            counts["detected"] += protected.detected_words
            counts["wrong_unflagged"] += int(wrong_words.sum()) - protected.detected_words
            counts["ecc_bytes"] += int(np.count_nonzero(out != data[die]))
            plain = SRAM(words * 8, chip, vdd=vdd, die=die)
            plain.write(0, data[die])
            counts["plain_bytes"] += int(np.count_nonzero(plain.read(0, words * 8)
                                                          != data[die]))
        total_words, total_bytes = dies * words, dies * words * 8
        rows.append({
            "vdd_rel": vdd, "faulty_cells": p,
            "predicted_uncorrectable": binomial_uncorrectable(chip.ber(vdd)),
            "measured_uncorrectable": (counts["detected"] + counts["wrong_unflagged"])
            / total_words,
            "corrected_words": counts["corrected"] / total_words,
            "detected_words": counts["detected"] / total_words,
            "miscorrected_words": counts["wrong_unflagged"] / total_words,
            "byte_errors_plain": counts["plain_bytes"] / total_bytes,
            "byte_errors_ecc": counts["ecc_bytes"] / total_bytes,
        })
    return rows


def ecc_range_markdown(chip: Chip, rows: Sequence[dict[str, Any]]) -> str:
    lines = [f"SECDED (72, 64) on {chip.name}: words with >= 2 wrong bits, measured on random "
             "data vs the independent-bit binomial prediction (q = faulty cells / 2).", "",
             "| vdd (x Vmin) | faulty cells % | uncorrectable words % (binomial) | "
             "uncorrectable words % (measured) | of which miscorrected % | byte errors % "
             "plain | byte errors % with ECC |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['vdd_rel']:g} | {100 * r['faulty_cells']:.3g} | "
                     f"{100 * r['predicted_uncorrectable']:.3g} | "
                     f"{100 * r['measured_uncorrectable']:.3g} | "
                     f"{100 * r['miscorrected_words']:.3g} | "
                     f"{100 * r['byte_errors_plain']:.3g} | {100 * r['byte_errors_ecc']:.3g} |")
    return "\n".join(lines) + "\n"
