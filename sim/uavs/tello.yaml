# DJI Tello micro UAV, the paper's second platform. Same accelerator as the Crazyflie, so the
# compute power, heatsink law, safe-velocity law, turn law and rotor exponent are the
# Crazyflie's (sim/uavs/crazyflie.yaml); the constants marked "fitted:" come from `python
# tools/calibrate_flight.py` (the Crazyflie's planner missions, timed with this chain) and
# reproduce the paper's Tello numbers named next to them. Held out: the paper's 9.91% lower
# flight energy at 0.77 Vmin (UAVs table); this chain gives 16.7% (its thrust margin is thin,
# so the lighter heatsink speeds it up a lot), and the thrust that gives 9.91% would make the
# 1 V mission 212.6 J instead of 294.7 J.
schema: 2
name: tello
description: DJI Tello micro UAV (80 g takeoff, 1100 mAh, 13 min)
battery:
  volts: 3.8              # paper setup: 3.8 V x 1100 mAh = 15048 J
  capacity_mAh: 1100
mass:
  takeoff_g: 80.0         # paper setup: with the C3F2's heatsink at 1 V (frame 75.93 g + 4.07 g)
  max_thrust_N: 0.86086   # fitted: the 1 V planner missions take 294.7 J (on-device table,
                          #   baseline row: 43.50 missions at SR 85.2%); thrust-to-weight
                          #   only 1.10 at 1 V
compute:
  nominal_power_W: 0.50769  # the Crazyflie's accelerator (the C3F2 at 1 V)
heatsink:
  grams_per_W: 8.0848     # the Crazyflie's heatsink law
  offset_g: -0.035214
safe_velocity:
  mode: paper_fit
  v_ref_mps: 4.91         # the Crazyflie's safe-velocity law
  a_ref_mps2: 6.2958
  exponent: 0.51455
  stopping_distance_m: 1.9146
rotor_power:
  ref_W: 17.624           # fitted: the C3F2's compute = 2.8% of total power at 1 V (paper, UAVs
                          #   table), at the take-off mass
  exponent: 0.47159       # the Crazyflie's fit
autonomy:
  turn_acceleration_fraction: 0.84393  # the Crazyflie's fit
straight_mission:
  distance_m: 14.89       # the Crazyflie's baseline distance (the paper gives none for the Tello)
