"""Processing energy and clock frequency versus supply voltage.

Dynamic energy per operation scales as C*V^2, so relative to the nominal supply

    energy_scale(V) = (V / V_nom)^2,      savings(V) = (V_nom / V)^2.

Calibrated to the paper's voltage sweep (`tests/data/voltage_sweep.csv`): pure CV^2 with
V_nom = 1.00 V and V_min = 0.70 V reproduces its processing-energy-savings column within 0.01
(10 of its 13 rows exactly). A leakage term is available and off by default, because the
paper's column has none.

Frequency follows the alpha-power law f(V) = K * (V - V_th)^alpha / V. alpha is a textbook
value, not fitted. V_th and K are fitted by `python tools/calibrate_flight.py`: V_th to the
ratio of the paper's learning energies at 0.70 and 0.77 Vmin (the step time the lower clock
stretches), and K (the clock at 1 V) so that the command latency of the flown missions (the
C3F2 forward pass, cycles / f(V)) gives the paper's flight times at 1 V and 0.77 Vmin. The
law sets latency and step time, not energy per op.

On-device learning's processor energy, the paper's way: the processor draws its power
P_c(V) = P_c,nom (V / V_nom)^2 for a step time stretched by the lower clock, f(V_nom) / f(V)
(`learning_compute_energy_J`).
"""

from __future__ import annotations

VMIN_VOLTS = 0.70
"""The paper's minimum safe voltage V_min (the unit of `--vdd`)."""
NOMINAL_VOLTS = 1.00
"""The paper's nominal supply, the baseline of every energy comparison."""

ALPHA_POWER_VTH_VOLTS = 0.27126
"""Threshold voltage of the alpha-power law, calibrated (tools/calibrate_flight.py): the step
time it stretches from 0.77 to 0.70 Vmin gives the ratio of the paper's learning energies at
those voltages (on-device table; docs/calibration.md has the residuals). The textbook value
it replaces was 0.30 V."""
ALPHA_POWER_ALPHA = 1.3
"""Velocity-saturation exponent of the alpha-power law (1 < alpha < 2), a textbook value, not
fitted."""
NOMINAL_FREQUENCY_HZ = 10.960e6
"""Effective accelerator clock at the nominal supply, calibrated (tools/calibrate_flight.py):
with the C3F2 forward pass's systolic cycles it gives the per-leg command latency that, with
the turns, takes the paper's 6.81 s at 1 V and 6.35 s at 0.77 Vmin. It lumps everything of the
decision loop that scales with the clock, so it is lower than a bare array's clock."""
LEARNING_STEP_ENERGY_NOMINAL_J = 0.80335
"""Processor energy of one on-device learning step at 1 V, calibrated (tools/calibrate_flight.py)
as the level, least squares in log, of the paper's four learning energies (on-device table;
1,807-2,775 J on the Tello); ALPHA_POWER_VTH_VOLTS sets their ratio between voltages."""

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


def clock_ratio(vdd_volts: float, threshold_volts: float = ALPHA_POWER_VTH_VOLTS,
                alpha: float = ALPHA_POWER_ALPHA) -> float:
    """f(V) / f(V_nom) of the alpha-power law with threshold `threshold_volts` (the
    calibration tries other thresholds through it)."""
    if vdd_volts <= threshold_volts:
        raise ValueError(f"supply {vdd_volts} V is at or below the threshold voltage")
    return ((vdd_volts - threshold_volts) / (NOMINAL_VOLTS - threshold_volts)) ** alpha \
        * NOMINAL_VOLTS / vdd_volts


def frequency_hz(vdd_volts: float) -> float:
    """Clock frequency from the alpha-power law, normalised to NOMINAL_FREQUENCY_HZ at 1 V."""
    return NOMINAL_FREQUENCY_HZ * clock_ratio(vdd_volts)


def rel_to_volts(vdd_rel: float, vmin_volts: float = VMIN_VOLTS) -> float:
    """A voltage in multiples of V_min -> volts."""
    return vdd_rel * vmin_volts


def learning_compute_energy_J(steps: int, vdd_volts: float,
                              step_energy_nominal_J: float = LEARNING_STEP_ENERGY_NOMINAL_J,
                              threshold_volts: float = ALPHA_POWER_VTH_VOLTS) -> float:
    """Processor energy of `steps` on-device learning steps at `vdd_volts`.

    Each step draws the compute power at V, (V / V_nom)^2 of nominal, for the step time at V,
    f(V_nom) / f(V) of nominal (the lower clock stretches it; `threshold_volts` is the
    frequency law's V_th), so relative to one step at 1 V it costs
    energy_scale(V) * f(V_nom) / f(V).
    """
    if steps < 0:
        raise ValueError(f"learning steps must be >= 0, got {steps}")
    stretch = 1.0 / clock_ratio(vdd_volts, threshold_volts)
    return steps * step_energy_nominal_J * energy_scale(vdd_volts) * stretch
