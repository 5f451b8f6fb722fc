# Profiled chip 1 of the BERRY paper (DAC 2023): a STATISTICAL PROFILE, not a measured map.
# No measured fault maps are public; this model is fitted to the paper's own numbers:
#  - ber_curve (m, s) is fitted to the 13-point voltage sweep (paper table "Operating and
#    System Efficiency Improvement", tests/data/voltage_sweep.csv): rms error 0.015 decades;
#  - the paper's profiled-chip table puts chip 1 at 0.16 % and 0.74 % BER (about 523 and
#    506 mV), which this curve reproduces (0.155 % and 0.72 %).
#  - random spatial pattern and a 50/50 stuck-at polarity, as the paper describes chip 1.
schema: 1
name: chip1
description: >-
  Profiled SRAM chip 1 (BERRY, DAC 2023): faults spread at random over the array, stuck-at-0
  and stuck-at-1 about equally likely. Statistical profile calibrated to the paper's
  voltage-BER sweep.
vmin_volts: 0.70
nominal_volts: 1.00
# Valid supply range in multiples of Vmin: 0.60 Vmin is where the curve passes 40 % faulty
# cells; 1.45 Vmin is just above nominal (1.00 V = 1.4286 Vmin).
vdd_range_rel: [0.60, 1.45]
geometry:
  banks: 16
  rows: 1024
  columns: 1024
  word_bits: 64
  bit_order: msb_first
ber_curve:
  model: probit_quadratic
  p_means: bit_error_rate   # the p the paper prints for a voltage; faulty cells: 2p
  m: 0.35179      # calibrated: paper voltage sweep, 13 points
  s: 0.06979      # calibrated: paper voltage sweep, 13 points
  calibration: "p(v) = Phi((m - v^2)/s), v = V/Vmin; fitted to the paper's 13-point sweep"
shift_sigma: 0.0
spatial:
  pattern: random
  column_correlation: 0.0
polarity:
  p_stuck_at_1: 0.5
seed: 20230001
