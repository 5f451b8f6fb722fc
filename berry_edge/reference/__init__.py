"""The BERRY paper's tables (DAC 2023) as CSV, shipped with the package.

These are the reference numbers that calibrations and tests compare against. Lines starting
with '#' describe each table.
"""

from __future__ import annotations

import csv
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def paper_table(name: str) -> list[dict[str, str]]:
    """Rows of one table ('voltage_sweep', 'profiled_chips', ...) as dicts of strings."""
    path = _HERE / f"{name}.csv"
    with path.open() as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


SWEEP_VOLTS = (0.600, 0.590, 0.580, 0.570, 0.560, 0.550, 0.540, 0.530, 0.520, 0.510, 0.500,
               0.475, 0.450)
"""The paper's 13 sweep voltages in volts (its vdd_rel column is these / 0.70, rounded)."""


def sweep_points(vmin_volts: float = 0.70) -> list[tuple[float, float]]:
    """(exact vdd_rel, BER as a fraction) of the paper's voltage sweep (chip 1), nominal row
    excluded; vdd_rel is the sweep voltage / V_min, not the table's rounded column."""
    rows = [r for r in paper_table("voltage_sweep") if r["vdd_rel"] != "nominal_1V"]
    return [(volts / vmin_volts, float(r["ber_percent"]) / 100.0)
            for volts, r in zip(SWEEP_VOLTS, rows, strict=True)]
