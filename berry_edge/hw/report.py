"""What `berry-edge chip show` reports: one chip, one die, one voltage, measured on an SRAM."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip
from berry_edge.hw.sram import SRAM

REPORT_SEED = 12345
"""Seed of the random data written to measure the observed flip rate."""


def chip_report(chip: Chip, vdd_rel: float, die: int = 0,
                nbytes: int | None = None) -> dict[str, Any]:
    """Faulty-cell fraction and observed flip rate of die `die` at `vdd_rel`.

    The SRAM spans the chip's whole geometry (banks x rows x columns) unless `nbytes` is
    given. The observed flip rate is measured by writing random bytes and reading them back:
    only faulty cells whose stuck value differs from the written bit show an error, so it is
    about half the faulty-cell fraction for a 50/50 chip.
    """
    if die < 0:
        raise BerryError(f"die must be >= 0, got {die}")
    size = nbytes if nbytes is not None else chip.geometry.cells // 8
    sram = SRAM(size, chip=chip, vdd=chip.check_vdd(vdd_rel), die=die)
    data = np.random.default_rng(REPORT_SEED).integers(0, 256, size, dtype=np.uint8)
    sram.write(0, data)
    flips = int(np.unpackbits(sram.read(0, size) ^ data).sum())
    faulty = sram.faulty_cells
    ones = int(np.unpackbits(sram.stuck_values(0, size)).sum())
    cells = 8 * size
    return {
        "name": chip.name,
        "source": chip.source,
        "die": die,
        "vdd_rel": round(vdd_rel, 12),  # 0.49V: 0.7, not 0.7000000000000001
        "vdd_volts": chip.to_volts(vdd_rel),
        **_ber(chip, vdd_rel, die),
        "measured_faulty_fraction": faulty / cells,
        "observed_flip_rate": flips / cells,
        "stuck_at_1_fraction": ones / faulty if faulty else float("nan"),
        "energy_savings_vs_nominal": chip.energy_savings(vdd_rel),
        "cells": cells,
        "faulty_cells": faulty,
        "pattern": chip.pattern,
    }


def _ber(chip: Chip, vdd_rel: float, die: int) -> dict[str, Any]:
    """The BER of the die: its measured map's own where the profile has one for it (half
    its faulty-cell fraction, the rate at which random data reads wrong from stuck cells),
    else the model's curve (always given as model_ber)."""
    frozen = chip.frozen_map
    model = chip.ber(vdd_rel)
    if frozen is not None and die in frozen.dies:
        measured = 0.5 * frozen.faulty_fraction(die, vdd_rel, chip.geometry.cells)
        return {"ber": measured, "ber_source": "measured map", "model_ber": model}
    return {"ber": model, "ber_source": "model", "model_ber": model}


def plot_chip(chip: Chip, vdd_rel: float, path: Path, die: int = 0,
              reference: list[tuple[float, float]] | None = None) -> None:
    """BER curve (with the paper's points) and a 256 x 256 section of the fault map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = chip.vdd_range_rel
    v = np.linspace(lo, min(hi, 1.0), 200)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax1.semilogy(v, chip.curve.ber(v), label=f"{chip.name} model")
    if reference:
        rv, rp = zip(*reference, strict=True)
        ax1.semilogy(rv, rp, "o", label="paper sweep (chip 1)")
    ax1.axvline(vdd_rel, color="gray", ls="--", lw=1)
    ax1.set_xlabel("supply (x Vmin)")
    ax1.set_ylabel("bit error rate")
    ax1.set_ylim(1e-9, 1)
    ax1.legend()
    ax1.set_title("BER curve")

    g = chip.geometry
    rows, cols = 256, min(256, g.columns)
    sram = SRAM(rows * g.columns // 8, chip=chip, vdd=vdd_rel, die=die)
    bits = np.unpackbits(sram.faulty_mask(0, sram.size)).reshape(rows, g.columns)[:, :cols]
    stuck = np.unpackbits(sram.stuck_values(0, sram.size)).reshape(rows, g.columns)[:, :cols]
    image = np.where(bits == 0, 0, np.where(stuck == 1, 2, 1))
    cmap = matplotlib.colors.ListedColormap(["white", "tab:blue", "tab:red"])
    ax2.imshow(image, cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
    ax2.set_title(f"fault map, die {die} at {vdd_rel:g} Vmin (red: stuck-at-1, blue: 0)")
    ax2.set_xlabel("column")
    ax2.set_ylabel("row")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except (OSError, ValueError) as exc:  # ValueError: a suffix matplotlib cannot write
        raise BerryError(f"cannot write --plot {path}: {exc}") from None
    finally:
        plt.close(fig)
