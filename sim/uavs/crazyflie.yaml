# Bitcraze Crazyflie 2.x nano quadrotor, the paper's main platform (setup section).
# Every "fitted:" constant comes from `python tools/calibrate_flight.py` (run it to
# reproduce them and their residuals) with the chain of berry_edge/nav/flight.py, and names
# the paper number it reproduces. The heatsink and velocity pairs at 1.28 / 0.79 Vmin are exact;
# the acceleration pair is within 1.3 % (one thrust for two numbers once the take-off mass is
# the paper's). The time and energy constants are fitted on the scripted planner's missions over
# the medium world's first 250 report maps (sim/missions/planner_medium.npz: all successful,
# 15.88 m and 39.95 legs on average) to the paper's 1 V mission (6.81 s, 53.19 J) and 0.77 Vmin
# mission (6.35 s, 44.88 J). Nominal 1 V = 1.4286 Vmin. The network the accelerator runs is
# not the airframe's: compute power and command latency follow its systolic cost (the C3F2
# unless given; berry_edge.nav.flight.Compute).
schema: 2
name: crazyflie
description: Bitcraze Crazyflie 2.x nano UAV (27 g takeoff, 15 g max payload, 250 mAh, 7 min)
battery:
  volts: 3.7              # paper setup: 1S LiPo -> 3.7 V x 250 mAh = 3330 J
  capacity_mAh: 250
mass:
  takeoff_g: 27.0         # paper setup: with the C3F2's heatsink at 1 V (frame 22.93 g + 4.07 g)
  max_thrust_N: 0.42182   # fitted: least squares to a_max 6.37 / 7.56 m/s^2 at 1.28 / 0.79 Vmin
                          #   (model 6.296 / 7.656: -1.16 / +1.27 %); payload 16.0 g (paper 15)
compute:
  nominal_power_W: 0.50769  # fitted: the C3F2 at 1 V draws 6.5% of the power of the 1 V
                            #   planner missions (53.19 J / 6.81 s = 7.811 W; UAVs table); a
                            #   network draws in proportion to its systolic energy per inference
heatsink:
  grams_per_W: 8.0848     # fitted (exact): 3.26 g at 1.28 Vmin and 1.22 g at 0.79 Vmin
  offset_g: -0.035214     # fitted: (same pair; nearly proportional to TDP)
safe_velocity:
  mode: paper_fit         # or stopping_distance (physical: v = sqrt(2 a_max d_stop))
  v_ref_mps: 4.91         # paper: safe velocity at 1.28 Vmin ...
  a_ref_mps2: 6.2958      # fitted: ... where the chain's a_max is this (paper 6.37)
  exponent: 0.51455       # fitted (exact): 5.43 m/s at the chain's a_max at 0.79 Vmin
  stopping_distance_m: 1.9146  # fitted: stopping_distance mode gives 4.91 m/s at 1.28 Vmin
rotor_power:
  ref_W: 7.3029           # fitted: the other 93.5% of the 1 V power (53.19 J / 6.81 s), at the
                          #   take-off mass
  exponent: 0.47159       # fitted: the 0.77 Vmin planner missions take 44.88 J (in the fitted
                          #   6.35 s); momentum theory would say 1.5
autonomy:
  turn_acceleration_fraction: 0.84393  # fitted: with the clock (NOMINAL_FREQUENCY_HZ =
                            #   10.96 MHz in berry_edge/hw/energy.py, a 9.74 ms command latency
                            #   per leg at 1 V for the C3F2), the planner missions take 6.81 s
                            #   at 1 V and 6.35 s at 0.77 Vmin; corners are flown at sqrt(this x
                            #   a_max x arc radius)
straight_mission:
  distance_m: 14.89       # paper: baseline flight distance (voltage sweep table, 1 V row), the
                          #   length of `berry-edge flight --straight`
