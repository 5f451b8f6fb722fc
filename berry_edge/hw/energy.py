"""Processing energy and clock frequency versus supply voltage.

Dynamic energy per operation scales as C*V^2, so relative to the nominal supply

    energy_scale(V) = (V / V_nom)^2,      savings(V) = (V_nom / V)^2.

Calibrated to the paper's voltage sweep (`tests/data/voltage_sweep.csv`): pure CV^2 with
V_nom = 1.00 V and V_min = 0.70 V reproduces its processing-energy-savings column within 0.01
(10 of its 13 rows exactly). A leakage term is available and off by default, because the
paper's column has none.

Frequency follows the alpha-power law f(V) = K * (V - V_th)^alpha / V. Its constants are
placeholders (not calibrated to any paper number): they set latency, not energy per op.
"""

from __future__ import annotations

VMIN_VOLTS = 0.70
"""The paper's minimum safe voltage V_min (the unit of `--vdd`)."""
NOMINAL_VOLTS = 1.00
"""The paper's nominal supply, the baseline of every energy comparison."""

ALPHA_POWER_VTH_VOLTS = 0.30
"""Placeholder threshold voltage of the alpha-power law (typical of a 28-65 nm process)."""
ALPHA_POWER_ALPHA = 1.3
"""Placeholder velocity-saturation exponent of the alpha-power law (1 < alpha < 2)."""
NOMINAL_FREQUENCY_HZ = 200e6
"""Placeholder accelerator clock at the nominal supply."""

OP_ENERGY_PJ = {
    "mac_int8": 0.23,
    "sram_read_byte": 1.25,
    "sram_write_byte": 1.25,
    "accumulator_access": 0.10,
}
"""Per-operation energies at the nominal supply, in picojoules. Placeholders in the range of
Horowitz (ISSCC 2014, 45 nm: 8-bit multiply 0.2 pJ + add 0.03 pJ; 32-bit read of an 8 KB
SRAM about 5 pJ, i.e. 1.25 pJ per byte). Only ratios between voltages are calibrated."""

ECC_ENERGY_PJ = {
    "encode_word": 0.5,
    "decode_word": 1.0,
}
"""Per-word energies of the (72, 64) SECDED encoder and decoder at the nominal supply, in
picojoules. Placeholders, not calibrated: the encoder is 8 parity trees over 64 data bits
(about 200 two-input XORs), the decoder the same trees plus the syndrome decode and the
correcting XOR (about twice that); at a few fJ per gate in 45 nm that is 0.5-1 pJ, small
next to the 9 x 1.25 pJ of reading the word's cells. The extra check byte per word is charged
as an SRAM access at `OP_ENERGY_PJ`."""


def energy_scale(vdd_volts: float, nominal_volts: float = NOMINAL_VOLTS,
                 leakage_fraction: float = 0.0) -> float:
    """Energy per operation at `vdd_volts` relative to nominal (1.0 at nominal).

    With `leakage_fraction` = lambda > 0, lambda of the nominal energy is leakage, whose energy
    per op scales as V * (time per op) = V / f(V): (1-lambda)(V/Vn)^2 + lambda (V/Vn) f(Vn)/f(V).
    """
    if vdd_volts <= 0:
        raise ValueError(f"supply voltage must be positive, got {vdd_volts}")
    ratio = vdd_volts / nominal_volts
    dynamic = ratio * ratio
    if leakage_fraction == 0.0:
        return dynamic
    leak = ratio * frequency_hz(nominal_volts) / frequency_hz(vdd_volts)
    return (1.0 - leakage_fraction) * dynamic + leakage_fraction * leak


def energy_savings(vdd_volts: float, nominal_volts: float = NOMINAL_VOLTS,
                   leakage_fraction: float = 0.0) -> float:
    """Processing energy savings versus nominal: (V_nom / V)^2 without leakage."""
    return 1.0 / energy_scale(vdd_volts, nominal_volts, leakage_fraction)


def frequency_hz(vdd_volts: float) -> float:
    """Clock frequency from the alpha-power law, normalised to NOMINAL_FREQUENCY_HZ at 1 V."""
    def shape(v: float) -> float:
        return max(v - ALPHA_POWER_VTH_VOLTS, 0.0) ** ALPHA_POWER_ALPHA / v

    if vdd_volts <= ALPHA_POWER_VTH_VOLTS:
        raise ValueError(f"supply {vdd_volts} V is at or below the threshold voltage")
    return NOMINAL_FREQUENCY_HZ * shape(vdd_volts) / shape(NOMINAL_VOLTS)


def rel_to_volts(vdd_rel: float, vmin_volts: float = VMIN_VOLTS) -> float:
    """A voltage in multiples of V_min -> volts."""
    return vdd_rel * vmin_volts
