# Bitcraze Crazyflie 2.x nano quadrotor, the paper's main platform (setup section).
# Every "calibrated:" constant reproduces the paper number named next to it; the fit uses the
# chain of berry_edge/nav/flight.py, each number at the voltage where the paper states it
# (the heatsink / acceleration / velocity pairs at 1.28 and 0.79 Vmin, the baseline mission at
# nominal 1 V = 1.4286 Vmin, the rotor exponent at 0.77 Vmin).
schema: 1
name: crazyflie
description: Bitcraze Crazyflie 2.x nano UAV (27 g takeoff, 15 g max payload, 250 mAh, 7 min)
battery:
  volts: 3.7              # paper setup: 1S LiPo -> 3.7 V x 250 mAh = 3330 J
  capacity_mAh: 250
mass:
  frame_g: 26.517         # calibrated: with max_thrust_N, a_max 6.37 m/s^2 (3.26 g heatsink)
                          #   and 7.56 m/s^2 (1.22 g heatsink); close to the 27 g takeoff mass
  max_thrust_N: 0.48179   # calibrated: (same pair); ARCHITECTURE expects about 0.49 N
compute:
  nominal_power_W: 0.50769  # calibrated: compute = 6.5% of total power in the 1 V baseline
                            #   mission (53.19 J / 6.81 s = 7.811 W)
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
  ref_W: 7.3029           # calibrated: 93.5% of the 1 V baseline power (53.19 J / 6.81 s)
  ref_mass_g: 30.586      # the chain's mass at 1 V (frame + 4.07 g heatsink)
  exponent: 0.53794       # calibrated: the 0.77 Vmin row, 44.88 J in 6.35 s (momentum theory
                          #   would say 1.5)
autonomy:
  leg_overhead_s: 0.085637  # calibrated: the 1 V reference mission takes 6.81 s (per action:
                            #   sense, infer, command, settle)
reference_mission:
  distance_m: 14.89       # paper: baseline flight distance (voltage sweep table, 1 V row)
