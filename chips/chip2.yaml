# Profiled chip 2 of the BERRY paper (DAC 2023): a STATISTICAL PROFILE, not a measured map.
# No measured fault maps are public; this model is fitted to the paper's own numbers:
#  - the curve is chip 1's (m, s) shifted by shift_sigma = 0.264 standard deviations towards
#    fewer faults: the paper's profiled-chip table gives chip 2 0.067 % and 0.32 % at the two
#    voltages where chip 1 shows 0.16 % and 0.74 % (about 523 and 506 mV), i.e. shifts of
#    0.248 and 0.281 sigma in probit space; 0.264 is their mean ("about 0.27 sigma").
#  - faults concentrated along columns and strongly biased to stuck-at-1 (0-to-1 flips), as
#    the paper describes chip 2; the correlation 0.6 and polarity 0.9 are modelling choices
#    (the paper gives no numbers for them).
schema: 1
name: chip2
description: >-
  Profiled SRAM chip 2 (BERRY, DAC 2023): faults concentrated along bitline columns and
  strongly biased to stuck-at-1 (0-to-1 flips); about 0.26 sigma more robust than chip 1.
  Statistical profile calibrated to the paper's profiled-chip table.
vmin_volts: 0.70
nominal_volts: 1.00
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
  m: 0.35179      # calibrated: paper voltage sweep (chip 1's curve)
  s: 0.06979      # calibrated: paper voltage sweep (chip 1's curve)
  calibration: "chip 1's curve shifted by shift_sigma; fitted to the profiled-chip table"
shift_sigma: 0.264   # calibrated: 0.067 % / 0.32 % vs chip 1's 0.16 % / 0.74 %
spatial:
  pattern: column_aligned
  column_correlation: 0.6
polarity:
  p_stuck_at_1: 0.9
seed: 20230002
