# Bitcraze Crazyflie 2.x nano quadrotor, the paper's main platform (setup section).
# Every "calibrated:" constant reproduces the paper number named next to it with the chain of
# berry_edge/nav/flight.py. The heatsink / acceleration / velocity pairs are exact at 1.28 and
# 0.79 Vmin; the "fitted:" time and energy constants come from `python -m
# berry_edge.nav.calibrate` (run it to reproduce them): on the scripted planner's missions over
# the medium world's first 250 report maps (all successful, 15.88 m and 39.95 legs on average),
# fitted together to the paper's 1 V mission (6.81 s, 53.19 J) and 0.77 Vmin mission
# (6.35 s, 44.88 J). Nominal 1 V = 1.4286 Vmin.
schema: 1
name: crazyflie
description: Bitcraze Crazyflie 2.x nano UAV (27 g takeoff, 15 g max payload, 250 mAh, 7 min)
battery:
  volts: 3.7              # paper setup: 1S LiPo -> 3.7 V x 250 mAh = 3330 J
  capacity_mAh: 250
mass:
  frame_g: 26.517         # calibrated: with max_thrust_N, a_max 6.37 m/s^2 (3.26 g heatsink)
                          #   and 7.56 m/s^2 (1.22 g heatsink); close to the 27 g takeoff mass
  max_thrust_N: 0.48179   # calibrated: (same pair); the design notes expected about 0.49 N
compute:
  nominal_power_W: 0.50769  # fitted: compute = 6.5% of the power of the 1 V planner
                            #   missions (53.19 J / 6.81 s = 7.811 W; UAVs table)
heatsink:
  grams_per_W: 8.0848     # calibrated: 3.26 g at 1.28 Vmin and 1.22 g at 0.79 Vmin
  offset_g: -0.0352       # calibrated: (same pair; nearly proportional to TDP)
safe_velocity:
  mode: paper_fit         # or stopping_distance (physical: v = sqrt(2 a_max d_stop))
  v_ref_mps: 4.91         # paper: safe velocity at 1.28 Vmin ...
  a_ref_mps2: 6.37        # paper: ... where a_max = 6.37 m/s^2
  exponent: 0.58775       # calibrated: 5.43 m/s at a_max 7.56 m/s^2 (0.79 Vmin)
  stopping_distance_m: 1.8923  # calibrated: stopping_distance mode gives 4.91 m/s at 6.37 m/s^2
rotor_power:
  ref_W: 7.3029           # fitted: the other 93.5% of the 1 V power (53.19 J / 6.81 s)
  ref_mass_g: 30.586      # the chain's mass at 1 V (frame + 4.07 g heatsink)
  exponent: 0.53794       # fitted: the 0.77 Vmin planner missions take 44.88 J (in the fitted
                          #   6.35 s); momentum theory would say 1.5
autonomy:
  turn_acceleration_fraction: 0.76157  # fitted: with the clock (NOMINAL_FREQUENCY_HZ =
                            #   17.033 MHz in berry_edge/hw/energy.py, a 6.27 ms command
                            #   latency per leg at 1 V), the planner missions take 6.81 s at 1 V
                            #   and 6.35 s at 0.77 Vmin; corners are flown at sqrt(this x
                            #   a_max x arc radius)
  decision_cycles: 106793   # the C3F2 forward pass on the 32x32 array (berry-edge policy show
                            #   c3f2); / f(V) of berry_edge/hw/energy.py: the command latency
reference_mission:
  distance_m: 14.89       # paper: baseline flight distance (voltage sweep table, 1 V row)
