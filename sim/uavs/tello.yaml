# DJI Tello micro UAV, the paper's second platform. Same accelerator and C3F2 policy as the
# Crazyflie, so the compute power, heatsink law, safe-velocity law and rotor exponent are the
# Crazyflie's (sim/uavs/crazyflie.yaml), and so are the turn law and the command latency; the
# constants marked "fitted:" come from `python -m berry_edge.nav.calibrate` (the Crazyflie's
# planner missions, timed with this chain) and reproduce the paper's Tello numbers named next
# to them. Held out: the paper's 9.91% lower flight energy at 0.77 Vmin (UAVs table); this
# chain gives 16.4% (its thrust margin is thin, so the lighter heatsink speeds it up a lot).
schema: 1
name: tello
description: DJI Tello micro UAV (80 g takeoff, 1100 mAh, 13 min)
battery:
  volts: 3.8              # paper setup: 3.8 V x 1100 mAh = 15048 J
  capacity_mAh: 1100
mass:
  frame_g: 80.0           # paper setup: 80 g takeoff weight (the heatsink comes on top)
  max_thrust_N: 0.90778   # fitted: the 1 V planner missions take 294.7 J (on-device table,
                          #   baseline row: 43.50 missions at SR 85.2%); thrust-to-weight
                          #   only 1.10 at 1 V
compute:
  nominal_power_W: 0.50769  # the Crazyflie's accelerator (same chip and policy)
heatsink:
  grams_per_W: 8.0848     # the Crazyflie's heatsink law
  offset_g: -0.0352
safe_velocity:
  mode: paper_fit
  v_ref_mps: 4.91         # the Crazyflie's safe-velocity law
  a_ref_mps2: 6.37
  exponent: 0.58775
  stopping_distance_m: 1.8923
rotor_power:
  ref_W: 17.624           # fitted: compute = 2.8% of total power at 1 V (paper, UAVs table)
  ref_mass_g: 84.069      # the chain's mass at 1 V (frame + 4.07 g heatsink)
  exponent: 0.53794       # the Crazyflie's fit
autonomy:
  turn_acceleration_fraction: 0.76157  # the Crazyflie's fit
  decision_cycles: 106793   # the Crazyflie's accelerator and policy
reference_mission:
  distance_m: 14.89       # the Crazyflie's baseline distance (the paper gives none for the Tello)
